"""(MGS)²-Net accuracy on held-out simulator regions, measured the way the paper measures
itself (its Table 3 shape: R@1, R@5, AP per altitude, both directions), plus what
navigation needs: lenient hits and prior-constrained recall.

Data: a pair dataset written by ``navfuse world pairs --layout grid --query rectified
--raw-copy --altitude-levels 150,200,250,300`` on a world seed never used in training
(its ``test`` split: rectified queries; ``test_raw``: the same frames raw, oblique).
The gallery is the whole test block of tiles on the grid, distractors included.

Definitions (per drone query, ground truth from the frame's pose JSON):

* true point: the ground point that the query's centre pixel really shows — for a raw
  frame the true optical axis's ground point; for a rectified query the window centre
  seen through the estimated pose, traced back through the true pose to the ground.
* strict hit: the top-1 tile is the tile nearest the true point.
* lenient hit: the top-1 tile lies within one grid spacing of the strict tile (the strict
  tile or one of its 8 grid neighbours: |Δn|, |Δe| ≤ spacing).
* R@5 and AP (University-1652 definition, one true tile per query) use the strict tile.
* prior-constrained R@1: the search is limited to tiles whose centre lies within 3σ of a
  prior position drawn from N(true point, σ² I), σ = ``--prior-sigma`` (50 m), seeded;
  ``*_truth_centred`` keys centre the prior on the true point itself.
* chance: the same queries, priors and gates scored with random similarities (seeded)
  — what each number is worth (a 3σ prior gate around a prior 50 m off holds ~6 tiles,
  most of them within one spacing of the truth, so prior-constrained *lenient* R@1 is
  high even at chance).
* satellite → drone: each tile with queries against the drone frames of one altitude
  (the paper's per-altitude gallery); a hit is a frame of that tile's class.

Prints JSON (and writes it with ``--out``): per protocol (rectified, raw) and dataset
(the procedural test world, optionally the Helsinki OSM world with ``--osm-data``), the
per-altitude tables, the overall numbers, the target keys
``prior_recall_at_1_lenient_200m``, ``prior_recall_at_1_lenient_150m``,
``global_recall_at_1_lenient_200m`` (rectified, procedural test world), the seeds and the
descriptor time per image against batch-1 model time measured in the same run.

    python benchmarks/cvgl_accuracy.py --data /path/test_w3 --osm-data /path/osm_test \\
        --out docs/results/cvgl_accuracy.json
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

ALTITUDES = (150, 200, 250, 300)


def true_point(meta: dict) -> tuple[float, float]:
    """Ground point (n, e) that the query's centre pixel shows (see module doc)."""
    R = np.asarray(meta["R_nc"], float)
    p = np.asarray(meta["p_ned_m"], float)
    rect = meta.get("rectification")
    if not rect:
        return tuple(meta["target_ne_m"])
    from scipy.spatial.transform import Rotation

    err = rect["pose_error"]
    R_used = Rotation.from_rotvec(np.asarray(err["dtheta_ned_rad"], float)).as_matrix() @ R
    p_used = p + np.asarray(err["dp_ned_m"], float)
    centre = np.array([*rect["estimated_centre_ne_m"], 0.0])
    ray_c = R_used.T @ (centre - p_used)  # the estimated pose's camera ray to the window centre
    ray_n = R @ (ray_c / ray_c[2])  # the same pixel through the true pose
    if ray_n[2] <= 1e-9:
        return tuple(meta["target_ne_m"])
    q = p + (-p[2] / ray_n[2]) * ray_n
    return float(q[0]), float(q[1])


def describe(model, items, image_size, depth_source, batch_size=64):
    from mgs2net.data.views import ViewDataset
    from mgs2net.evaluate import compute_descriptors

    source = depth_source if model.config.uses_depth else None
    desc, _ = compute_descriptors(model, ViewDataset(items, image_size, source), batch_size)
    return desc.float()


def _ap_single(rank: np.ndarray) -> np.ndarray:
    """AP with one true match at 0-based ``rank`` (University-1652 trapezoid: (1 + 1/(r+1))/2 · …)."""
    p = 1.0 / (rank + 1.0)
    old = np.where(rank > 0, 0.0, 1.0)
    return (old + p) / 2.0


def drone_to_satellite(q_desc, metas, g_desc, g_ids, centres, spacing, prior_sigma, rng, sim=None):
    """Per-query outcome arrays of drone → satellite retrieval (``sim``: given scores instead)."""
    if sim is None:
        sim = (q_desc @ g_desc.T).numpy()
    g_ne = np.array([centres[c] for c in g_ids])
    truth = np.array([true_point(m) for m in metas])
    d_truth = np.linalg.norm(g_ne[None, :, :] - truth[:, None, :], axis=2)
    strict = d_truth.argmin(axis=1)
    order = np.argsort(-sim, axis=1, kind="stable")
    rank = np.argmax(order == strict[:, None], axis=1)
    top1 = order[:, 0]
    lenient = np.all(np.abs(g_ne[top1] - g_ne[strict]) <= spacing + 1e-6, axis=1)

    def prior(centre_pts):
        d = np.linalg.norm(g_ne[None, :, :] - centre_pts[:, None, :], axis=2)
        masked = np.where(d <= 3 * prior_sigma, sim, -np.inf)
        best = masked.argmax(axis=1)
        ok = np.isfinite(masked.max(axis=1))
        s = ok & (best == strict)
        lz = ok & np.all(np.abs(g_ne[best] - g_ne[strict]) <= spacing + 1e-6, axis=1)
        err = np.linalg.norm(g_ne[best] - truth, axis=1)
        return s, lz, err, (d <= 3 * prior_sigma).sum(axis=1)

    drawn = truth + rng.normal(0.0, prior_sigma, truth.shape)
    p_s, p_l, p_err, n_cand = prior(drawn)
    t_s, t_l, _, _ = prior(truth)
    margin = sim[np.arange(len(sim)), order[:, 0]] - sim[np.arange(len(sim)), order[:, 1]]
    return {
        "strict1": top1 == strict, "strict5": rank < 5, "ap": _ap_single(rank), "lenient1": lenient,
        "prior_strict1": p_s, "prior_lenient1": p_l, "prior_truth_strict1": t_s, "prior_truth_lenient1": t_l,
        "global_error_m": np.linalg.norm(g_ne[top1] - truth, axis=1), "prior_error_m": p_err,
        "prior_candidates": n_cand, "margin": margin,
        "altitude": np.array([round(m["altitude_agl_m"]) for m in metas]),
    }


def _rate(x) -> float:
    return float(np.mean(x)) if len(x) else float("nan")


def summarise_d2s(out: dict, altitudes) -> dict:
    table = {}
    for alt in list(altitudes) + ["all"]:
        sel = np.ones_like(out["altitude"], bool) if alt == "all" else out["altitude"] == alt
        if not sel.any():
            continue
        table[f"{alt}m" if alt != "all" else "all"] = {
            "queries": int(sel.sum()),
            "R@1": _rate(out["strict1"][sel]), "R@5": _rate(out["strict5"][sel]), "AP": _rate(out["ap"][sel]),
            "R@1_lenient": _rate(out["lenient1"][sel]),
            "prior_R@1": _rate(out["prior_strict1"][sel]), "prior_R@1_lenient": _rate(out["prior_lenient1"][sel]),
            "prior_truth_centred_R@1": _rate(out["prior_truth_strict1"][sel]),
            "prior_truth_centred_R@1_lenient": _rate(out["prior_truth_lenient1"][sel]),
            "global_median_error_m": float(np.median(out["global_error_m"][sel])),
            "prior_median_error_m": float(np.median(out["prior_error_m"][sel])),
            "prior_mean_candidates": float(np.mean(out["prior_candidates"][sel])),
        }
    return table


def satellite_to_drone(s_desc, s_ids, q_desc, q_ids, q_alt, altitudes) -> dict:
    from mgs2net.evaluate import retrieval_metrics

    labels = {c: i for i, c in enumerate(sorted(set(s_ids) | set(q_ids)))}
    sl = torch.tensor([labels[c] for c in s_ids])
    table = {}
    for alt in altitudes:
        sel = np.where(q_alt == alt)[0]
        if not len(sel):
            continue
        ql = torch.tensor([labels[q_ids[i]] for i in sel])
        m = retrieval_metrics(s_desc, sl, q_desc[sel], ql, ks=(1, 5))
        table[f"{alt}m"] = {"queries": len(s_ids), "gallery": int(len(sel)), "R@1": m["R@1"], "R@5": m["R@5"], "AP": m["AP"]}
    return table


def evaluate_dataset(bundle, root: Path, split: str, depth_source, prior_sigma: float, seed: int) -> dict:
    from mgs2net.data.simulator import SimulatorPairs

    ds = SimulatorPairs(root)
    meta = ds.metadata()
    spacing = float(meta.get("grid_spacing_m") or meta["params"]["tile_size_m"] / 2)
    centres = {c: tuple(v) for c, v in ds.class_centres().items()}
    test = ds.test_split(split)
    model = bundle.model
    size = model.config.img_size_test
    t0 = time.perf_counter()
    q_desc = describe(model, test.query_drone, size, depth_source)
    g_desc = describe(model, test.gallery_satellite, size, depth_source)
    s_desc = describe(model, test.query_satellite, size, depth_source)
    n_images = len(test.query_drone) + len(test.gallery_satellite) + len(test.query_satellite)
    describe_s = time.perf_counter() - t0
    metas = [SimulatorPairs.pose(i) for i in test.query_drone]
    rng = np.random.default_rng([seed, 13])
    d2s = drone_to_satellite(q_desc, metas, g_desc, [i.class_id for i in test.gallery_satellite], centres, spacing,
                             prior_sigma, rng)
    q_alt = d2s["altitude"]
    # chance: the same queries, priors and gates, with random scores (seeded)
    chance_rng = np.random.default_rng([seed, 14])
    chance = drone_to_satellite(None, metas, None, [i.class_id for i in test.gallery_satellite], centres, spacing,
                                prior_sigma, np.random.default_rng([seed, 13]),
                                sim=chance_rng.random((len(metas), len(test.gallery_satellite))))
    s2d = satellite_to_drone(s_desc, [i.class_id for i in test.query_satellite], q_desc,
                             [i.class_id for i in test.query_drone], q_alt, sorted(set(q_alt.tolist())))
    return {
        "root": str(root), "split": split, "world": meta["source"][:120], "world_seed_sampling": meta["seed"],
        "query_protocol": "raw" if split.endswith("_raw") else meta["params"].get("query", "raw"),
        "grid_spacing_m": spacing, "tile_size_m": meta["params"]["tile_size_m"],
        "gallery_tiles": len(test.gallery_satellite), "drone_queries": len(test.query_drone),
        "chance_R@1": 1.0 / len(test.gallery_satellite),
        "drone_to_satellite": summarise_d2s(d2s, sorted(set(q_alt.tolist()))),
        "drone_to_satellite_chance": summarise_d2s(chance, sorted(set(q_alt.tolist()))),
        "satellite_to_drone": s2d,
        "describe_s_per_image": describe_s / max(n_images, 1),
        "_margins": d2s["margin"].tolist(), "_strict1": d2s["strict1"].astype(int).tolist(),
        "_lenient1": d2s["lenient1"].astype(int).tolist(), "_prior_strict1": d2s["prior_strict1"].astype(int).tolist(),
        "_strict5": d2s["strict5"].astype(int).tolist(), "_prior_lenient1": d2s["prior_lenient1"].astype(int).tolist(),
        "_altitude": q_alt.tolist(),
    }


def markdown(payload: dict) -> str:
    """The tables of a result as Markdown (percentages)."""
    pct = lambda x: "–" if x is None or x != x else f"{100 * x:.1f}"  # noqa: E731
    out = []
    for name, r in payload["results"].items():
        out.append(f"### {name} — {r['drone_queries']} drone queries, gallery of {r['gallery_tiles']} tiles "
                   f"({r['tile_size_m']:.0f} m, grid {r['grid_spacing_m']:.0f} m; chance R@1 {pct(r['chance_R@1'])} %)\n")
        out.append("| altitude | R@1 | R@5 | AP | R@1 lenient | prior R@1 | prior R@1 lenient | chance: R@1 lenient / prior R@1 / prior lenient | sat→drone R@1 | sat→drone R@5 | sat→drone AP |")
        out.append("|---|---|---|---|---|---|---|---|---|---|---|")
        d2s, ch, s2d = r["drone_to_satellite"], r["drone_to_satellite_chance"], r["satellite_to_drone"]
        for alt, v in d2s.items():
            c = ch[alt]
            b = s2d.get(alt, {})
            out.append(f"| {alt} | {pct(v['R@1'])} | {pct(v['R@5'])} | {pct(v['AP'])} | {pct(v['R@1_lenient'])} | "
                       f"{pct(v['prior_R@1'])} | {pct(v['prior_R@1_lenient'])} | {pct(c['R@1_lenient'])} / {pct(c['prior_R@1'])} / "
                       f"{pct(c['prior_R@1_lenient'])} | {pct(b.get('R@1'))} | {pct(b.get('R@5'))} | {pct(b.get('AP'))} |")
        out.append("")
    return "\n".join(out)


def depth_source(bundle, seed: int):
    """The depth a checkpoint was trained on: its recorded relative-depth degradation (seeded), or the stored depth."""
    from mgs2net.data.depth_sources import RelativeDepth, StoredDepth

    rel = bundle.data.relative_depth or {}
    if bundle.data.depth != "relative":
        return StoredDepth()
    return RelativeDepth(seed=seed, scale_range=tuple(rel.get("scale_range", (0.2, 5.0))),
                         shift_range=tuple(rel.get("shift_range", (0.0, 0.5))), noise_std=rel.get("noise_std", 0.03))


def emit(payload: dict, out: Path | None, md_path: Path | None, to_markdown) -> int:
    """Print the JSON; write it to ``out`` and ``to_markdown(payload)`` to ``md_path`` when given."""
    text = json.dumps(payload, indent=1)
    print(text)
    if out:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text + "\n")
    if md_path:
        md_path.parent.mkdir(parents=True, exist_ok=True)
        md_path.write_text(to_markdown(payload))
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", type=Path, default=None, help="default: the shipped model")
    ap.add_argument("--data", type=Path, required=True, help="procedural test-world pair dataset (grid, rectified + raw copy)")
    ap.add_argument("--osm-data", type=Path, default=None, help="Helsinki OSM pair dataset (same layout), cross-dataset")
    ap.add_argument("--prior-sigma", type=float, default=50.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--markdown", type=Path, default=None, help="also write the tables as Markdown")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)

    from mgs2net.shipped import SHIPPED_CHECKPOINT, load_checkpoint_bundle

    ckpt = args.checkpoint or SHIPPED_CHECKPOINT
    bundle = load_checkpoint_bundle(ckpt)
    depth = depth_source(bundle, args.seed)
    # baseline for the speed ratio: the model's batch-1 forward on random input, same run
    size = bundle.model.config.img_size_test
    x, dd = torch.randn(1, 3, size, size), torch.rand(1, 1, size, size) + 1
    bundle.model.describe(x, dd)
    t0 = time.perf_counter()
    for _ in range(10):
        bundle.model.describe(x, dd)
    batch1_s = (time.perf_counter() - t0) / 10

    results = {}
    sets = [("procedural", args.data, "test"), ("procedural", args.data, "test_raw")]
    if args.osm_data is not None:
        sets += [("helsinki_osm", args.osm_data, "test"), ("helsinki_osm", args.osm_data, "test_raw")]
    for name, root, split in sets:
        if not (root / split).is_dir():
            continue
        r = evaluate_dataset(bundle, root, split, depth, args.prior_sigma, args.seed)
        results[f"{name}/{r['query_protocol']}"] = r
        print(f"{name}/{r['query_protocol']}: " + ", ".join(
            f"{k} R@1 {100 * v['R@1']:.1f} len {100 * v['R@1_lenient']:.1f} prior-len {100 * v['prior_R@1_lenient']:.1f}"
            for k, v in r["drone_to_satellite"].items()), file=sys.stderr)
    rect = results.get("procedural/rectified", {}).get("drone_to_satellite", {})
    cal = None
    if bundle.calibration is not None and "procedural/rectified" in results:
        from mgs2net.calibration import reliability

        r = results["procedural/rectified"]
        rel_ = reliability(bundle.calibration(np.array(r["_margins"])), np.array(r["_strict1"]))
        cal = {k: rel_[k] for k in ("ece", "brier", "accuracy", "mean_confidence", "count")}
    for r in results.values():
        for k in [k for k in r if k.startswith("_")]:  # per-query arrays: not part of the JSON
            r.pop(k)
    payload = {
        "benchmark": "cvgl_accuracy",
        "checkpoint": str(ckpt),
        "preset": bundle.model.config.preset, "variant": bundle.model.config.variant,
        "data_settings": bundle.data.to_dict(),
        "seed": args.seed, "prior_sigma_m": args.prior_sigma,
        "prior_recall_at_1_lenient_200m": rect.get("200m", {}).get("prior_R@1_lenient"),
        "prior_recall_at_1_lenient_150m": rect.get("150m", {}).get("prior_R@1_lenient"),
        "global_recall_at_1_lenient_200m": rect.get("200m", {}).get("R@1_lenient"),
        "targets": {"prior_recall_at_1_lenient_200m": 0.95, "prior_recall_at_1_lenient_150m": 0.90,
                    "global_recall_at_1_lenient_200m": 0.60},
        "calibration_on_test_strict_top1": cal,
        "speed": {"model_batch1_s": batch1_s,
                  "describe_s_per_image_vs_batch1": {k: r["describe_s_per_image"] / batch1_s for k, r in results.items()}},
        "results": results,
        "machine": {"platform": platform.platform(), "torch": torch.__version__, "threads": args.threads},
    }
    return emit(payload, args.out, args.markdown, markdown)


if __name__ == "__main__":
    raise SystemExit(main())
