"""Does adding the Helsinki OSM world to the training data help the held-out score?

Two arms, same everything else: the ``cpu`` preset's full variant trained from scratch on
the procedural training worlds (``--data``, repeat) alone, and on those plus Helsinki OSM
training pairs (``--osm-train``, repeat), with the ablation's settings (``--steps``,
neighbour hard negatives in 30 % of the batches from 30 % of the run, relative depth, one
thread), for each seed of ``--seeds``. Each run is measured exactly as
``benchmarks/cvgl_ablation.py`` / ``benchmarks/cvgl_accuracy.py`` measure (rectified
queries, the whole test block as gallery, prior σ 50 m, evaluation seed ``--eval-seed``
for the relative-depth degradation and the prior draws, the same for every run) on the
procedural held-out world (``--test-data``) and on the held-out Helsinki block
(``--osm-test``).

Runs live in ``WORK/<arm>_seed<S>`` (``arm``: ``procedural`` or ``with_osm``) or where
``--run ARM:SEED=PATH`` says (e.g. an existing ablation run); a run whose ``last.pt``
holds ``--steps`` steps is evaluated without retraining, an interrupted one resumes.

Also written: the Helsinki training data's geometry against the test block — the smallest
distance from any training tile or rectified training query's ground footprint
(:func:`sim.world.pairs.rectified_footprint_ne`) to the test tiles and to the test queries'
footprints (the script stops if one overlaps) — and how many class slots of the training
batches each dataset got (the trainer's own batch schedule, replayed without images): the
sampler draws classes uniformly, so the Helsinki classes take their share from the
procedural ones.

Numbers: R@1 / R@5 / AP / lenient R@1 / prior-constrained R@1 (strict and lenient) over
all altitudes, the issue's target keys, binomial standard errors √(p(1−p)/n) of the rates,
and per seed the paired difference (with Helsinki − without) of strict and lenient R@1
over the same queries with its standard error.

    python benchmarks/cvgl_helsinki_in_training.py --data train_w1 --data train_w2 \\
        --osm-train train_osm/south --osm-train train_osm/north --test-data test_w3 \\
        --osm-test test_osm --seeds 0 1 --steps 1000 --work WORK \\
        --run procedural:0=WORK_ABLATION/full --out docs/results/cvgl_helsinki_in_training.json

Prints JSON (and writes it with ``--out``). Not part of the test suite (an hour per seed here).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from cvgl_ablation import steps_per_s, train, trained_steps  # noqa: E402
from cvgl_accuracy import depth_source, emit, evaluate_dataset  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
ARMS = ("procedural", "with_osm")
KEYS = ("R@1", "R@5", "AP", "R@1_lenient", "prior_R@1", "prior_R@1_lenient")


def _read(path: Path) -> dict:
    return json.loads(path.read_text())


def geometry(osm_train: list[Path], osm_test: Path) -> dict:
    """Smallest distances (m) from the Helsinki training footprints to the test block."""
    from shapely.geometry import MultiPoint, box
    from shapely.ops import unary_union

    from sim.world.pairs import rectified_footprint_ne

    def square(n, e, half):
        return box(e - half, n - half, e + half, n + half)

    def hull(meta):
        fp = rectified_footprint_ne(meta)
        if fp is None:
            raise SystemExit(f"a query's footprint does not meet the ground: {meta.get('class_id')}")
        return MultiPoint([(e, n) for n, e in fp]).convex_hull

    test = _read(osm_test / "dataset.json")
    half = test["params"]["tile_size_m"] / 2
    tiles = unary_union([square(*c["centre_ne_m"], half) for c in test["classes"]])
    queries = unary_union([hull(_read(f)) for f in sorted((osm_test / "test" / "query_drone").glob("*/*.json"))])
    out = {"test_tiles_bounds_ne_m": _bounds(tiles), "test_query_footprints_bounds_ne_m": _bounds(queries), "training": {}}
    for root in osm_train:
        meta = _read(root / "dataset.json")
        shapes = [square(*c["centre_ne_m"], meta["params"]["tile_size_m"] / 2) for c in meta["classes"]]
        drone = sorted([*root.glob("train/drone/*/*.json"), *root.glob("*/query_drone/*/*.json")])  # gallery_drone: copies
        shapes += [hull(_read(f)) for f in drone]
        if meta["source"].split(":procedural")[0] != test["source"].split(":procedural")[0]:
            raise SystemExit(f"{root} is not rendered from the test block's OSM extract")
        r = {"places": len(meta["classes"]), "drone_frames": len(drone),
             "splits": {s: sum(c["split"] == s for c in meta["classes"]) for s in ("train", "val")},
             "tile_centres_bounds_ne_m": _bounds(MultiPoint([(c["centre_ne_m"][1], c["centre_ne_m"][0]) for c in meta["classes"]])),
             "min_distance_to_test_tiles_m": float(min(s.distance(tiles) for s in shapes)),
             "min_distance_to_test_query_footprints_m": float(min(s.distance(queries) for s in shapes)),
             "command_params": {k: meta["params"][k] for k in ("seed", "grid_origin_ne_m", "grid_rows", "split_gap_m",
                                                               "train_classes", "val_classes", "frames_per_class")}}
        if r["min_distance_to_test_tiles_m"] <= 0 or r["min_distance_to_test_query_footprints_m"] <= 0:
            raise SystemExit(f"{root}: a training tile or query footprint overlaps the test block: {r}")
        out["training"][str(root)] = r
    return out


def _bounds(geom) -> dict:
    e0, n0, e1, n1 = geom.bounds
    return {"north": [round(n0, 1), round(n1, 1)], "east": [round(e0, 1), round(e1, 1)]}


def class_slots(data: list[Path], run: Path) -> dict:
    """Class slots per training dataset over the run's batches: the trainer's schedule for the
    run's stored training configuration, replayed without images."""
    from mgs2net.data.simulator import SimulatorPairs, merge_pair_splits
    from mgs2net.train import TrainConfig, _neighbours, epoch_items

    split = merge_pair_splits([SimulatorPairs(d).train_split() for d in data])
    cfg = TrainConfig.model_validate(torch.load(run / "last.pt", map_location="cpu", weights_only=True)["train_config"])
    steps = cfg.steps
    per_epoch = len(split.drone) // cfg.batch_size
    neighbours = _neighbours(split, sorted(split.drone), cfg.batch_size) if cfg.neighbour_batch_fraction > 0 else None
    block = 1 + cfg.drones_per_class
    counts = np.zeros(len(data), int)
    step = 0
    for epoch in range(steps // per_epoch + 1):
        items, _ = epoch_items(split, cfg, epoch, steps, per_epoch, neighbours)
        sats = items[::block]
        for b in range(per_epoch):
            if step >= steps:
                break
            for it in sats[b * cfg.batch_size:(b + 1) * cfg.batch_size]:
                counts[int(it.class_id.split("/")[0])] += 1
            step += 1
    total = int(counts.sum())
    return {"classes": {str(d): len(SimulatorPairs(d).train_split().drone) for d in data},
            "batch_classes": cfg.batch_size, "steps": steps,
            "class_slots": {str(d): int(c) for d, c in zip(data, counts)}, "total_slots": total}


def se(p: float, n: int) -> float:
    return float(np.sqrt(p * (1 - p) / n)) if n else float("nan")


def summary(r: dict) -> dict:
    d = r["drone_to_satellite"]["all"]
    n = d["queries"]
    out = {"queries": n, "gallery_tiles": r["gallery_tiles"]}
    for k in KEYS:
        out[k] = d[k]
        if k != "AP":
            out[f"{k}_se"] = se(d[k], n)
    for alt in ("150m", "200m"):
        a = r["drone_to_satellite"].get(alt)
        if a:
            out[f"prior_R@1_lenient_{alt}"] = a["prior_R@1_lenient"]
            out[f"R@1_lenient_{alt}"] = a["R@1_lenient"]
            out[f"queries_{alt}"] = a["queries"]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, action="append", required=True, help="procedural training pair dataset (repeat)")
    ap.add_argument("--osm-train", type=Path, action="append", required=True, help="Helsinki OSM training pairs (repeat)")
    ap.add_argument("--test-data", type=Path, required=True, help="procedural held-out world (grid, rectified)")
    ap.add_argument("--osm-test", type=Path, required=True, help="Helsinki held-out block (grid, rectified)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--neighbour-batches", type=float, default=0.3)
    ap.add_argument("--neighbour-from", type=float, default=0.3)
    ap.add_argument("--eval-seed", type=int, default=0, help="seed of the evaluation's depth degradation and priors")
    ap.add_argument("--prior-sigma", type=float, default=50.0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--run", action="append", default=[], help="ARM:SEED=PATH, an existing run folder to use")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    for d in [*args.data, *args.osm_train, args.test_data, args.osm_test]:
        if not (d / "dataset.json").is_file():
            ap.error(f"no pair dataset at {d} (no dataset.json)")
    given = {}
    for spec in args.run:
        try:
            key, path = spec.split("=", 1)
            arm, seed = key.split(":")
            if arm not in ARMS:
                raise ValueError
            given[(arm, int(seed))] = Path(path)
        except ValueError:
            ap.error(f"--run {spec!r}: expected ARM:SEED=PATH with ARM one of {ARMS}")
    torch.set_num_threads(args.threads)

    from mgs2net.shipped import load_checkpoint_bundle

    geo = geometry(args.osm_train, args.osm_test)
    arms_data = {"procedural": list(args.data), "with_osm": [*args.data, *args.osm_train]}
    runs, per_query = {}, {}
    for seed in args.seeds:
        for arm in ARMS:
            run = given.get((arm, seed), args.work / f"{arm}_seed{seed}")
            targs = SimpleNamespace(data=arms_data[arm], seed=seed, steps=args.steps, neighbour_batches=args.neighbour_batches,
                                    neighbour_from=args.neighbour_from, threads=args.threads, relative_depth=True)
            timing = train("full", run, targs) if trained_steps(run) < args.steps else {"trained_now": False}
            timing.update(steps=trained_steps(run), steps_per_s=steps_per_s(run))
            command = (run / "command.txt").read_text().strip() if (run / "command.txt").is_file() else None
            bundle = load_checkpoint_bundle(run / "last.pt")
            res = {}
            for name, root in (("procedural_test_w3", args.test_data), ("helsinki_test", args.osm_test)):
                t0 = time.perf_counter()
                r = evaluate_dataset(bundle, root, "test", depth_source(bundle, args.eval_seed), args.prior_sigma, args.eval_seed)
                per_query[(arm, seed, name)] = {k: np.array(r[f"_{k}"]) for k in ("strict1", "lenient1", "prior_strict1")}
                res[name] = {"summary": summary(r), "drone_to_satellite": r["drone_to_satellite"],
                             "satellite_to_drone": r["satellite_to_drone"], "eval_wall_s": time.perf_counter() - t0}
                s = res[name]["summary"]
                print(f"[{arm} seed {seed}] {name}: R@1 {100 * s['R@1']:.1f} ± {100 * s['R@1_se']:.1f}, lenient "
                      f"{100 * s['R@1_lenient']:.1f}, AP {100 * s['AP']:.1f}", file=sys.stderr, flush=True)
            runs[f"{arm}_seed{seed}"] = {"arm": arm, "seed": seed, "run": str(run), "command": command,
                                         "training_data": [str(d) for d in arms_data[arm]], "timing": timing,
                                         "class_slots": class_slots(arms_data[arm], run),
                                         "results": res}
    diffs = {}
    for seed in args.seeds:
        for name in ("procedural_test_w3", "helsinki_test"):
            a, b = per_query[("procedural", seed, name)], per_query[("with_osm", seed, name)]
            row = {}
            for k in ("strict1", "lenient1", "prior_strict1"):
                d = b[k].astype(float) - a[k].astype(float)
                row[k] = {"difference": float(d.mean()), "se_paired": float(d.std(ddof=1) / np.sqrt(len(d))),
                          "queries_only_with_osm_right": int(((b[k] == 1) & (a[k] == 0)).sum()),
                          "queries_only_without_right": int(((a[k] == 1) & (b[k] == 0)).sum())}
            diffs[f"seed{seed}/{name}"] = row
    payload = {
        "benchmark": "cvgl_helsinki_in_training", "preset": "cpu", "variant": "full", "steps": args.steps,
        "seeds": args.seeds, "eval_seed": args.eval_seed, "prior_sigma_m": args.prior_sigma,
        "settings": {"relative_depth": True, "neighbour_batches": args.neighbour_batches,
                     "neighbour_from": args.neighbour_from, "threads": args.threads},
        "procedural_training_data": [str(d) for d in args.data], "helsinki_training_data": [str(d) for d in args.osm_train],
        "test_data": {"procedural_test_w3": str(args.test_data), "helsinki_test": str(args.osm_test)},
        "helsinki_geometry": geo, "runs": runs, "paired_differences_with_minus_without": diffs,
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "torch": torch.__version__},
    }
    return emit(payload, args.out, None, None)


if __name__ == "__main__":
    raise SystemExit(main())
