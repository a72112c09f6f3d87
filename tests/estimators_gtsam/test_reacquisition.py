"""Factor graph (issue 17): a fused fix shows in estimate() at once; self-initialisation from
fixes; the vertical divergence bound; re-acquisition after a gap."""

from __future__ import annotations

import math

import numpy as np

from estimators_gtsam.replay import initialize_from_truth, replay, truth_fixes


def _truth_at(log, t):
    return log.truth["p_ned"][int(np.argmin(np.abs(log.truth["t"] - t)))]


def test_estimate_reflects_a_fused_fix_immediately(flight_120s, make_estimator):
    """Started 30 m north of the truth with an honest 30 m σ: right after the first fix
    (σ 1 m) is fed — no IMU sample in between — estimate() has moved onto it (error 30 m → < 3 m)
    and its σ has shrunk from ≈ 30 m to under 5 m, not at the next keyframe."""
    log = flight_120s
    est = make_estimator(log, fix_update_at_once=True)
    row = log.truth[0]
    cov = np.diag([900.0, 900.0, 1.0] + [0.1] * 3 + [1e-4] * 3 + [1e-4] * 3 + [1e-6] * 3)
    est.initialize(float(row["t"]), row["p_ned"] + np.array([30.0, 0.0, 0.0]), row["v_ned"], row["q_nb"], cov)
    replay(est, log, aids=("baro",), until_s=1.0)
    before = est.estimate()
    fix = truth_fixes(log)[0]
    assert abs(fix.t - before.t) < 1e-6
    status = est.feed_fix(fix)
    after = est.estimate()
    assert status.fused and after.t == before.t
    assert np.hypot(*(before.p_ned[:2] - _truth_at(log, before.t)[:2])) > 25.0
    assert np.hypot(*(after.p_ned[:2] - _truth_at(log, after.t)[:2])) < 3.0
    assert math.sqrt(after.cov[0, 0]) < 5.0 < 25.0 < math.sqrt(before.cov[0, 0])


def test_self_initialises_from_fixes_without_initialize(flight_120s, make_estimator):
    """No initialize(): IMU and 1 Hz fixes (σ 1 m) are buffered until three agree over ≥ 4 s; the
    smoother then starts itself and tracks the truth within 5 m from 30 s on."""
    log = flight_120s
    est = make_estimator(log)
    errors = []

    def record(i):
        if est.initialized and i % 200 == 0:
            e = est.estimate()
            errors.append((e.t, float(np.hypot(*(e.p_ned[:2] - _truth_at(log, e.t)[:2])))))

    replay(est, log, truth_fixes(log, start_s=0.0), aids=(), until_s=60.0, on_step=record)
    assert [e.kind for e in est.events if e.kind == "self_init"] == ["self_init"]
    assert max(err for t, err in errors if t >= 30.0) < 5.0


def test_vertical_divergence_is_reported_without_a_height_source(flight_120s, make_estimator):
    """Fixes without altitude and no baro: the down σ passes the 100 m bound → event, counter, flag."""
    log = flight_120s
    est = make_estimator(log)
    initialize_from_truth(est, log, cov=np.diag([1.0] * 3 + [0.1] * 3 + [1e-4] * 3 + [1e-2] * 3 + [1e-6] * 3))
    replay(est, log, truth_fixes(log), aids=(), until_s=60.0)
    assert est.vertical_diverged and est.counters["vertical_divergence"] == 1
    assert math.sqrt(est.estimate().cov[2, 2]) > 100.0


def test_reacquisition_after_a_gap_reopens_the_attitude(flight_120s, make_estimator):
    """60 s without fixes from a 3° yaw error believed to 0.05°: the first fixes after the gap are
    held until three agree (10 s); their consensus moves the position by ≈ 75 m (> 50 m) and
    reopens the attitude (yaw σ ≥ 5°); the following fixes are fused and the track is back within
    5 m at 100 s."""
    from navfuse.estimators.base import ResetConfig

    log = flight_120s
    est = make_estimator(log, reset=ResetConfig(reopen_after_gap=True))
    row = log.truth[0]
    q = np.asarray(row["q_nb"], float)
    c, s = math.cos(math.radians(1.5)), math.sin(math.radians(1.5))  # qz(3°) ⊗ q
    w, x, y, z = q
    q_err = np.array([c * w - s * z, c * x - s * y, c * y + s * x, c * z + s * w])
    cov = np.diag([1.0] * 3 + [0.01] * 3 + [1e-6, 1e-6, math.radians(0.05) ** 2] + [1e-4] * 3 + [1e-8] * 3)
    est.initialize(float(row["t"]), row["p_ned"], row["v_ned"], q_err, cov)
    fixes = [f for f in truth_fixes(log, every_s=5.0) if f.t >= 60.0]
    replay(est, log, fixes[:3], aids=(), until_s=71.05)
    assert [e.kind for e in est.events if e.kind in ("consensus", "reacquisition")] == ["consensus", "reacquisition"]
    assert math.degrees(math.sqrt(est.estimate().cov[8, 8])) >= 5.0
    replay(est, log, fixes[3:], aids=(), until_s=100.0, start_index=int(np.searchsorted(log.imu["t"], 71.05, side="right")))
    fix_status = [s for s in est.aid_log if s.source == "fix"]
    assert [s.reason for s in fix_status[:3]] == ["consensus_hold", "consensus_hold", "consensus"]
    assert all(s.fused for s in fix_status[2:])
    e = est.estimate()
    assert np.hypot(*(e.p_ned[:2] - _truth_at(log, e.t)[:2])) < 5.0


def test_first_fix_after_a_gap_is_held_until_a_consensus(flight_120s, make_estimator):
    """As the ESKF (tests/estimators/test_reacquisition.py): fixes every 5 s (σ 1 m) up to 40 s, none
    for 60 s, then a wrong match 150 m east of the truth first (inside the gate the 60 s have
    widened: test ratio < 1) and good fixes after it. The wrong match is held, not fused; the
    three good fixes at +5, +10 and +15 s agree and their consensus is fused, leaving the wrong
    match out: 1 s later the error is under 5 m. Gated alone instead (``consensus_after_gap=False``),
    the wrong match is fused and the estimate is pulled > 50 m toward it."""
    from navfuse.estimators.base import ResetConfig
    from navfuse.records import Fix

    log = flight_120s
    fixes = [f for f in truth_fixes(log, every_s=5.0) if f.t <= 40.0 or f.t >= 100.0]
    first = min((f for f in fixes if f.t >= 100.0), key=lambda f: f.t)
    p = _truth_at(log, first.t)
    wrong = Fix.from_ned(log.origin, p[0], p[1] + 150.0, first.cov_ne, t=first.t, t_arrival=first.t_arrival)
    fixes = [wrong if f is first else f for f in fixes]

    def run(until_s=first.t + 16.0, **config):
        est = make_estimator(log, **config)
        initialize_from_truth(est, log)
        replay(est, log, fixes, aids=(), until_s=until_s)
        return est

    est = run()
    s_wrong = next(s for s in est.aid_log if s.source == "fix" and abs(s.t - first.t) < 1e-6)
    assert not s_wrong.fused and s_wrong.reason == "consensus_hold" and s_wrong.test_ratio < 1.0
    consensus = [e for e in est.events if e.kind == "consensus"]
    assert len(consensus) == 1 and consensus[0].detail.startswith("held; 3 fixes")
    assert abs(consensus[0].t - (first.t + 15.0)) < 0.01
    # the event names the fixes it used: the three good ones, not the wrong match
    assert np.allclose(consensus[0].fix_times, [first.t + 5.0, first.t + 10.0, first.t + 15.0], atol=1e-6)
    e = est.estimate()
    assert np.hypot(*(e.p_ned[:2] - _truth_at(log, e.t)[:2])) < 5.0
    # 1 s after the first good fix (held; the tentative estimate, which fused the wrong match, gates
    # it out): the estimate is the tentative one, > 100 m off, and its σ covers that (the mixture
    # with the prediction, as the ESKF; before: error/σ ≫ 3)
    est1 = run(until_s=first.t + 6.0)
    e1 = est1.estimate()
    err1 = np.hypot(*(e1.p_ned[:2] - _truth_at(log, e1.t)[:2]))
    assert err1 > 100.0 and err1 < 3.0 * np.sqrt(e1.cov[0, 0] + e1.cov[1, 1]), (err1, np.sqrt(e1.cov[0, 0] + e1.cov[1, 1]))
    est0 = run(until_s=first.t + 1.0, reset=ResetConfig(consensus_after_gap=False))
    assert next(s for s in est0.aid_log if s.source == "fix" and abs(s.t - first.t) < 1e-6).fused
    e0 = est0.estimate()
    assert np.hypot(*(e0.p_ned[:2] - _truth_at(log, e0.t)[:2])) > 50.0
