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

``--study``: what the factor graph costs per simulated second on the fusion acceptance study
(``navfuse.runner.run_study``, default scenario, 600 s, ``StudyConfig(seed=…, estimator=gtsam)``;
``--no-odometry``: without odometry), and what it computed: the calling thread's CPU time inside the
backend's public calls (IMU blocks, aids, fixes, ``estimate()``; the flight, the IMU-only ESKF and
the recorder excluded), and a digest (sha256, 16 hex digits) of the recorded estimates (times, position,
velocity, attitude, covariance — their doubles), the input counters and every aid decision. A change that
only makes the backend faster leaves the digest as it was. With ``--baseline CHECKOUT --pairs N``
each pair flies that checkout of navfuse (``PYTHONPATH=CHECKOUT``), then this one, each in a fresh
interpreter; the machine's speed drifts, so only the two flights of a pair compare (their CPU ratio).

    python benchmarks/gtsam_cost.py --study --seed 1 --baseline /path/to/older/checkout --pairs 3

``--closed-loop-s S``: the same for one closed-loop flight of ``S`` s instead (``navfuse.closed_loop.ClosedLoopRun``,
default scenario, GNSS lost at 60 s, the parametric fix source, the gtsam backend, 2 cores): the backend's
thread CPU (guidance's ``estimate()`` included), the loop's CPU and real-time factor, the horizontal RMSE
(``repr``: every digit) and the sha256 of the run's ``estimates.npy``.

Prints JSON (seed included). Not part of the test suite.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import subprocess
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


#: The backend's public calls whose thread CPU ``--study`` counts (nested calls counted once).
TIMED_CALLS = ("feed_imu_rows", "feed_imu", "feed_fix", "feed_baro", "feed_heading", "feed_odometry", "estimate",
               "estimate_at", "initialize")


def _time_calls(estimator, total: list[float]) -> None:
    """Wrap ``estimator``'s :data:`TIMED_CALLS` so that ``total[0]`` sums the thread CPU spent in them."""
    depth = [0]

    def timed(call):
        def wrapper(*args, **kwargs):
            if depth[0]:
                return call(*args, **kwargs)
            depth[0] += 1
            start = time.thread_time()
            try:
                return call(*args, **kwargs)
            finally:
                total[0] += time.thread_time() - start
                depth[0] -= 1

        return wrapper

    for name in TIMED_CALLS:
        setattr(estimator, name, timed(getattr(estimator, name)))


def study_digest(result) -> str:
    """sha256 (16 hex digits) of a study's recorded estimates, input counters and aid decisions."""
    h = hashlib.sha256()
    fused = result.fused
    for array in (fused.t, fused.p_ned, fused.v_ned, fused.q_nb, fused.cov):
        h.update(np.ascontiguousarray(array, dtype=float).tobytes())
    h.update(json.dumps(dict(result.counters), sort_keys=True).encode())
    h.update(repr([(a.t, a.source, a.fused, a.reason, a.test_ratio) for a in result.aid_log]).encode())
    return h.hexdigest()[:16]


@contextlib.contextmanager
def _gtsam_timed(total: list):
    """While inside, every gtsam estimator ``navfuse.estimators.create`` makes adds the thread CPU of
    its public calls to ``total[0]`` (run_study and ClosedLoopRun import ``create`` at each run)."""
    import navfuse.estimators as estimators

    create = estimators.create

    def create_timed(origin, est_config):
        estimator = create(origin, est_config)
        if est_config.backend == "gtsam":
            _time_calls(estimator, total)
        return estimator

    estimators.create = create_timed
    try:
        yield
    finally:
        estimators.create = create


def measure_study(seed: int = 1, use_odometry: bool = True) -> dict:
    """The fusion study (seed ``seed``) with the gtsam backend: its digest and the backend's thread CPU."""
    import navfuse
    from navfuse.estimators.base import EstimatorConfig
    from navfuse.runner import StudyConfig, load_flight, run_study

    config = StudyConfig(seed=seed, estimator=EstimatorConfig(backend="gtsam"), use_odometry=use_odometry)
    flight = load_flight(config)
    total = [0.0]
    with _gtsam_timed(total):
        result = run_study(config, flight_log=flight)
    sim_s = float(result.fused.t[-1] - result.fused.t[0])
    return {"code": str(Path(navfuse.__file__).resolve().parents[1]), "seed": seed, "odometry": use_odometry,
            "digest": study_digest(result), "estimates": int(len(result.fused.t)), "resets": result.reset_counter,
            "backend_cpu_s": total[0], "backend_cpu_ms_per_sim_s": 1e3 * total[0] / sim_s, "sim_s": sim_s,
            "load_avg": list(os.getloadavg())}


def measure_closed_loop(duration_s: float, seed: int = 1) -> dict:
    """One closed-loop flight (parametric fixes, gtsam): the backend's thread CPU and what the run recorded."""
    import tempfile

    import navfuse
    from navfuse.closed_loop import ClosedLoopRun, run_config_from_dict

    config = run_config_from_dict({"duration_s": duration_s, "seed": seed, "gnss_denied": [[60.0, None]],
                                   "fix_source": {"kind": "parametric"}, "estimator": {"backend": "gtsam"},
                                   "report": {"plots": False, "html": False}})
    total = [0.0]
    with _gtsam_timed(total), tempfile.TemporaryDirectory() as tmp:
        run = ClosedLoopRun(config, Path(tmp) / "run", cores=2).run()
        estimates = hashlib.sha256((run.out_dir / "estimates.npy").read_bytes()).hexdigest()[:16]
    timing = run.metrics["timing"]
    return {"code": str(Path(navfuse.__file__).resolve().parents[1]), "seed": seed, "duration_s": duration_s,
            "horizontal_rmse_m": repr(run.metrics["fused"]["horizontal_rmse_m"]), "estimates_npy_sha256": estimates,
            "backend_cpu_s": total[0], "backend_cpu_ms_per_sim_s": 1e3 * total[0] / duration_s,
            "loop_cpu_s": timing["loop_cpu_s"], "cpu_s": timing.get("cpu_s"), "realtime_factor": timing["realtime_factor"],
            "load_avg": list(os.getloadavg())}


def _study_in_subprocess(code: Path, seed: int, use_odometry: bool, closed_loop_s: float | None = None) -> dict:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--study", "--seed", str(seed)]
    if not use_odometry:
        cmd.append("--no-odometry")
    if closed_loop_s is not None:
        cmd += ["--closed-loop-s", str(closed_loop_s)]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(code), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)}
    out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True).stdout
    return json.loads(out[out.index("{"):])


def study_pairs(baseline: Path, pairs: int, seed: int, use_odometry: bool, closed_loop_s: float | None = None) -> dict:
    """``pairs`` × (``baseline``, this checkout), alternately, each flight in a fresh interpreter."""
    here = Path(__file__).resolve().parents[1]
    flights, ratios = [], []
    for k in range(pairs):
        old = _study_in_subprocess(baseline, seed, use_odometry, closed_loop_s)
        new = _study_in_subprocess(here, seed, use_odometry, closed_loop_s)
        flights += [{"pair": k + 1, **old}, {"pair": k + 1, **new}]
        ratios.append(new["backend_cpu_s"] / old["backend_cpu_s"])
        print(json.dumps(flights[-2:]), file=sys.stderr, flush=True)
    same = [(f.get("digest"), f.get("horizontal_rmse_m"), f.get("estimates_npy_sha256")) for f in flights]
    return {"benchmark": "gtsam_cost --study", "seed": seed, "odometry": use_odometry, "closed_loop_s": closed_loop_s,
            "baseline": str(baseline), "flights": flights, "cpu_ratio_this_over_baseline": ratios,
            "same_result": all(x == same[0] for x in same),
            "machine": "shared CPU; thread CPU time of the backend's calls"}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration-s", type=float, default=3600.0)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    parser.add_argument("--progress", action="store_true")
    parser.add_argument("--study", action="store_true", help="the fusion study's digest and backend CPU instead")
    parser.add_argument("--no-odometry", action="store_true", help="--study without odometry")
    parser.add_argument("--baseline", type=Path, default=None, help="--study: a checkout flown alternately with this one")
    parser.add_argument("--pairs", type=int, default=3, help="--study --baseline: baseline/this pairs")
    parser.add_argument("--closed-loop-s", type=float, default=None, help="--study: a closed-loop flight of this length instead")
    args = parser.parse_args(argv)
    if args.study and args.baseline is not None:
        result = study_pairs(args.baseline, args.pairs, args.seed, not args.no_odometry, args.closed_loop_s)
    elif args.study and args.closed_loop_s is not None:
        result = measure_closed_loop(args.closed_loop_s, args.seed)
    elif args.study:
        result = measure_study(args.seed, not args.no_odometry)
    else:
        result = measure_update_cost(args.duration_s, args.seed, progress=args.progress)
    text = json.dumps(result, indent=2)
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
