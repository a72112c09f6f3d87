"""Factor-graph update cost over a long flight: is it flat?

Flies the default scenario (c172x loop, 200 m AGL, consumer IMU 200 Hz, baro, heading,
odometry) for ``duration_s`` with the JSBSim simulator, feeds the ``gtsam`` backend in
arrival order with the acceptance benchmark's parametric fixes (1 Hz, σ 5 m, 10 %
outliers, 0.3 s latency) from the start, and reports the wall time of every keyframe
update (``FactorGraphEstimator.update_times_s``: smoother update + reading the newest
keys and their marginals). The baseline is the same run's first 10 minutes: the last
10 minutes' median over the first's is the flatness ratio. Memory: the smoother's factor
count and the process RSS at the end of the first and of the last window.

    python benchmarks/gtsam_cost.py --duration-s 3600 --seed 1 --out gtsam_cost.json

Prints JSON (seed included). Not part of the test suite.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

WINDOW_S = 600.0


def _rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return float(line.split()[1]) / 1024.0
    return float("nan")


def _fly(duration_s: float, seed: int):
    from sim.flight.simulator import simulate
    from sim.scenario import load_scenario

    base = load_scenario(None)
    data = base.model_dump()
    data["duration_s"] = float(duration_s)
    data["seed"] = int(seed)
    return simulate(type(base).model_validate(data))


def _events(flight, fixes) -> list[tuple[float, int, str, object]]:
    events: list[tuple[float, int, str, object]] = []
    for kind in ("baro", "heading", "odometry"):
        events += [(float(r["t"]), 1, kind, r) for r in getattr(flight, kind)]
    events += [(f.t_arrival, 0, "fix", f) for f in fixes]
    events.sort(key=lambda e: (e[0], e[1]))
    return events



def _window_stats(times_ms: np.ndarray) -> dict[str, float]:
    return {
        "median": float(np.median(times_ms)),
        "p90": float(np.percentile(times_ms, 90)),
        "max": float(np.max(times_ms)),
        "count": int(len(times_ms)),
    }


def measure_update_cost(duration_s: float = 3600.0, seed: int = 1, progress: bool = False) -> dict:
    """Fly ``duration_s`` s (seeded), run the gtsam backend, return cost statistics (ms, MB, m)."""
    from navfuse.estimators.base import EstimatorConfig
    from navfuse.estimators.factor_graph import FactorGraphEstimator
    from navfuse.fixsources.parametric import ParametricFixSource
    from navfuse.runner import feed_log_row
    from navfuse.records import ImuSample
    from navfuse.runner import acceptance_fixes, imu_noise_for_grade, initial_covariance, InitSigma

    t_wall = time.perf_counter()
    flight = _fly(duration_s, seed)
    t_fly = time.perf_counter() - t_wall
    grade = flight.metadata.get("scenario", {}).get("sensors", {}).get("imu", {}).get("grade", "consumer")
    imu_noise = imu_noise_for_grade(grade, EstimatorConfig().imu)
    config = EstimatorConfig(backend="gtsam", imu=imu_noise)
    fix_cfg = acceptance_fixes().model_copy(update={"seed": int(seed) * 1000 + 2, "dropouts": []})
    t0, t_end = float(flight.truth["t"][0]), float(flight.truth["t"][-1])
    fixes = ParametricFixSource(fix_cfg).fixes(flight.truth, flight.origin, t0 + 1.0, t_end + 1e-9)

    est = FactorGraphEstimator(flight.origin, config)
    row = flight.truth[0]
    est.initialize(t0, row["p_ned"], row["v_ned"], row["q_nb"], initial_covariance(InitSigma(), imu_noise))
    events = _events(flight, fixes)
    imu = flight.imu
    t_list, f_list, w_list = imu["t"].tolist(), imu["f_b"].tolist(), imu["omega_b"].tolist()
    truth_p = flight.truth["p_ned"]
    errors_m, snapshots = [], {}
    window_end = min(WINDOW_S, duration_s)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(t_list), unit="imu", desc="gtsam", file=sys.stderr, mininterval=2.0)
    t_fuse = time.perf_counter()
    e = 0
    for i in range(1, len(t_list)):
        t = t_list[i]
        est.feed_imu(ImuSample(t, f_list[i], w_list[i]))
        while e < len(events) and events[e][0] <= t:
            feed_log_row(est, events[e][2], events[e][3])
            e += 1
        if i % 200 == 0:
            errors_m.append(float(np.hypot(*(est.estimate().p_ned[:2] - truth_p[i][:2]))))
        if "first" not in snapshots and t >= window_end:
            snapshots["first"] = (est._smoother.getFactors().nrFactors(), _rss_mb())
        if bar is not None and i % 2000 == 0:
            bar.update(2000)
    snapshots["last"] = (est._smoother.getFactors().nrFactors(), _rss_mb())
    t_fuse = time.perf_counter() - t_fuse
    if bar is not None:
        bar.close()

    update_ms = np.asarray(est.update_times_s) * 1e3
    per_window = int(round(WINDOW_S * config.keyframe_rate_hz))
    first, last = update_ms[:per_window], update_ms[-per_window:]
    first_stats, last_stats = _window_stats(first), _window_stats(last)
    return {
        "benchmark": "gtsam_cost",
        "seed": int(seed),
        "duration_s": float(duration_s),
        "keyframe_rate_hz": config.keyframe_rate_hz,
        "smoother_lag_s": config.smoother_lag_s,
        "imu_grade": grade,
        "gtsam_update_ms_median": float(np.median(update_ms)),
        "gtsam_update_ms_p90": float(np.percentile(update_ms, 90)),
        "gtsam_update_ms_median_first_10min": first_stats["median"],
        "gtsam_update_ms_median_last_10min": last_stats["median"],
        "gtsam_update_cost_ratio_last_vs_first_10min": last_stats["median"] / first_stats["median"],
        "first_10min": first_stats,
        "last_10min": last_stats,
        "smoother_factors_after_first_10min": int(snapshots["first"][0]),
        "smoother_factors_at_end": int(snapshots["last"][0]),
        "rss_mb_after_first_10min": snapshots["first"][1],
        "rss_mb_at_end": snapshots["last"][1],
        "updates": int(len(update_ms)),
        "horizontal_rmse_m": float(np.sqrt(np.mean(np.square(errors_m)))),
        "horizontal_max_m": float(np.max(errors_m)),
        "counters": dict(est.counters),
        "reset_counter": est.reset_counter,
        "wall_fly_s": t_fly,
        "wall_fuse_s": t_fuse,
        "machine": "shared CPU; timings are wall clock",
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration-s", type=float, default=3600.0)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    parser.add_argument("--progress", action="store_true")
    args = parser.parse_args(argv)
    result = measure_update_cost(args.duration_s, args.seed, progress=args.progress)
    text = json.dumps(result, indent=2)
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
