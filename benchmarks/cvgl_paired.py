"""Two or more (MGS)²-Net checkpoints on the same held-out queries, query by query.

``benchmarks/cvgl_accuracy.py`` gives each checkpoint's rates; two rates a few queries
apart say nothing about which model is better unless one knows how many queries changed
side. This script scores every checkpoint on the same drone queries, the same gallery and
the same seeded priors as ``cvgl_accuracy.py`` (its ``drone_to_satellite``, its
``depth_source``, the prior stream ``default_rng([seed, 13])``), and for each candidate
against the first checkpoint (the baseline) counts, per outcome and altitude:

* ``baseline`` / ``candidate``: hits of each;
* ``only_baseline`` / ``only_candidate``: queries one gets and the other misses (the
  discordant pairs — the difference of the hit counts is their difference);
* ``mcnemar_p``: the exact two-sided McNemar test on the discordant pairs (under "no
  difference" each discordant query is a fair coin): ``min(1, 2 · P[Bin(b + c, ½) ≤ min(b, c)])``.

Outcomes: ``strict1``, ``strict5``, ``lenient1``, ``prior_strict1``, ``prior_lenient1``
(definitions in ``cvgl_accuracy.py``). The target keys are ``prior_lenient1`` at 150 and
200 m and ``lenient1`` at 200 m.

    python benchmarks/cvgl_paired.py --data /path/test_w3 --checkpoint base.pt --checkpoint cand.pt \\
        --out paired.json
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import sys
from pathlib import Path

import numpy as np
import torch

OUTCOMES = ("strict1", "strict5", "lenient1", "prior_strict1", "prior_lenient1")


def _accuracy_module():
    spec = importlib.util.spec_from_file_location("cvgl_accuracy", Path(__file__).with_name("cvgl_accuracy.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def mcnemar_exact(b: int, c: int) -> float:
    """Exact two-sided McNemar p-value for ``b`` and ``c`` discordant pairs."""
    if b < 0 or c < 0:
        raise ValueError(f"discordant counts must be >= 0, got b={b}, c={c}")
    n = b + c
    if n == 0:
        return 1.0
    k = min(b, c)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0 ** n
    return min(1.0, 2.0 * tail)


def paired_counts(base: np.ndarray, cand: np.ndarray) -> dict:
    """Hit and discordant counts of two boolean per-query outcome arrays of the same queries."""
    base, cand = np.asarray(base, bool), np.asarray(cand, bool)
    if base.shape != cand.shape:
        raise ValueError(f"outcome arrays differ in shape: {base.shape} vs {cand.shape}")
    b = int((base & ~cand).sum())
    c = int((cand & ~base).sum())
    return {"queries": int(base.size), "baseline": int(base.sum()), "candidate": int(cand.sum()),
            "only_baseline": b, "only_candidate": c, "mcnemar_p": mcnemar_exact(b, c)}


def per_query(acc, bundle, root: Path, split: str, prior_sigma: float, seed: int) -> dict:
    """Per-query outcomes of drone → satellite retrieval: ``cvgl_accuracy.evaluate_dataset``'s own."""
    r = acc.evaluate_dataset(bundle, root, split, acc.depth_source(bundle, seed), prior_sigma, seed)
    return {k: np.asarray(r[f"_{k}"]) for k in (*OUTCOMES, "altitude")}


def compare(results: list[dict], names: list[str]) -> dict:
    """Each candidate (``results[1:]``) against the baseline ``results[0]``, per altitude and all."""
    base = results[0]
    alts = sorted(set(base["altitude"].tolist()))
    out = {}
    for name, cand in zip(names[1:], results[1:]):
        if not np.array_equal(cand["altitude"], base["altitude"]):
            raise ValueError(f"{name}: not the baseline's queries")
        table = {}
        for alt in [*alts, "all"]:
            sel = np.ones(base["altitude"].shape, bool) if alt == "all" else base["altitude"] == alt
            key = "all" if alt == "all" else f"{alt}m"
            table[key] = {o: paired_counts(base[o][sel], cand[o][sel]) for o in OUTCOMES}
        out[name] = table
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", type=Path, action="append", required=True,
                    help="repeat; the first is the baseline, each later one is compared with it")
    ap.add_argument("--data", type=Path, required=True, help="procedural test-world pair dataset (grid)")
    ap.add_argument("--split", default="test", help="test (rectified) or test_raw")
    ap.add_argument("--prior-sigma", type=float, default=50.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    if len(args.checkpoint) < 2:
        ap.error("give at least two --checkpoint (baseline first)")
    torch.set_num_threads(args.threads)
    from mgs2net.shipped import load_checkpoint_bundle

    acc = _accuracy_module()
    results = []
    for ck in args.checkpoint:
        r = per_query(acc, load_checkpoint_bundle(ck), args.data, args.split, args.prior_sigma, args.seed)
        results.append(r)
        print(f"{ck}: strict R@1 {100 * r['strict1'].mean():.1f} %", file=sys.stderr)
    names = [str(c) for c in args.checkpoint]
    payload = {"benchmark": "cvgl_paired", "data": str(args.data), "split": args.split, "seed": args.seed,
               "prior_sigma_m": args.prior_sigma, "baseline": names[0], "candidates": compare(results, names)}
    return acc.emit(payload, args.out, None, None)


if __name__ == "__main__":
    raise SystemExit(main())
