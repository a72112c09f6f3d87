"""What the acceptance study's sensors allow: the horizontal RMSE of an *ideal* linear filter.

A covariance analysis (plus a Monte Carlo of the same linear model for the run-to-run
spread) of the information the acceptance benchmark (``benchmarks/fusion.py``) gives a
filter, per horizontal axis, with everything else made perfect: attitude and heading
known exactly (no tilt or yaw error, no gyro), no scale factor or misalignment, the
model known to the filter. Per axis the state is ``[p, v, b_a]`` (m, m/s, m/s²):

* IMU at 200 Hz: white acceleration noise and accelerometer bias random walk of the
  scenario's IMU grade (``sim.sensors.imu.IMU_GRADES``);
* odometry at its rate, σ = ``flow_noise_rad_s × AGL`` (the scenario's optical flow),
  measuring ``v``;
* fixes at 1 Hz with σ 5 m per axis on ``p`` from the denial (60 s) on, except in the
  dropouts 200–260 s and 400–460 s (outliers removed: an ideal gate);
* before the denial: GNSS-like 5 Hz fixes, σ 1.5 m.

The real estimators also carry attitude, heading, gyro-bias and sensor-bias errors, so
their error can only be larger than this: the bound tells how much of the 3.0 m budget
the sensors leave. ``--odometry-scale`` and ``--fix-sigma-m`` rerun it for other sensors.

    python benchmarks/fusion_bound.py --out fusion_bound.json

Prints JSON (the Monte Carlo's seed and run count included). Not part of the test suite.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

DENIED_S, DURATION_S = 60.0, 600.0
DROPOUTS = ((200.0, 260.0), (400.0, 460.0))
SEGMENTS = ((60.0, 200.0), (200.0, 260.0), (260.0, 400.0), (400.0, 460.0), (460.0, 600.0))


def _sensors(odometry_scale: float) -> dict:
    from sim.scenario import load_scenario
    from sim.sensors.imu import IMU_GRADES

    scenario = load_scenario(None)
    spec = IMU_GRADES[scenario.sensors.imu.grade.value]
    odo = scenario.sensors.odometry
    sigma_odo = max(odo.flow_noise_rad_s * scenario.route.altitude_agl_m, odo.min_noise_mps) * odometry_scale
    return {
        "imu_grade": spec.name, "imu_rate_hz": scenario.sensors.imu.rate_hz,
        "accel_noise_m_s2_sqrt_hz": spec.accel.noise_density, "accel_bias_rw_m_s3_sqrt_hz": spec.accel.bias_random_walk,
        "accel_bias_sigma0_m_s2": spec.accel.turn_on_bias_sigma,
        "odometry_rate_hz": odo.rate_hz, "odometry_sigma_mps": sigma_odo,
    }


def analyse(fix_sigma_m: float, odometry_scale: float, runs: int, seed: int) -> dict:
    """Expected RMSE (covariance) and the Monte Carlo spread of per-run RMSE, ideal filter."""
    s = _sensors(odometry_scale)
    dt = 1.0 / s["imu_rate_hz"]
    F = np.array([[1.0, dt, -0.5 * dt * dt], [0.0, 1.0, -dt], [0.0, 0.0, 1.0]])
    Q = np.diag([0.0, s["accel_noise_m_s2_sqrt_hz"] ** 2 * dt, s["accel_bias_rw_m_s3_sqrt_hz"] ** 2 * dt])
    odo_every = int(round(s["imu_rate_hz"] / s["odometry_rate_hz"]))
    n = int(round(DURATION_S / dt))
    rng = np.random.default_rng(seed)
    P = np.diag([1.0, 0.01, s["accel_bias_sigma0_m_s2"] ** 2])
    # error of each Monte Carlo run and axis (runs × 2 axes), drawn from the prior
    e = rng.standard_normal((runs * 2, 3)) @ np.linalg.cholesky(P).T
    L_Q = np.sqrt(np.diag(Q))
    t_out, var_out, sq_out = [], [], []

    def update(P, e, row, r_var):
        H = np.zeros(3)
        H[row] = 1.0
        S = P[row, row] + r_var
        K = P[:, row] / S
        I_KH = np.eye(3) - np.outer(K, H)
        noise = np.sqrt(r_var) * rng.standard_normal(len(e))
        # error after the update: (I − K H) e − K n  (n: the measurement noise)
        return I_KH @ P @ I_KH.T + r_var * np.outer(K, K), e @ I_KH.T - np.outer(noise, K)

    for k in range(1, n + 1):
        t = k * dt
        P = F @ P @ F.T + Q
        e = e @ F.T + rng.standard_normal(e.shape) * L_Q
        if k % odo_every == 0:
            P, e = update(P, e, 1, s["odometry_sigma_mps"] ** 2)
        if t < DENIED_S and k % int(round(0.2 / dt)) == 0:
            P, e = update(P, e, 0, 1.5**2)
        elif t >= DENIED_S and k % int(round(1.0 / dt)) == 0 and not any(a <= t < b for a, b in DROPOUTS):
            P, e = update(P, e, 0, fix_sigma_m**2)
        if k % int(round(0.1 / dt)) == 0:  # record at the studies' 10 Hz estimate rate
            t_out.append(t)
            var_out.append(P[0, 0])
            sq_out.append(e[:, 0] ** 2)
    t_out, var_out, sq_out = np.array(t_out), np.array(var_out), np.array(sq_out)
    denied = t_out >= DENIED_S
    horizontal_sq = sq_out[:, 0::2] + sq_out[:, 1::2]  # (times, runs): north² + east²
    per_run = np.sqrt(horizontal_sq[denied].mean(axis=0))
    return {
        "sensors": s, "fix_sigma_m": fix_sigma_m, "odometry_scale": odometry_scale,
        "expected_horizontal_rmse_m": float(np.sqrt(2.0 * var_out[denied].mean())),
        "per_segment_expected_horizontal_rms_m": {
            f"{a:.0f}-{b:.0f}": float(np.sqrt(2.0 * var_out[(t_out >= a) & (t_out < b)].mean())) for a, b in SEGMENTS},
        "monte_carlo": {
            "runs": runs, "seed": seed, "per_run_rmse_mean_m": float(per_run.mean()),
            "per_run_rmse_std_m": float(per_run.std()),
            "per_run_rmse_p95_m": float(np.quantile(per_run, 0.95)),
            "fraction_of_runs_above_3m": float(np.mean(per_run > 3.0)),
        },
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fix-sigma-m", type=float, default=5.0)
    ap.add_argument("--odometry-scale", type=float, nargs="+", default=[1.0, 0.5],
                    help="odometry σ as a multiple of the scenario's (one analysis each)")
    ap.add_argument("--runs", type=int, default=500)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    result = {"analyses": []}
    for scale in args.odometry_scale:
        result["analyses"].append(analyse(args.fix_sigma_m, scale, args.runs, args.seed))
        print(json.dumps({k: v for k, v in result["analyses"][-1].items() if k != "sensors"}), file=sys.stderr, flush=True)
    text = json.dumps(result, indent=2)
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)


if __name__ == "__main__":
    main()
