"""Real-time factor of one CVGL closed-loop flight given the whole machine (default scenario).

    python benchmarks/closed_loop_speed.py --duration 600 --seed 1 --cores 2 [--out FILE]

The flight runs as ``navfuse run`` runs it on ``--cores`` (the fix in its worker process on ≥ 2
cores), GNSS lost at 60 s, the shipped model. Prints JSON: the real-time factor of the whole run
and of its loop (set-up excluded), the loop's wait for fixes (and the part of it spent on the
worker's set-up), the loop's thread CPU, horizontal RMSE and fix availability against the truth.

Speed on a shared machine moves with the load and the machine itself: compare two versions of the
code by running this script alternately for each (``PYTHONPATH=<checkout>``) in one quiet window,
as ``docs/results/closed_loop.md`` does.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from closed_loop import _emit  # noqa: E402  (the benchmarks' JSON print and --out)

ROOT = Path(os.environ.get("PYTHONPATH", "").split(os.pathsep)[0] or Path(__file__).resolve().parents[1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=600.0, help="flight length, s (GNSS lost at 60 s)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--cores", type=int, default=len(os.sched_getaffinity(0)))
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    from navfuse.closed_loop import ClosedLoopRun, run_config_from_dict

    study = {"duration_s": args.duration, "seed": args.seed, "gnss_denied": [[60.0, None]], "fix_source": {"kind": "cvgl"},
             "report": {"plots": False, "html": False}}
    with tempfile.TemporaryDirectory() as tmp:
        m = ClosedLoopRun(run_config_from_dict(study), Path(tmp) / "run", cores=args.cores).run().metrics
    t = m["timing"]
    out = {"benchmark": "closed_loop_speed", "command": "python benchmarks/closed_loop_speed.py " + " ".join(argv or sys.argv[1:]),
           "code": str(ROOT), "duration_s": args.duration, "seed": args.seed, "cores": args.cores, "fix_worker": t.get("fix_worker"),
           "realtime_factor": t["realtime_factor"], "loop_realtime_factor": t["loop_realtime_factor"], "wall_s": t["wall_s"],
           "fix_wait_s": t["fix_wait_s"], "fix_worker_setup_wait_s": t.get("fix_worker_setup_wait_s", 0.0),
           "loop_cpu_s": t["loop_cpu_s"], "load_avg": t.get("load_avg"), "threads": t.get("threads"),
           "fix_worker_busy_wall_s": t.get("fix_worker_busy_wall_s"),
           "horizontal_rmse_m": m["fused"]["horizontal_rmse_m"], "fix_availability": m["fixes"]["fix_availability"]}
    return _emit(out, args.out)


if __name__ == "__main__":
    raise SystemExit(main())
