"""Real-time factor of one CVGL closed-loop flight given the whole machine (default scenario),
against a baseline flown alternately in the same run.

    python benchmarks/closed_loop_speed.py --duration 600 --seed 1 --cores 2 --rounds 2 [--out FILE]
    python benchmarks/closed_loop_speed.py --seeds 1 2 3 4 5 --backend gtsam --open-loop --baseline /path/to/checkout
    python benchmarks/closed_loop_speed.py --duration 600 --baseline /path/to/older/checkout --rounds 2

The flight runs as ``navfuse run`` runs it on ``--cores`` (the fix in its worker process on ≥ 2
cores), GNSS lost at 60 s, the shipped model. Each round flies the baseline, then this code, each
in a fresh interpreter. The baseline is, by default, this code with the fix worker on one lane
(``fix_worker_lanes=1``: the fix's pieces on one thread, as before ``sim.lanes``); with
``--baseline CHECKOUT`` it is another checkout of navfuse (``PYTHONPATH=CHECKOUT``), for comparing
two versions of the code. The machine's own speed drifts (≈ 20 % between windows on the 2-core VM
the numbers in ``docs/results/closed_loop.md`` come from), so only flights of one run compare:
the JSON gives each flight and the per-round ratio of real-time factors (this / baseline).

Each flight reports the real-time factor of the whole run and of its loop (set-up excluded), the
loop's wait for fixes (and the part of it spent on the worker's set-up), the loop's thread CPU,
the thread budget, and horizontal RMSE and fix availability against the truth (the same to the
bit for both flights when the change only moves work between threads).

Terrain: a flight over the procedural city keeps the tiles its terrain worker generated
(``navfuse.closed_loop.terrain_store``), and a later flight over the same world reads them. Each
flight's JSON says how many of its world's tiles were stored before it flew
(``terrain_tiles_stored_before``; None for a navfuse without the cache); ``--cold`` makes this
code's flights generate theirs as a first flight does.

``--single`` flies one flight in this interpreter and prints its JSON (what each round runs).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from closed_loop import _emit  # noqa: E402  (the benchmarks' JSON print and --out)

HERE = Path(__file__).resolve().parents[1]


def fly(duration: float, seed: int, cores: int, lanes: int | None, backend: str = "eskf", open_loop: bool = False) -> dict:
    """One flight in this interpreter (navfuse from ``sys.path``); its timing and accuracy."""
    import inspect

    from navfuse.closed_loop import ClosedLoopRun, run_config_from_dict

    study = {"duration_s": duration, "seed": seed, "gnss_denied": [[60.0, None]], "fix_source": {"kind": "cvgl"},
             "estimator": {"backend": backend}, "report": {"plots": False, "html": False}}
    kwargs = {"open_loop": open_loop}
    if lanes is not None:
        if "fix_worker_lanes" not in inspect.signature(ClosedLoopRun).parameters:
            raise SystemExit("this navfuse has no fix worker lanes (--lanes needs sim.lanes)")
        kwargs["fix_worker_lanes"] = lanes
    cfg = run_config_from_dict(study)
    stored = _stored_tiles(cfg)
    with tempfile.TemporaryDirectory() as tmp:
        m = ClosedLoopRun(cfg, Path(tmp) / "run", cores=cores, **kwargs).run().metrics
    t = m["timing"]
    import navfuse

    return {"code": str(Path(navfuse.__file__).resolve().parents[1]), "seed": seed, "backend": backend,
            "closed_loop": not open_loop, "fix_worker": t.get("fix_worker"),
            "realtime_factor": t["realtime_factor"], "loop_realtime_factor": t["loop_realtime_factor"], "wall_s": t["wall_s"],
            "fix_wait_s": t["fix_wait_s"], "fix_worker_setup_wait_s": t.get("fix_worker_setup_wait_s", 0.0),
            "fix_worker_busy_wall_s": t.get("fix_worker_busy_wall_s"), "loop_cpu_s": t["loop_cpu_s"],
            "threads": t.get("threads"), "load_avg": t.get("load_avg"),
            "horizontal_rmse_m": m["fused"]["horizontal_rmse_m"], "fix_availability": m["fixes"]["fix_availability"],
            "terrain_tiles_stored_before": stored}


def _stored_tiles(cfg) -> int | None:
    """Tiles of the flight's world already in the terrain cache before it flew (None: this navfuse
    keeps none between runs, or the cache is off): a later flight reads them instead of generating them."""
    try:
        from navfuse.closed_loop import load_run_scenario, terrain_store
    except ImportError:
        return None
    store = terrain_store(cfg, load_run_scenario(cfg))
    return None if store is None else (len(list(store.glob("tile_*.npz"))) if store.is_dir() else 0)


def _flight_in_subprocess(code: Path, args, seed: int, lanes: int | None, cold: bool = False) -> dict:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--single", "--duration", str(args.duration),
           "--seeds", str(seed), "--cores", str(args.cores), "--backend", args.backend]
    if args.open_loop:
        cmd.append("--open-loop")
    if lanes is not None:
        cmd += ["--lanes", str(lanes)]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(code), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)}
    if cold:
        env["NAVFUSE_TERRAIN_CACHE_MB"] = "0"  # the terrain generated during the flight, none kept
    out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True).stdout
    return json.loads(out[out.index("{"):])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=600.0, help="flight length, s (GNSS lost at 60 s)")
    ap.add_argument("--seeds", "--seed", type=int, nargs="+", default=[1], help="each round flies each seed")
    ap.add_argument("--backend", default="eskf", choices=["eskf", "gtsam"])
    ap.add_argument("--open-loop", action="store_true", help="guidance by the truth (same seed, same sensor noise)")
    ap.add_argument("--cores", type=int, default=len(os.sched_getaffinity(0)))
    ap.add_argument("--rounds", type=int, default=1, help="baseline/this pairs, flown alternately")
    ap.add_argument("--baseline", type=Path, default=None,
                    help="a checkout of navfuse to compare with (default: this code with the fix worker on one lane)")
    ap.add_argument("--cold", action="store_true",
                    help="this code's flights generate their terrain as they fly (NAVFUSE_TERRAIN_CACHE_MB=0), "
                         "as a first flight over a world does; by default they read the tiles an earlier flight stored")
    ap.add_argument("--lanes", type=int, default=None, help=argparse.SUPPRESS)  # --single: the fix worker's lanes
    ap.add_argument("--single", action="store_true", help="fly one flight here and print its JSON")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    if args.rounds < 1:
        ap.error("--rounds must be at least 1")
    if args.baseline is not None and not (args.baseline / "navfuse" / "closed_loop.py").is_file():
        ap.error(f"--baseline {args.baseline}: not a navfuse checkout (no navfuse/closed_loop.py)")
    if args.single:
        print(json.dumps(fly(args.duration, args.seeds[0], args.cores, args.lanes, args.backend, args.open_loop)))
        return 0
    base_code, base_lanes = (args.baseline.resolve(), None) if args.baseline is not None else (HERE, 1)
    rounds = []
    for r in range(args.rounds):
        for seed in args.seeds:
            print(f"round {r + 1}/{args.rounds}, seed {seed}: baseline ({base_code}{', 1 lane' if base_lanes else ''})",
                  file=sys.stderr)
            base = _flight_in_subprocess(base_code, args, seed, base_lanes)
            print(f"round {r + 1}/{args.rounds}, seed {seed}: this code ({HERE})", file=sys.stderr)
            this = _flight_in_subprocess(HERE, args, seed, None, args.cold)
            rounds.append({"seed": seed, "baseline": base, "this": this,
                           "realtime_factor_ratio": this["realtime_factor"] / base["realtime_factor"],
                           "same_result": this["horizontal_rmse_m"] == base["horizontal_rmse_m"]})
    ratios = [x["realtime_factor_ratio"] for x in rounds]
    out = {"benchmark": "closed_loop_speed", "command": "python benchmarks/closed_loop_speed.py " + " ".join(argv or sys.argv[1:]),
           "duration_s": args.duration, "seeds": args.seeds, "backend": args.backend,
           "loop": "open" if args.open_loop else "closed", "cores": args.cores,
           "baseline": str(base_code) + (" with fix_worker_lanes=1" if base_lanes else ""),
           "terrain": "generated in flight (--cold)" if args.cold else "read from the terrain cache where stored",
           "realtime_factor": [x["this"]["realtime_factor"] for x in rounds],
           "realtime_factor_mean": sum(x["this"]["realtime_factor"] for x in rounds) / len(rounds),
           "realtime_factor_worst": min(x["this"]["realtime_factor"] for x in rounds),
           "baseline_realtime_factor": [x["baseline"]["realtime_factor"] for x in rounds],
           "realtime_factor_ratio": ratios, "realtime_factor_ratio_mean": sum(ratios) / len(ratios),
           "realtime_factor_ratio_worst": min(ratios), "rounds": rounds}
    return _emit(out, args.out)


if __name__ == "__main__":
    raise SystemExit(main())
