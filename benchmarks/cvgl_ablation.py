"""The (MGS)²-Net paper's Table 4 ablation, re-run on simulator data with one budget.

Trains each variant of the ``cpu`` preset (``--variant``: Baseline I without depth,
Baseline II with depth features concatenated, Ours I + MGS-A, Ours II + MGS-F and the
depth-conditioned aggregation, Ours III the full model with the SGC loss) from scratch with
the same data, seed, steps, schedule and hard-negative settings as the shipped model's
training command (``mgs2net/weights/mgs2net_cpu.pt`` records it), then measures each on the
held-out test world exactly as ``benchmarks/cvgl_accuracy.py`` does (rectified queries,
the whole test block as gallery): drone → satellite R@1 / R@5 / AP (the paper's columns),
lenient and prior-constrained R@1, satellite → drone R@1 / AP, per altitude and overall.

Every variant is trained in its own folder under ``--work`` by ``navfuse cvgl train``
(progress and metrics in ``WORK/VARIANT/train.log`` / ``metrics.jsonl``); a folder whose
``last.pt`` already holds ``--steps`` steps is evaluated without retraining, and an
interrupted one resumes (``--resume``), so the benchmark can be stopped and restarted.

The budget is shorter than the shipped model's (5500 steps) when ``--steps`` says so; the
JSON records it. The paper's own numbers (University-1652, DINOv2-B, GPU budget) are printed
beside ours for the shape, not for comparison of values.

    python benchmarks/cvgl_ablation.py --data /path/train_w1 --data /path/train_w2 \\
        --test-data /path/test_w3 --steps 1000 --work /tmp/ablation \\
        --out docs/results/cvgl_ablation.json --markdown docs/results/cvgl_ablation.md

Prints JSON (and writes it with ``--out``). Not part of the test suite (hours on a CPU).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from cvgl_accuracy import depth_source, emit, evaluate_dataset  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

VARIANT_ROWS = {  # variant: (paper's row name, MGS-A, MGS-F, SGC)
    "baseline_i": ("Baseline I (w/o depth)", False, False, False),
    "baseline_ii": ("Baseline II (w/ depth, concatenated)", False, False, False),
    "mgs_a": ("Ours I (+ MGS-A)", True, False, False),
    "mgs_f": ("Ours II (+ MGS-F)", True, True, False),
    "full": ("Ours III (full, + SGC)", True, True, True),
}
PAPER_TABLE4 = {  # University-1652 drone → satellite, the paper's Table 4 (R@1, AP, %)
    "baseline_i": (92.05, 93.34), "baseline_ii": (94.24, 95.02), "mgs_a": (95.13, 95.90),
    "mgs_f": (97.32, 97.67), "full": (97.60, 98.03),
}


def trained_steps(run: Path) -> int:
    """Steps in ``run/last.pt`` (0 when there is none)."""
    ckpt = run / "last.pt"
    if not ckpt.is_file():
        return 0
    payload = torch.load(ckpt, map_location="cpu", weights_only=True)
    return int(payload.get("step", 0))


def train(variant: str, run: Path, args) -> dict:
    """Train one variant to ``args.steps`` (resuming); wall and child CPU seconds of this call."""
    run.mkdir(parents=True, exist_ok=True)
    done = trained_steps(run)
    if done >= args.steps:
        return {"trained_now": False, "steps": done}
    cmd = [sys.executable, "-m", "navfuse.cli", "cvgl", "train", "--dataset", "simulator", "--out", str(run),
           "--preset", "cpu", "--variant", variant, "--seed", str(args.seed), "--steps", str(args.steps),
           "--neighbour-batches", str(args.neighbour_batches), "--neighbour-from", str(args.neighbour_from),
           "--checkpoint-every-s", "300", "--threads", str(args.threads),
           *(["--resume"] if done else []), "--relative-depth" if args.relative_depth else "--no-relative-depth"]
    for d in args.data:
        cmd += ["--data", str(d)]
    print(f"[{variant}] training {done} → {args.steps} steps: {run / 'train.log'}", file=sys.stderr, flush=True)
    t0, c0 = time.perf_counter(), os.times()
    with open(run / "train.log", "a") as log:
        subprocess.run(cmd, check=True, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT,
                       env={**os.environ, "OMP_NUM_THREADS": str(args.threads), "NUMBA_NUM_THREADS": "1"})
    c1 = os.times()
    return {"trained_now": True, "steps": trained_steps(run), "resumed_from_step": done,
            "wall_s": time.perf_counter() - t0,
            "cpu_s": (c1.children_user - c0.children_user) + (c1.children_system - c0.children_system)}


def steps_per_s(run: Path) -> float | None:
    """Median training throughput from the run's metrics log."""
    path = run / "metrics.jsonl"
    if not path.is_file():
        return None
    rates = [r["step_s"] for r in map(json.loads, path.read_text().splitlines()) if "step_s" in r]
    return float(1.0 / np.median(rates)) if rates else None


def evaluate(run: Path, test_data: Path, args) -> dict:
    from mgs2net.shipped import load_checkpoint_bundle

    bundle = load_checkpoint_bundle(run / "last.pt")
    r = evaluate_dataset(bundle, test_data, "test", depth_source(bundle, args.seed), args.prior_sigma, args.seed)
    for k in [k for k in r if k.startswith("_")]:  # per-query arrays: not part of the JSON
        r.pop(k)
    return r


def markdown(payload: dict) -> str:
    pct = lambda x: "–" if x is None or x != x else f"{100 * x:.1f}"  # noqa: E731
    tick = lambda b: "✓" if b else ""  # noqa: E731
    rows = payload["variants"]
    base = rows.get("baseline_ii", {}).get("drone_to_satellite", {}).get("all")
    out = [f"Held-out world: {payload['test_data']} — {payload['drone_queries']} rectified drone queries against "
           f"{payload['gallery_tiles']} tiles (chance R@1 {pct(payload['chance_R@1'])} %); "
           f"each variant trained {payload['steps']} steps from scratch, seed {payload['seed']}.\n",
           "| model | MGS-A | MGS-F | SGC | R@1 | R@5 | AP | R@1 lenient | prior R@1 lenient 150 / 200 m | "
           "sat→drone R@1 | sat→drone AP | paper (U-1652) R@1 / AP |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for v, (name, a, f, s) in VARIANT_ROWS.items():
        if v not in rows:
            continue
        r = rows[v]
        d = r["drone_to_satellite"]["all"]
        delta = "" if base is None or v in ("baseline_i", "baseline_ii") else f" ({100 * (d['R@1'] - base['R@1']):+.1f})"
        s2d = r["satellite_to_drone"]
        s2d_r1 = np.mean([x["R@1"] for x in s2d.values()]) if s2d else None
        s2d_ap = np.mean([x["AP"] for x in s2d.values()]) if s2d else None
        p150 = r["drone_to_satellite"].get("150m", {}).get("prior_R@1_lenient")
        p200 = r["drone_to_satellite"].get("200m", {}).get("prior_R@1_lenient")
        pr1, pap = PAPER_TABLE4[v]
        se = np.sqrt(d["R@1"] * (1 - d["R@1"]) / d["queries"])
        out.append(f"| {name} | {tick(a)} | {tick(f)} | {tick(s)} | {pct(d['R@1'])} ± {pct(se)}{delta} | {pct(d['R@5'])} | "
                   f"{pct(d['AP'])} | {pct(d['R@1_lenient'])} | {pct(p150)} / {pct(p200)} | {pct(s2d_r1)} | "
                   f"{pct(s2d_ap)} | {pr1:.2f} / {pap:.2f} |")
    out.append("\nR@1 ± its binomial standard error over the queries; in brackets: the change against Baseline II "
               "(the paper's reference for its lower rows). "
               "Satellite → drone: mean over the altitudes' galleries.")
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, action="append", required=True, help="training pair dataset (repeat)")
    ap.add_argument("--test-data", type=Path, required=True, help="held-out test world (grid, rectified)")
    ap.add_argument("--variants", nargs="+", default=list(VARIANT_ROWS), choices=list(VARIANT_ROWS))
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--neighbour-batches", type=float, default=0.3)
    ap.add_argument("--neighbour-from", type=float, default=0.3)
    ap.add_argument("--relative-depth", action=argparse.BooleanOptionalAction, default=True)
    ap.add_argument("--prior-sigma", type=float, default=50.0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--work", type=Path, required=True, help="one training folder per variant (kept, resumable)")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--markdown", type=Path, default=None)
    args = ap.parse_args(argv)
    for d in [*args.data, args.test_data]:
        if not (d / "metadata.json").is_file() and not d.is_dir():
            ap.error(f"no pair dataset at {d}")
    torch.set_num_threads(args.threads)

    variants, timing = {}, {}
    meta = {}
    for v in args.variants:
        run = args.work / v
        timing[v] = train(v, run, args)
        timing[v]["steps_per_s"] = steps_per_s(run)
        t0 = time.perf_counter()
        r = evaluate(run, args.test_data, args)
        timing[v]["eval_wall_s"] = time.perf_counter() - t0
        meta = {k: r[k] for k in ("gallery_tiles", "drone_queries", "chance_R@1", "grid_spacing_m", "tile_size_m")}
        variants[v] = {"row": VARIANT_ROWS[v][0], "paper_university1652_R@1_AP": PAPER_TABLE4[v],
                       "drone_to_satellite": r["drone_to_satellite"], "satellite_to_drone": r["satellite_to_drone"]}
        d = r["drone_to_satellite"]["all"]
        print(f"[{v}] R@1 {100 * d['R@1']:.1f}  AP {100 * d['AP']:.1f}  lenient {100 * d['R@1_lenient']:.1f}",
              file=sys.stderr, flush=True)
    payload = {
        "benchmark": "cvgl_ablation", "preset": "cpu", "steps": args.steps, "seed": args.seed,
        "training_data": [str(d) for d in args.data], "test_data": str(args.test_data),
        "settings": {"relative_depth": args.relative_depth, "neighbour_batches": args.neighbour_batches,
                     "neighbour_from": args.neighbour_from, "threads": args.threads, "prior_sigma_m": args.prior_sigma},
        **meta, "variants": variants, "timing": timing,
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "torch": torch.__version__},
    }
    return emit(payload, args.out, args.markdown, markdown)


if __name__ == "__main__":
    raise SystemExit(main())
