"""The factor graph without odometry but with a baro: through a fix dropout, the keys held by the
fixed lag's marginal must not drift far from their linearisation points
(``EstimatorConfig.reanchor_with_height_source``, ``FactorGraphEstimator._reanchor_if_due``).

The case: the analytic loop (a steady coordinated turn of ≈ 20°), an IMU with a constant gyro bias
of 150 / −120 / 80 °/h and an accelerometer bias of 0.03 / −0.02 / 0.05 m/s² besides white noise at
the consumer grade's densities, baro σ 0.5 m and heading σ 1° noisy, fixes σ 5 m every second up to
40 s and none until 100 s. The ESKF on the same data is the reference: at 90 s it is 22.9 m off at a
horizontal σ of 182 m, its tilt σ grown from 0.68° (60 s) to 0.87° (north) — the gyro-bias random walk.
The 5 s smoother with the held keys free to drift (the default) was 111.9 m off at a σ of 90 m at
90 s, its north tilt σ *shrunk* to 0.30°: tilt information the data do not hold, from the IMU factor
beside a held key linearised metres from consistency (its rotation Jacobian's lever arm
``[R_iᵀ(p_j − p_i − v_iΔt − ½gΔt²)]×``, ≈ 5 cm when consistent). Re-anchored: 25.5 m at σ 168 m,
tilt σ 0.79°.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from estimators_gtsam.replay import initialize_from_truth, replay, truth_fixes


@pytest.fixture(scope="module")
def biased_log():
    from navfuse.estimators.factor_graph_analytic import analytic_flight

    log = analytic_flight(130.0)
    rng = np.random.default_rng(3)
    imu = log.imu.copy()
    n = imu["omega_b"].shape
    imu["omega_b"] = imu["omega_b"] + np.radians([150.0, -120.0, 80.0]) / 3600.0 + rng.normal(0.0, 8.7e-5 * math.sqrt(200.0), n)
    imu["f_b"] = imu["f_b"] + np.array([0.03, -0.02, 0.05]) + rng.normal(0.0, 3.9e-3 * math.sqrt(200.0), n)
    baro = log.baro.copy()
    baro["alt_m"] = baro["alt_m"] + rng.normal(0.0, 0.5, len(baro))
    heading = log.heading.copy()
    heading["yaw_rad"] = heading["yaw_rad"] + rng.normal(0.0, math.radians(1.0), len(heading))
    log = dataclasses.replace(log, imu=imu, baro=baro, heading=heading)
    fixes = [f for f in truth_fixes(log, sigma_m=5.0, noise_m=5.0, rng=rng) if f.t <= 40.0]
    return log, fixes


def _fly(est, log, fixes):
    cov = np.diag([25.0] * 2 + [1.0] + [0.25] * 3 + [math.radians(1.0) ** 2] * 3 + [0.05**2] * 3
                  + [math.radians(0.1) ** 2] * 3)
    initialize_from_truth(est, log, cov=cov)
    seen = {}

    def record(i):
        t = float(log.imu["t"][i])
        for mark in (60.0, 90.0):
            if mark not in seen and t >= mark:
                e = est.estimate()
                k = int(np.searchsorted(log.truth["t"], e.t))
                seen[mark] = (float(np.hypot(*(e.p_ned[:2] - log.truth["p_ned"][k][:2]))),
                              float(math.sqrt(e.cov[0, 0] + e.cov[1, 1])), np.sqrt(np.diag(e.cov)[6:8]))

    replay(est, log, fixes, aids=("baro", "heading"), until_s=90.05, on_step=record)
    return seen


def test_held_keys_are_reanchored_with_a_baro_and_no_odometry(biased_log, make_estimator):
    from navfuse.estimators.base import EstimatorConfig
    from navfuse.estimators.eskf import EskfEstimator

    log, fixes = biased_log
    eskf = _fly(EskfEstimator(log.origin, EstimatorConfig(backend="eskf", earth_rotation=False)), log, fixes)
    est = make_estimator(log, reanchor_with_height_source=True)
    fg = _fly(est, log, fixes)
    assert est.reanchors > 0
    err_e, sig_e, tilt_e = eskf[90.0]
    err_f, sig_f, tilt_f = fg[90.0]
    assert 10.0 < err_e < 40.0  # the reference: 22.9 m at σ 182 m
    # as good as the ESKF within 1.5× (the default smoother: 111.9 m, 4.9× the ESKF's), and honest
    assert err_f < 1.5 * err_e and err_f < 2.0 * sig_f / math.sqrt(2.0)
    # the tilt σ grows through the dropout, as the ESKF's (the default smoother's shrank 0.68° → 0.30°)
    assert np.all(tilt_f >= fg[60.0][2]) and np.all(tilt_f > 0.8 * tilt_e), (np.degrees(fg[60.0][2]), np.degrees(tilt_f),
                                                                         np.degrees(tilt_e))
