"""(MGS)²-Net speed on this machine: descriptor time per query frame (batch 1) and one
training step at the preset's batch size, for the full model and, as the baseline
measured in the same run, Baseline I (DINOv2/ViT + SALAD without depth) of the same preset.

Prints JSON (and writes it with --out). Inputs are random images and depth from a seeded
generator; weights are random (speed does not depend on them). Training steps use the
preset's ``TrainConfig`` (``grad_checkpointing`` on for ``paper``). The resident memory of
the process is sampled every 50 ms (Linux ``/proc/self/statm``): ``train_peak_rss_gb`` is
the peak during the training steps, and the run stops with exit status 3 if it passes
``--max-rss-gb``.

    python benchmarks/cvgl_speed.py --presets cpu,paper --threads 1 --step-repeats 3 \\
        --preset-step-repeats paper=1 --out cvgl_speed.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import sys
import threading
import time

import torch

from mgs2net.model.net import MGS2Net, count_parameters
from mgs2net.model.presets import get_preset
from mgs2net.train import build_optimizer, training_loss


class RSSMonitor:
    """Samples this process's resident memory in a thread; aborts the process past a limit."""

    def __init__(self, max_rss_gb: float, period_s: float = 0.05) -> None:
        self.max_rss_bytes = max_rss_gb * 1e9
        self.period_s = period_s
        self.page_bytes = os.sysconf("SC_PAGE_SIZE")
        self.peak_bytes = 0
        self.lock = threading.Lock()
        threading.Thread(target=self._watch, daemon=True).start()

    def rss_bytes(self) -> int:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * self.page_bytes

    def _watch(self) -> None:
        while True:
            rss = self.rss_bytes()
            with self.lock:
                self.peak_bytes = max(self.peak_bytes, rss)
            if rss > self.max_rss_bytes:
                print(f"cvgl_speed: resident memory {rss / 1e9:.1f} GB passed --max-rss-gb "
                      f"{self.max_rss_bytes / 1e9:.1f}; stopping", file=sys.stderr, flush=True)
                os._exit(3)
            time.sleep(self.period_s)

    def reset_peak(self) -> None:
        with self.lock:
            self.peak_bytes = self.rss_bytes()

    def peak_gb(self) -> float:
        with self.lock:
            return max(self.peak_bytes, self.rss_bytes()) / 1e9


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
    model.set_grad_checkpointing(cfg.grad_checkpointing)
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
        repeats = args.step_repeats_of.get(preset, args.step_repeats)
        total, trainable = count_parameters(model)
        row = {
            "params_total": total, "params_trainable": trainable, "descriptor_dim": model_cfg.descriptor_dim,
            "query_image_px": model_cfg.img_size_test, "train_image_px": model_cfg.img_size_train,
            "ms_per_query": time_query(model, args.query_repeats, gen),
            "train_batch_classes": classes, "train_batch_images": classes * (1 + train_cfg.drones_per_class),
            "grad_checkpointing": train_cfg.grad_checkpointing, "step_repeats": repeats,
        }
        args.monitor.reset_peak()
        row["rss_before_train_gb"] = args.monitor.peak_gb()
        row["train_step_s"] = time_train_step(model, train_cfg, classes, repeats, gen)
        row["train_peak_rss_gb"] = args.monitor.peak_gb()
        out[variant] = row
        del model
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
    parser.add_argument("--preset-step-repeats", action="append", default=[], metavar="PRESET=N",
                        help="training steps timed for one preset (e.g. paper=1: a paper step at batch 128 takes minutes)")
    parser.add_argument("--batch", action="append", default=[], metavar="PRESET=CLASSES",
                        help="override a preset's classes per training batch (reported in the output)")
    parser.add_argument("--variants", default="baseline_i,full", help="comma-separated; baseline_i is the baseline")
    parser.add_argument("--max-rss-gb", type=float, default=17.0, help="stop (exit 3) past this resident memory")
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    args.monitor = RSSMonitor(args.max_rss_gb)
    args.batch_override = {k: int(v) for k, v in (b.split("=") for b in args.batch)}
    args.variants = args.variants.split(",")
    args.step_repeats_of = {k: int(v) for k, v in (b.split("=") for b in args.preset_step_repeats)}
    torch.set_num_threads(args.threads)
    gen = torch.Generator().manual_seed(args.seed)
    result = {
        "benchmark": "cvgl_speed", "seed": args.seed, "threads": args.threads,
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip(), "torch": torch.__version__,
        "presets": {p: bench_preset(p, args, gen) for p in args.presets.split(",")},
        "process_max_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 1e9,
        "command": " ".join(["python", *sys.argv]),
    }
    text = json.dumps(result, indent=2)
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
