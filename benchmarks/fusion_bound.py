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

``--flight-seeds S …`` adds the same question asked of each acceptance seed's *own*
measurements: the acceptance study is flown and run with the ESKF (as
``benchmarks/fusion.py`` does), and a linear Kalman filter that is told the true attitude
at every IMU sample runs on the very same IMU, odometry, baro, GNSS and fix samples —
outliers removed by their truth label, fixes at their time of validity with their true
covariance (no confidence inflation). State ``[p, v, b_a (body), b_baro]`` in the origin's
NED (10): ``v' = R_true (f_m − b_a) + g(p) − 2 ω_ie × v``; odometry ``R_trueᵀ v``, baro
``h0 − p_d + b_baro``, fixes ``p_NE``. What it cannot see — IMU scale factor and
misalignment — it shares with the real filters. So it shows whether a seed's RMSE is the
estimator's or the data's: what a filter with perfect attitude makes of that seed.

    python benchmarks/fusion_bound.py --out fusion_bound.json
    python benchmarks/fusion_bound.py --flight-seeds 1 2 3 4 5 --plot bound.png --out fusion_bound.json

Prints JSON (the Monte Carlo's seed and run count included). Not part of the test suite; its
per-flight filter is tested in ``tests/estimators/test_fusion_bound.py``.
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


def ideal_on_flight(seed: int) -> dict:
    """Fly acceptance seed ``seed``, run the ESKF study on it, and the perfect-attitude linear
    filter (module doc) on the same measurements; horizontal RMSE of both from the denial on."""
    from navfuse.metrics import study_metrics
    from navfuse.runner import StudyConfig, load_flight, run_study

    config = StudyConfig(seed=seed)
    flight = load_flight(config)
    study = run_study(config, flight_log=flight)
    rmse, expected = perfect_attitude_filter(flight, study, config)
    return {
        "seed": seed,
        "eskf_horizontal_rmse_m": study_metrics(study)["fused"]["horizontal_rmse_m"],
        "ideal_horizontal_rmse_m": rmse,
        "ideal_expected_horizontal_rmse_m": expected,
    }


def perfect_attitude_filter(flight, study, config, R_nb: np.ndarray | None = None) -> tuple[float, float]:
    """The linear filter of the module doc on ``study``'s measurements: (horizontal RMSE,
    √mean(σ_n² + σ_e²)) from the denial on, m. ``R_nb`` (n, 3, 3) replaces the true attitude
    at the IMU samples (to ask what a given attitude error costs)."""
    _, err2, var = perfect_attitude_series(flight, study, config, R_nb)
    return float(np.sqrt(np.mean(err2))), float(np.sqrt(np.mean(var)))


def perfect_attitude_series(flight, study, config, R_nb: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The filter of :func:`perfect_attitude_filter`, per estimate time from the denial on:
    (t, horizontal error², σ_n² + σ_e²). Odometry and baro enter only where ``config`` uses
    them (``use_odometry``, ``use_baro``), so the same filter bounds an IMU + fixes study."""
    from navfuse.aiding.fix import fix_position_ne
    from navfuse.estimators.eskf import OMEGA_IE, gravity_ned
    from navfuse.runner import imu_noise_for_grade
    from sim.scenario import load_scenario
    from sim.sensors.odometry import rotation_matrix_nb

    scenario = load_scenario(config.scenario)
    noise = imu_noise_for_grade(scenario.sensors.imu.grade.value, config.estimator.imu)
    origin, truth, imu = flight.origin, flight.truth, flight.imu
    if not np.array_equal(truth["t"], imu["t"]):
        raise ValueError("the ideal filter reads the true attitude at the IMU sample times: truth and IMU must share them")
    R_all = rotation_matrix_nb(truth["q_nb"]) if R_nb is None else np.asarray(R_nb, dtype=float)
    lat = np.radians(origin.lat_deg)
    w_ie = OMEGA_IE * np.array([np.cos(lat), 0.0, -np.sin(lat)]) * float(config.estimator.earth_rotation)
    coriolis = -2.0 * np.array([[0.0, -w_ie[2], w_ie[1]], [w_ie[2], 0.0, -w_ie[0]], [-w_ie[1], w_ie[0], 0.0]])

    # measurements in time order: (t, H-builder kind, z, R)
    events = []
    for row in flight.odometry if config.use_odometry else []:
        events.append((float(row["t"]), "odometry", np.asarray(row["v_b"], float), np.diag(np.asarray(row["sigma_mps"], float) ** 2)))
    for row in flight.baro if config.use_baro else []:  # heights relative to the origin's; Earth curvature (cm over the route) left out
        events.append((float(row["t"]), "baro", np.array([row["alt_m"] - origin.h_m]), np.array([[row["sigma_m"] ** 2]])))
    inliers = [f for f in study.fixes if not f.provenance.truth_outlier]
    for f in list(study.gnss_fixes) + inliers:
        z = np.asarray(fix_position_ne(f, origin), float)
        if f.alt_m is not None:
            events.append((float(f.t), "fix_alt", np.append(z, f.alt_m - origin.h_m),
                           np.block([[np.asarray(f.cov_ne), np.zeros((2, 1))], [np.zeros((1, 2)), np.array([[f.alt_var_m2]])]])))
        else:
            events.append((float(f.t), "fix", z, np.asarray(f.cov_ne, float)))
    events.sort(key=lambda e: e[0])

    x = np.zeros(10)
    x[0:3], x[3:6] = truth["p_ned"][0], truth["v_ned"][0]
    s = config.init_sigma
    P = np.diag([s.position_m**2] * 3 + [s.velocity_mps**2] * 3 + [noise.accel_bias_sigma0**2] * 3
                + [config.estimator.baro_bias_sigma0_m**2])
    q_v, q_b, q_baro = noise.accel_noise**2, noise.accel_bias_rw**2, config.estimator.baro_bias_rw_m**2
    t_rec, err2, var = [], [], []
    next_event, rec_every = 0, int(round(1.0 / (config.estimate_rate_hz * np.mean(np.diff(imu["t"])))))
    F, I3 = np.eye(10), np.eye(3)
    q_diag = np.r_[0.0, 0.0, 0.0, [q_v] * 3, [q_b] * 3, q_baro]
    f_b = np.asarray(imu["f_b"], float)
    for k in range(1, len(imu)):
        dt = float(imu["t"][k] - imu["t"][k - 1])
        R = R_all[k - 1]
        F[0:3, 3:6] = I3 * dt
        F[3:6, 3:6] = I3 + coriolis * dt
        F[3:6, 6:9] = -R * dt
        F[0:3, 6:9] = -0.5 * R * dt * dt
        a = R @ f_b[k - 1] + gravity_ned(x[0:3], origin)
        x = F @ x
        x[0:3] += 0.5 * a * dt * dt
        x[3:6] += a * dt
        P = F @ P @ F.T
        P[np.diag_indices(10)] += q_diag * dt
        t_k = float(imu["t"][k])
        while next_event < len(events) and events[next_event][0] <= t_k:
            t_m, kind, z, Rm = events[next_event]
            next_event += 1
            back = t_m - t_k  # ≤ 0: predict the state back to the measurement with the velocity
            if kind == "odometry":
                H = np.zeros((3, 10))
                H[:, 3:6] = R_all[k].T
            elif kind == "baro":
                H = np.zeros((1, 10))
                H[0, 2], H[0, 5], H[0, 9] = -1.0, -back, 1.0
            else:
                rows = 3 if kind == "fix_alt" else 2
                H = np.zeros((rows, 10))
                H[0, 0] = H[1, 1] = 1.0
                H[0, 3] = H[1, 4] = back
                if rows == 3:
                    H[2, 2], H[2, 5] = -1.0, -back
            h = H @ x
            S = H @ P @ H.T + Rm
            K = np.linalg.solve(S, H @ P).T
            x = x + K @ (z - h)
            I_KH = np.eye(10) - K @ H
            P = I_KH @ P @ I_KH.T + K @ Rm @ K.T
        if k % rec_every == 0 and t_k >= config.gnss_denied_from_s:
            t_rec.append(t_k)
            err2.append(float(np.sum((x[0:2] - truth["p_ned"][k, 0:2]) ** 2)))
            var.append(float(P[0, 0] + P[1, 1]))
    return np.array(t_rec), np.array(err2), np.array(var)


def plot_on_flights(rows: list[dict], path: Path, target_m: float = 3.0) -> Path:
    """Per seed: the ESKF's horizontal RMSE beside the told-attitude filter's on the same data."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    seeds = [r["seed"] for r in rows]
    x = np.arange(len(rows))
    fig, ax = plt.subplots(figsize=(7.0, 3.6))
    ax.bar(x - 0.2, [r["eskf_horizontal_rmse_m"] for r in rows], 0.4, label="ESKF (acceptance study)")
    ax.bar(x + 0.2, [r["ideal_horizontal_rmse_m"] for r in rows], 0.4, label="same data, true attitude given")
    ax.plot(x + 0.2, [r["ideal_expected_horizontal_rmse_m"] for r in rows], "k_", markersize=18,
            label="its expected RMSE (covariance)")
    ax.axhline(target_m, color="tab:red", lw=1, ls="--", label=f"target {target_m:g} m")
    ax.set_xticks(x, [f"seed {s}" for s in seeds])
    ax.set_ylabel("horizontal RMSE after denial (m)")
    ax.set_title("What each seed's measurements allow with perfect attitude")
    ax.set_ylim(0.0, 1.35 * max(target_m, max(r["eskf_horizontal_rmse_m"] for r in rows)))
    ax.legend(fontsize=8, loc="upper center", ncol=2)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fix-sigma-m", type=float, default=5.0)
    ap.add_argument("--odometry-scale", type=float, nargs="+", default=[1.0, 0.5],
                    help="odometry σ as a multiple of the scenario's (one analysis each)")
    ap.add_argument("--runs", type=int, default=500)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--flight-seeds", type=int, nargs="*", default=[],
                    help="also run the perfect-attitude filter on these acceptance seeds' own measurements")
    ap.add_argument("--plot", type=Path, default=None, help="with --flight-seeds: PNG of the per-seed RMSE")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    result = {"analyses": []}
    for scale in args.odometry_scale:
        result["analyses"].append(analyse(args.fix_sigma_m, scale, args.runs, args.seed))
        print(json.dumps({k: v for k, v in result["analyses"][-1].items() if k != "sensors"}), file=sys.stderr, flush=True)
    if args.flight_seeds:
        result["on_flights"] = []
        for seed in args.flight_seeds:
            result["on_flights"].append(ideal_on_flight(seed))
            print(json.dumps(result["on_flights"][-1]), file=sys.stderr, flush=True)
        if args.plot is not None:
            result["plot"] = str(plot_on_flights(result["on_flights"], args.plot))
    text = json.dumps(result, indent=2)
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)


if __name__ == "__main__":
    main()
