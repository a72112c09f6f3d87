"""(MGS)²-Net speed on this machine: descriptor time per query frame (batch 1) and one
training step at the preset's batch size, for the full model and, as the baseline
measured in the same run, Baseline I (DINOv2/ViT + SALAD without depth) of the same preset.

Prints JSON (and writes it with --out). Inputs are random images and depth from a seeded
generator; weights are random (speed does not depend on them).

    python benchmarks/cvgl_speed.py --presets cpu,paper --threads 2 --out cvgl_speed.json
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

import torch

from mgs2net.model.net import MGS2Net, count_parameters
from mgs2net.model.presets import get_preset
from mgs2net.train import build_optimizer, training_loss


def _inputs(n: int, size: int, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    return torch.randn(n, 3, size, size, generator=gen), 50 + 50 * torch.rand(n, 1, size, size, generator=gen)


def time_query(model: MGS2Net, repeats: int, gen: torch.Generator) -> float:
    image, depth = _inputs(1, model.config.img_size_test, gen)
    for _ in range(2):  # warm-up (allocator, oneDNN kernels)
        model.describe(image, depth)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        model.describe(image, depth)
        times.append(time.perf_counter() - t0)
    return 1000 * statistics.median(times)


def time_train_step(model: MGS2Net, cfg, classes: int, repeats: int, gen: torch.Generator) -> float:
    per_class = 1 + cfg.drones_per_class
    image, depth = _inputs(classes * per_class, model.config.img_size_train, gen)
    batch = {"image": image, "depth": depth, "label": torch.arange(classes).repeat_interleave(per_class)}
    optimizer = build_optimizer(model, cfg)
    model.train()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        loss, _ = training_loss(model, batch, cfg)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def bench_preset(preset: str, args, gen: torch.Generator) -> dict:
    out: dict = {}
    for variant in args.variants:
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(args.seed)
            model_cfg, train_cfg = get_preset(preset, variant)
            model = MGS2Net(model_cfg)
        classes = args.batch_override.get(preset, train_cfg.batch_size)
        total, trainable = count_parameters(model)
        out[variant] = {
            "params_total": total, "params_trainable": trainable, "descriptor_dim": model_cfg.descriptor_dim,
            "query_image_px": model_cfg.img_size_test, "train_image_px": model_cfg.img_size_train,
            "ms_per_query": time_query(model, args.query_repeats, gen),
            "train_batch_classes": classes, "train_batch_images": classes * (1 + train_cfg.drones_per_class),
            "train_step_s": time_train_step(model, train_cfg, classes, args.step_repeats, gen),
        }
    if "baseline_i" not in out or "full" not in out:
        return out
    out["full_over_baseline_i"] = {
        "ms_per_query": out["full"]["ms_per_query"] / out["baseline_i"]["ms_per_query"],
        "train_step_s": out["full"]["train_step_s"] / out["baseline_i"]["train_step_s"],
    }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", default="cpu,paper")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--query-repeats", type=int, default=10)
    parser.add_argument("--step-repeats", type=int, default=2)
    parser.add_argument("--batch", action="append", default=[], metavar="PRESET=CLASSES",
                        help="override a preset's classes per training batch (reported in the output)")
    parser.add_argument("--variants", default="baseline_i,full", help="comma-separated; baseline_i is the baseline")
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    args.batch_override = {k: int(v) for k, v in (b.split("=") for b in args.batch)}
    args.variants = args.variants.split(",")
    torch.set_num_threads(args.threads)
    gen = torch.Generator().manual_seed(args.seed)
    result = {
        "benchmark": "cvgl_speed", "seed": args.seed, "threads": args.threads,
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip(), "torch": torch.__version__,
        "presets": {p: bench_preset(p, args, gen) for p in args.presets.split(",")},
    }
    text = json.dumps(result, indent=2)
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
