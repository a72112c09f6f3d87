"""Tracking truth on an ideal IMU with fixes; the late-fix equivalence."""

from __future__ import annotations

import dataclasses

import numpy as np

from estimators_gtsam.replay import initialize_from_truth, replay, truth_fixes


def _horizontal_errors(est, log, every: int = 200):
    errors = []

    def record(i):
        if i % every == 0:
            errors.append(float(np.hypot(*(est.estimate().p_ned[:2] - log.truth["p_ned"][i][:2]))))

    return errors, record


def test_tracks_truth_within_half_metre_over_ten_minutes_on_ideal_imu(flight_600s, make_estimator):
    log = flight_600s
    duration_s = float(log.truth["t"][-1])
    est = make_estimator(log)
    initialize_from_truth(est, log)
    errors, record = _horizontal_errors(est, log)
    replay(est, log, truth_fixes(log, every_s=1.0, sigma_m=1.0), on_step=record)
    assert len(errors) == int(duration_s)
    assert max(errors) < 0.5
    assert est.counters.total() == 0
    assert len(est.update_times_s) >= int(duration_s * 10) - 10  # one update per 10 Hz keyframe


def test_estimate_velocity_and_attitude_follow_truth(flight_120s, make_estimator):
    log = flight_120s
    est = make_estimator(log)
    initialize_from_truth(est, log)
    replay(est, log, truth_fixes(log), until_s=40.0)
    nav = est.estimate()
    truth = log.truth[int(np.searchsorted(log.truth["t"], 40.0))]
    assert nav.t == float(truth["t"])
    assert np.linalg.norm(nav.v_ned - truth["v_ned"]) < 0.05
    # quaternion angle between estimate and truth
    dot = abs(float(np.dot(nav.q_nb, truth["q_nb"])))
    assert 2.0 * np.degrees(np.arccos(min(dot, 1.0))) < 0.1
    assert np.all(np.linalg.eigvalsh(nav.cov) > 0.0)


def _run_with_single_fix(log, make_estimator, fix_latency_s: float, until_s: float):
    """Start 10 m off in north with σ 10 m; one exact fix valid at t = 10 s."""
    est = make_estimator(log)
    row = log.truth[0]
    cov = np.diag([100.0, 100.0, 1.0] + [0.01] * 3 + [1e-4] * 3 + [1e-4] * 3 + [1e-6] * 3)
    est.initialize(float(row["t"]), row["p_ned"] + np.array([10.0, 0.0, 0.0]), row["v_ned"], row["q_nb"], cov)
    fix = [f for f in truth_fixes(log, every_s=1.0, sigma_m=1.0, latency_s=fix_latency_s) if abs(f.t - 10.0) < 1e-6]
    replay(est, log, fix, until_s=until_s)
    return est


def test_fix_one_second_late_gives_the_same_estimate_as_on_time(flight_120s, make_estimator):
    log = flight_120s
    on_time = _run_with_single_fix(log, make_estimator, 0.0, until_s=11.25)
    late = _run_with_single_fix(log, make_estimator, 1.0, until_s=11.25)
    no_fix = _run_with_single_fix(log, make_estimator, 100.0, until_s=11.25)
    late_status = [s for s in late.aid_log if s.source == "fix"]
    assert len(late_status) == 1 and late_status[0].fused
    p_on, p_late = on_time.estimate().p_ned, late.estimate().p_ned
    assert np.linalg.norm(p_on - no_fix.estimate().p_ned) > 5.0  # the fix matters
    assert np.linalg.norm(p_on - p_late) < 0.2


def test_heading_sensor_bias_is_estimated_from_fixes(flight_120s, make_estimator):
    log = flight_120s
    biased = dataclasses.replace(log, heading=log.heading.copy())
    biased.heading["yaw_rad"] += np.radians(1.0)
    est = make_estimator(biased)
    initialize_from_truth(est, biased)
    replay(est, biased, truth_fixes(biased, sigma_m=3.0), until_s=30.0)
    bias_rad, sigma_rad = est.sensor_bias()["heading"]
    assert abs(np.degrees(bias_rad) - 1.0) < 0.2
    assert np.degrees(sigma_rad) < 0.2
    i = int(np.searchsorted(log.truth["t"], 30.0))
    assert np.hypot(*(est.estimate().p_ned[:2] - log.truth["p_ned"][i][:2])) < 0.5


def test_tracks_jsbsim_flight_with_ideal_imu_within_half_metre():
    """The simulator's c172x loop (curved Earth, Earth rate, turbulence), ``ideal`` IMU, 1 Hz exact fixes."""
    from navfuse.estimators.base import EstimatorConfig
    from navfuse.estimators.factor_graph import FactorGraphEstimator
    from sim.flight.simulator import simulate
    from sim.scenario import load_scenario

    base = load_scenario(None)
    data = base.model_dump()
    data["duration_s"] = 120.0
    data["sensors"]["imu"]["grade"] = "ideal"
    log = simulate(type(base).model_validate(data))
    est = FactorGraphEstimator(log.origin, EstimatorConfig(backend="gtsam"))
    initialize_from_truth(est, log)
    errors, record = _horizontal_errors(est, log)
    replay(est, log, truth_fixes(log, every_s=1.0, sigma_m=1.0), aids=(), on_step=record)
    assert len(errors) == 120
    assert max(errors) < 0.5


def test_estimate_at_a_past_time_is_the_state_then(flight_120s, make_estimator):
    """Between keyframes inside the lag and between the newest keyframe and now: within
    0.1 m and 0.1 mrad of the truth at ``t`` (the estimate *now* is 30 m/s × Δt away); at
    now it is ``estimate()``; before the lag or after now it is refused."""
    import pytest
    from scipy.spatial.transform import Rotation

    log = flight_120s
    est = make_estimator(log)
    with pytest.raises(RuntimeError, match="before initialize"):
        est.estimate_at(0.0)
    initialize_from_truth(est, log)
    replay(est, log, truth_fixes(log), until_s=40.03)
    now = est.estimate().t
    t_truth = log.truth["t"]
    for back_s in (0.015, 0.05, 0.137, 0.5, 1.26, 3.0):
        i = int(np.searchsorted(t_truth, now - back_s))
        at = est.estimate_at(float(t_truth[i]))
        assert at.t == float(t_truth[i])
        assert np.linalg.norm(at.p_ned - log.truth["p_ned"][i]) < 0.1  # measured 0.04
        q_at, q_true = at.q_nb, log.truth["q_nb"][i]
        angle = (Rotation.from_quat(np.r_[q_at[1:], q_at[0]]).inv() * Rotation.from_quat(np.r_[q_true[1:], q_true[0]])).magnitude()
        assert angle < 1e-4  # measured 6e-6 rad
        assert np.all(np.linalg.eigvalsh(at.cov) > 0)
        if back_s > 0.1:
            assert np.linalg.norm(est.estimate().p_ned - log.truth["p_ned"][i]) > 2.5
    assert np.allclose(est.estimate_at(now).p_ned, est.estimate().p_ned)
    with pytest.raises(ValueError, match="oldest keyframe"):
        est.estimate_at(now - 30.0)
    with pytest.raises(ValueError, match="latest IMU sample"):
        est.estimate_at(now + 0.5)
