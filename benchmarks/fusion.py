"""Acceptance benchmark of the fusion backends (issue 3) on the default GNSS-denied flight.

Per seed: fly the default scenario (c172x, 10 min loop at 200 m AGL over Helsinki,
consumer IMU 200 Hz, baro, magnetometer heading, odometry) with that seed, deny GNSS at
60 s, fuse the parametric fixes of the acceptance settings (1 Hz, σ 5 m, 10 % outliers at
50–300 m, 0.3 s latency, dropouts 200–260 s and 400–460 s); then the same flight with
IMU + baro + heading only (no odometry). Per backend it reports every seed, the mean
and the worst (max of errors, min of rates).

Speed (ESKF): IMU samples per second of ``feed_imu`` over the whole flight's IMU stream
(no aiding, covariance propagated every ``eskf_covariance_decimation`` samples), with a
baseline measured in the same run: the same filter propagating its covariance at every
sample (decimation 1). Factor graph: median keyframe update time from
``FactorGraphEstimator.update_times_s``; flat cost: ``benchmarks/gtsam_cost.py``'s
``measure_update_cost`` over a ``--gtsam-cost-duration-s`` flight (default 1 hour, seed
= the first seed; 0 skips it) gives ``gtsam_update_ms_median_first_10min`` and
``gtsam_update_ms_median_last_10min`` (their ratio must stay within 1.5) and its whole
report under ``gtsam_cost``.

    python benchmarks/fusion.py --seeds 1 2 3 4 5 --backends eskf gtsam --out fusion.json --plot fusion.png

``--plot`` draws every seed's horizontal error over time for each backend with the
estimator's own 1σ envelope (``predicted_horizontal_rms_m`` is its RMS).

Prints JSON (seeds included). Not part of the test suite.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np


def _imu_steps_per_s(flight, decimation: int) -> float:
    from navfuse.estimators.base import EstimatorConfig
    from navfuse.estimators.eskf import EskfEstimator
    from navfuse.records import ImuSample
    from navfuse.runner import initial_covariance, InitSigma

    cfg = EstimatorConfig(eskf_covariance_decimation=decimation)
    est = EskfEstimator(flight.origin, cfg)
    r = flight.truth[0]
    est.initialize(float(r["t"]), r["p_ned"], r["v_ned"], r["q_nb"], initial_covariance(InitSigma(), cfg.imu))
    samples = [ImuSample(t, f, w) for t, f, w in zip(flight.imu["t"].tolist()[1:], flight.imu["f_b"].tolist()[1:],
                                                    flight.imu["omega_b"].tolist()[1:])]
    start = time.perf_counter()
    for s in samples:
        est.feed_imu(s)
    return len(samples) / (time.perf_counter() - start)


def _summary(per_seed: list[dict], key: str, worst: str) -> dict[str, float]:
    vals = np.array([p[key] for p in per_seed], dtype=float)
    return {"mean": float(np.mean(vals)), "worst": float(np.max(vals) if worst == "max" else np.min(vals))}


def _gtsam_flat_cost(duration_s: float, seed: int, progress: bool) -> dict:
    """``benchmarks/gtsam_cost.py``'s measurement (imported from the file next to this one)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("gtsam_cost", Path(__file__).with_name("gtsam_cost.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.measure_update_cost(duration_s, seed, progress=progress)


def plot_seeds(curves: dict, dropouts, denied_from_s: float, path: Path) -> Path:
    """Horizontal error over time of every seed (rows) and backend (colours), with the
    estimator's own 1σ horizontal envelope dashed and the fix dropouts shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    seeds = sorted({seed for _, seed in curves})
    fig, axes = plt.subplots(len(seeds), 1, figsize=(10, 1.9 * len(seeds) + 0.6), sharex=True, squeeze=False)
    colours = {"eskf": "tab:blue", "gtsam": "tab:red"}
    for ax, seed in zip(axes[:, 0], seeds):
        for a, b in dropouts:
            ax.axvspan(a, b, color="tab:orange", alpha=0.15)
        for (backend, s), (t, err, sigma, rmse) in sorted(curves.items()):
            if s != seed:
                continue
            c = colours.get(backend, "k")
            ax.plot(t, err, "-", c=c, lw=0.9, label=f"{backend} error (RMSE {rmse:.2f} m)")
            ax.plot(t, sigma, "--", c=c, lw=0.7, alpha=0.8, label=f"{backend} 1σ")
        ax.set_xlim(denied_from_s, None)
        ax.set_ylabel(f"seed {seed}\nm")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left", fontsize=7, ncol=4)
    axes[-1, 0].set_xlabel("time (s); GNSS denied from %.0f s, fix dropouts shaded" % denied_from_s)
    fig.suptitle("Horizontal error on the acceptance study, per seed", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def run(seeds: list[int], backends: list[str], progress: bool, gtsam_cost_duration_s: float = 3600.0,
        plot: Path | None = None) -> dict:
    from navfuse.estimators.base import EstimatorConfig
    from navfuse.metrics import study_metrics
    from navfuse.runner import StudyConfig, load_flight, run_study

    out: dict = {"seeds": seeds, "machine": f"{platform.processor() or platform.machine()}, python {platform.python_version()}",
                 "settings": "default scenario; GNSS denied from 60 s; fixes 1 Hz σ 5 m, 10% outliers 50-300 m, "
                             "0.3 s latency, dropouts [200,260) and [400,460) s", "backends": {}}
    flights, curves, dropouts, denied_from_s = {}, {}, [], 60.0
    for seed in seeds:
        flights[seed] = load_flight(StudyConfig(seed=seed), progress=progress)
    for backend in backends:
        per_seed = []
        for seed in seeds:
            cfg = StudyConfig(seed=seed, estimator=EstimatorConfig(backend=backend))
            res = run_study(cfg, flight_log=flights[seed], progress=progress)
            m = study_metrics(res)
            keep = res.fused.t >= res.denied_from_s
            err = np.hypot(*(res.fused.p_ned[keep, :2] - res.truth.p_ned[keep, :2]).T)
            sigma = np.sqrt(res.fused.cov[keep, 0, 0] + res.fused.cov[keep, 1, 1])
            curves[(backend, seed)] = (res.fused.t[keep], err, sigma, m["fused"]["horizontal_rmse_m"])
            dropouts, denied_from_s = cfg.fixes.dropouts, res.denied_from_s
            no_odo = study_metrics(run_study(cfg.model_copy(update={"use_odometry": False}), flight_log=flights[seed],
                                             progress=progress))
            row = {
                "seed": seed,
                "horizontal_rmse_m": m["fused"]["horizontal_rmse_m"],
                "horizontal_max_m": m["fused"]["horizontal_max_m"],
                "predicted_horizontal_rms_m": m["consistency"]["predicted_horizontal_rms_m"],
                "imu_only_horizontal_rmse_m": m["imu_only"]["horizontal_rmse_m"],
                "raw_fix_horizontal_rmse_m": m["fixes"]["horizontal_rmse_m"],
                "outlier_rejection_rate": m["gating"]["outlier_rejection_rate"],
                "inlier_acceptance_rate": m["gating"]["inlier_acceptance_rate"],
                "nees_in_band_fraction": m["consistency"]["nees_in_band_fraction"],
                "no_odometry_horizontal_rmse_m": no_odo["fused"]["horizontal_rmse_m"],
                "no_odometry_horizontal_max_m": no_odo["fused"]["horizontal_max_m"],
                "no_odometry_nees_in_band_fraction": no_odo["consistency"]["nees_in_band_fraction"],
                "error_after_60s_without_fixes_m": m["fused"].get("error_after_60s_without_fixes_m"),
                "ate_rmse_m": m["fused"]["ate_rmse_m"],
                "resets": m["estimator"]["reset_counter"],
                "fuse_wall_s": res.timing["fuse_s"],
            }
            if "update_ms_median" in res.timing:
                row["update_ms_median"] = res.timing["update_ms_median"]
            per_seed.append(row)
            print(json.dumps({"backend": backend, **row}), file=sys.stderr, flush=True)
        summary = {k: _summary(per_seed, k, "min" if k.endswith("_rate") or k.endswith("fraction") else "max")
                   for k in per_seed[0] if k not in ("seed",) and per_seed[0][k] is not None}
        out["backends"][backend] = {"per_seed": per_seed, "summary": summary}
    if "eskf" in backends:
        flight = flights[seeds[0]]
        fast = _imu_steps_per_s(flight, EstimatorConfig().eskf_covariance_decimation)
        base = _imu_steps_per_s(flight, 1)
        out["eskf_imu_steps_per_s"] = fast
        out["eskf_imu_steps_per_s_baseline_decimation_1"] = base
        out["eskf_speed_ratio_vs_baseline"] = fast / base
    if "gtsam" in backends:
        med = [p["update_ms_median"] for p in out["backends"]["gtsam"]["per_seed"] if "update_ms_median" in p]
        if med:
            out["gtsam_update_ms_median"] = float(np.median(med))
        if gtsam_cost_duration_s > 0:
            cost = _gtsam_flat_cost(gtsam_cost_duration_s, seeds[0], progress)
            out["gtsam_cost"] = cost
            for key in ("gtsam_update_ms_median_first_10min", "gtsam_update_ms_median_last_10min",
                        "gtsam_update_cost_ratio_last_vs_first_10min"):
                out[key] = cost[key]
            out["gtsam_cost_flight_s"] = cost["duration_s"]
    if plot is not None:
        out["plot"] = str(plot_seeds(curves, dropouts, denied_from_s, plot))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    ap.add_argument("--backends", nargs="+", default=["eskf", "gtsam"], choices=["eskf", "gtsam"])
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--progress", action="store_true")
    ap.add_argument("--plot", type=Path, default=None, help="write the per-seed error-over-time figure (PNG) here")
    ap.add_argument("--gtsam-cost-duration-s", type=float, default=3600.0,
                    help="flight length of the gtsam flat-cost measurement, s (0 skips it)")
    args = ap.parse_args()
    result = run(args.seeds, args.backends, args.progress, args.gtsam_cost_duration_s, args.plot)
    text = json.dumps(result, indent=2)
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)


if __name__ == "__main__":
    main()
