"""χ² pre-gate, aid-status contents, reset to fixes, divergence recovery."""

from __future__ import annotations

import dataclasses

import numpy as np

from estimators_gtsam.replay import initialize_from_truth, replay, truth_fixes
from navfuse.estimators.base import chi2_threshold


def _shifted(fix, origin, d_north_m, d_east_m=0.0):
    p = origin.to_ned(fix.lat_deg, fix.lon_deg, origin.h_m)
    lat, lon, _ = origin.to_geodetic(p + np.array([d_north_m, d_east_m, 0.0]))
    return dataclasses.replace(fix, lat_deg=float(lat), lon_deg=float(lon))


def test_single_200m_outlier_is_rejected_and_does_not_move_the_estimate(flight_120s, make_estimator):
    log = flight_120s
    est = make_estimator(log)
    initialize_from_truth(est, log)
    fixes = [f for f in truth_fixes(log) if f.t < 40.0]
    outlier_index = next(i for i, f in enumerate(fixes) if abs(f.t - 30.0) < 1e-6)
    fixes[outlier_index] = _shifted(fixes[outlier_index], log.origin, 200.0)
    replay(est, log, fixes, until_s=40.0)
    statuses = [s for s in est.aid_log if s.source == "fix"]
    outlier = statuses[outlier_index]
    assert not outlier.fused and outlier.reason == "gate"
    assert outlier.test_ratio > 100.0
    assert abs(outlier.innovation[0] - 200.0) < 1.0
    assert sum(s.fused for s in statuses) == len(statuses) - 1
    i = int(np.searchsorted(log.truth["t"], 40.0))
    assert np.hypot(*(est.estimate().p_ned[:2] - log.truth["p_ned"][i][:2])) < 0.5
    assert sum(est.counters.values()) == 0  # gated out, not a bad input (same bookkeeping as the ESKF)


def test_fix_status_reports_innovation_its_variance_and_test_ratio(flight_120s, make_estimator):
    log = flight_120s
    est = make_estimator(log)
    initialize_from_truth(est, log)  # position σ 1 m per axis
    replay(est, log, until_s=5.0)
    P_ne = est.estimate().cov[0:2, 0:2]
    fix = [f for f in truth_fixes(log, sigma_m=2.0) if abs(f.t - 5.0) < 1e-6][0]
    status = est.feed_fix(_shifted(fix, log.origin, 3.0, -4.0))
    assert np.allclose(status.innovation, [3.0, -4.0], atol=0.05)
    assert np.allclose(status.observation_variance, [4.0, 4.0])
    assert np.allclose(status.innovation_variance, np.diag(P_ne) + 4.0, rtol=0.05)
    S = P_ne + 4.0 * np.eye(2)
    expected_ratio = float(status.innovation @ np.linalg.solve(S, status.innovation)) / chi2_threshold(2, 0.99)
    assert abs(status.test_ratio - expected_ratio) < 0.05 * expected_ratio
    assert status.fused


def test_consistent_rejected_fixes_reset_the_position(flight_120s, make_estimator):
    log = flight_120s
    est = make_estimator(log)
    initialize_from_truth(est, log)
    # the estimate is 80 m off (started wrong with a confident prior): fixes disagree with it consistently
    row = log.truth[0]
    cov = np.diag([1.0] * 3 + [0.01] * 3 + [1e-4] * 3 + [1e-4] * 3 + [1e-6] * 3)
    est.initialize(float(row["t"]), row["p_ned"] + np.array([80.0, 0.0, 0.0]), row["v_ned"], row["q_nb"], cov)
    replay(est, log, [f for f in truth_fixes(log) if f.t < 20.0], until_s=20.0)
    statuses = [s for s in est.aid_log if s.source == "fix"]
    # judged in time: the fifth rejection is 4 s into the run (ResetConfig.min_span_s) and completes the reset
    assert [(s.fused, s.reason) for s in statuses[:5]] == [(False, "gate")] * 4 + [(True, "reset_to_fixes")]
    assert est.reset_counter == 1
    assert [e.kind for e in est.events] == ["reset_to_fixes"]
    assert all(s.fused for s in statuses[5:])
    i = int(np.searchsorted(log.truth["t"], 20.0))
    assert np.hypot(*(est.estimate().p_ned[:2] - log.truth["p_ned"][i][:2])) < 1.0
    assert est.estimate().reset_counter == 1


def test_position_sigma_beyond_bound_is_divergence_recovered_by_a_consensus_not_the_next_fix(flight_120s, make_estimator):
    """After the σ bound is crossed, the first fix (a 300 m outlier) is not taken; three or more
    fixes agreeing over ≥ 4 s recover the estimate, on the good fixes (the outlier left out)."""
    log = flight_120s
    est = make_estimator(log, max_position_sigma_m=2.0)
    initialize_from_truth(est, log)  # σ_h = √2 m at start, grows without fixes
    replay(est, log, aids=("baro",), until_s=30.0)
    assert est.counters["divergence"] == 1
    assert est.reset_counter == 0
    fixes = [f for f in truth_fixes(log) if 30.0 - 1e-6 <= f.t <= 35.0 + 1e-6]
    fixes[0] = _shifted(fixes[0], log.origin, 300.0)
    statuses = [est.feed_fix(fixes[0])]
    assert not statuses[0].fused and statuses[0].reason == "diverged"
    replay(est, log, fixes[1:], aids=("baro",), until_s=35.2,
           start_index=int(np.searchsorted(log.imu["t"], 30.0, side="right")))
    statuses = [s for s in est.aid_log if s.source == "fix"]
    assert [s.reason for s in statuses] == ["diverged"] * 5 + ["recovery"]
    assert est.reset_counter == 1
    i = int(np.searchsorted(log.truth["t"], est.estimate().t))
    assert np.hypot(*(est.estimate().p_ned[:2] - log.truth["p_ned"][i][:2])) < 3.0
    assert [e.kind for e in est.events][:2] == ["divergence", "recovery"]  # the 2 m bound is crossed again later


def test_gtsam_indeterminant_system_is_caught_counted_and_recovered(flight_120s, make_estimator, monkeypatch):
    """GTSAM's Cholesky (instead of the backend's QR) throws IndeterminantLinearSystem on the
    IMU-bias scales of this graph: a real solver failure, which must never escape."""
    import navfuse.estimators.factor_graph as factor_graph

    log = flight_120s
    monkeypatch.setattr(factor_graph, "ISAM2_FACTORIZATION", "CHOLESKY")
    est = make_estimator(log)
    initialize_from_truth(est, log)
    replay(est, log, [f for f in truth_fixes(log) if f.t < 3.0], until_s=3.0)
    assert est.counters["divergence"] >= 1
    assert est.reset_counter == est.counters["divergence"]
    assert est.events[0].kind == "divergence" and "solver" in est.events[0].detail
    nav = est.estimate()
    i = int(np.searchsorted(log.truth["t"], 3.0))
    assert nav.t == float(log.truth["t"][i])
    assert np.hypot(*(nav.p_ned[:2] - log.truth["p_ned"][i][:2])) < 1.0  # restarted from the last good state
    monkeypatch.setattr(factor_graph, "ISAM2_FACTORIZATION", "QR")
    healthy = make_estimator(log)
    initialize_from_truth(healthy, log)
    replay(healthy, log, until_s=3.0)
    assert healthy.counters["divergence"] == 0


def test_slow_30m_fix_bias_shows_in_the_innovations(flight_120s, make_estimator):
    """Fixes whose north error grows to 30 m over 120 s (σ 2 m): after 60 s the normalised
    north innovation is biased, test ratios double, and the gate starts refusing fixes —
    against the same fixes without the bias (same draws)."""
    from navfuse.fixsources.parametric import ParametricFixConfig, ParametricFixSource

    log = flight_120s

    def innovation_stats(bias_rate_mps):
        est = make_estimator(log)
        initialize_from_truth(est, log)
        cfg = ParametricFixConfig(rate_hz=1.0, sigma_m=2.0, bias_rate_ne_mps=(bias_rate_mps, 0.0), seed=9)
        replay(est, log, ParametricFixSource(cfg).fixes(log.truth, log.origin, 1.0, 120.0))
        late = [s for s in est.aid_log if s.source == "fix" and s.t > 60.0]
        normalized_north = np.mean([s.innovation[0] / np.sqrt(s.innovation_variance[0]) for s in late])
        return normalized_north, np.mean([s.test_ratio for s in late]), sum(not s.fused for s in late)

    n0, ratio0, rejected0 = innovation_stats(0.0)
    n1, ratio1, rejected1 = innovation_stats(30.0 / 120.0)
    assert abs(n0) < 0.3 and n1 > 0.6  # measured −0.18 and 0.90
    assert ratio1 > 2.0 * ratio0
    assert rejected0 <= 2 and rejected1 >= 5


def test_reset_to_fixes_reopens_attitude_and_accelerometer_bias_not_every_block(flight_120s, make_estimator):
    """A reset to fixes (80 m offset, as above) reopens what the ESKF's reset reopens — the
    position to the fixes' fit, attitude to ``ResetConfig``'s 2° tilt / 5° yaw and the
    accelerometer bias to the IMU's turn-on σ — and keeps the rest of the state's covariance:
    an offset carries no velocity, so the horizontal velocity σ, the gyro-bias σ and the down
    channel stay what they were just before the reset (to 1 %). Before, every block was reopened
    to the divergence floors: velocity 5 m/s and gyro bias 0.01 rad/s (here 0.24 m/s and ≤ 1e-3)."""
    import math

    log = flight_120s
    est = make_estimator(log)
    row = log.truth[0]
    cov = np.diag([1.0] * 3 + [0.01] * 3 + [1e-4] * 3 + [1e-4] * 3 + [1e-6] * 3)
    est.initialize(float(row["t"]), row["p_ned"] + np.array([80.0, 0.0, 0.0]), row["v_ned"], row["q_nb"], cov)
    fixes = [f for f in truth_fixes(log) if f.t < 6.0]
    assert abs(fixes[4].t - 5.0) < 1e-9
    replay(est, log, fixes[:4], until_s=5.0)
    before = est.estimate()
    status = est.feed_fix(fixes[4])
    after = est.estimate()
    assert status.reason == "reset_to_fixes" and after.t == before.t
    sd_b, sd_a = np.sqrt(np.diag(before.cov)), np.sqrt(np.diag(after.cov))
    kept = np.r_[2:6, 12:15]  # down position, velocity, gyro bias
    assert np.allclose(sd_a[kept], sd_b[kept], rtol=0.01), (sd_b[kept], sd_a[kept])
    assert sd_a[12:15].max() < 2e-3 and sd_a[3:5].max() < 1.0  # the divergence floors: 0.01 rad/s, 5 m/s
    r, noise = est.config.reset, est.config.imu
    assert np.allclose(sd_a[6:9], [r.reopen_tilt_sigma_rad, r.reopen_tilt_sigma_rad, r.reopen_yaw_sigma_rad], rtol=0.01)
    assert math.degrees(sd_a[8]) > 4.9 and math.degrees(sd_a[6]) > 1.9
    assert np.allclose(sd_a[9:12], noise.accel_bias_sigma0, rtol=0.01)
    # the position takes the fixes' fit: within a few σ of a 1 m fix, not the 80 m prior
    i = int(np.searchsorted(log.truth["t"], after.t))
    assert np.hypot(*(after.p_ned[:2] - log.truth["p_ned"][i][:2])) < 3.0 and sd_a[0] < 3.0
