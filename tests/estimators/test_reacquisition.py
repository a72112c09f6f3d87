"""Re-acquisition (issue 17), ESKF on the exact analytic turn of conftest: resets judged in time
and innovation consistency, quadratic drift, confidence-0.5 fixes, self-initialisation, the
vertical bound and the NIS monitor."""

from __future__ import annotations

import math

import numpy as np
import pytest

from navfuse.aiding.reset import FixResetRule
from navfuse.estimators.base import EstimatorConfig, ImuNoise, ResetConfig
from navfuse.estimators.eskf import EskfEstimator, quat_to_rot
from navfuse.fixsources.parametric import ParametricFixConfig, ParametricFixSource
from navfuse.records import AidStatus, Fix, ImuSample

from conftest import ORIGIN, coordinated_turn_log

NOISE = ImuNoise(gyro_noise=8.7e-5, gyro_bias_rw=1e-6, accel_noise=3.9e-3, accel_bias_rw=1e-4,
                 gyro_bias_sigma0=1e-4, accel_bias_sigma0=0.01)


def _fixes(log, t0, t1, rate_hz=0.2, sigma=3.0, seed=5, confidence=None, outliers=0.0, dropouts=()):
    cfg = ParametricFixConfig(rate_hz=rate_hz, sigma_m=sigma, seed=seed, fixed_confidence=confidence,
                              outlier_probability=outliers, dropouts=list(dropouts))
    return ParametricFixSource(cfg).fixes(log.truth, ORIGIN, t0, t1)


def _run(est, log, fixes, t_end=None, every_s=1.0):
    """IMU and fixes in arrival order; [(t, horizontal error m, σ_h m)] once initialised, every ``every_s``."""
    fixes = sorted(fixes, key=lambda f: f.t_arrival)
    k, out, next_t = 0, [], 0.0
    truth_t = log.truth["t"]
    for t, f, w in zip(log.imu["t"][1:], log.imu["f_b"][1:], log.imu["omega_b"][1:]):
        if t_end is not None and t > t_end:
            break
        while k < len(fixes) and fixes[k].t_arrival <= t:
            est.feed_fix(fixes[k])
            k += 1
        est.feed_imu(ImuSample(float(t), f, w))
        if est.initialized and t >= next_t:
            e = est.estimate()
            p = log.truth["p_ned"][int(np.argmin(np.abs(truth_t - e.t)))]
            out.append((e.t, float(np.hypot(*(e.p_ned[:2] - p[:2]))), math.sqrt(e.cov[0, 0] + e.cov[1, 1])))
            next_t = t + every_s
    return out


def _yaw_rotated(q, yaw_rad):
    c, s = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    w, x, y, z = q
    return np.array([c * w - s * z, c * x - s * y, c * y + s * x, c * z + s * w])  # qz(δψ) ⊗ q


def test_reacquisition_after_a_dropout_with_a_2_degree_yaw_error_within_15_s():
    """(``ResetConfig.reopen_after_gap``.) Start with a 2° yaw error the filter believes to 0.05°, then 60 s without fixes in the turn
    (2 m/s² centripetal: the yaw error grows a cross-track drift of ≈ ½·0.07·60² ≈ 120 m). The
    first returning 0.2 Hz fixes (≈ 90 m off, inside the position σ, the gate wider than 50 m) are
    held until three agree (10 s); their consensus is fused and — a large dead-reckoning drift
    after a gap — reopens attitude and accelerometer bias (yaw σ ≥ 5°), so the next fixes
    re-observe the yaw instead of meeting an overconfident prediction: from 15 s after the
    dropout the error stays below 3σ of a 2-D fix error (3·√2·3 m = 12.7 m), no fix after the
    consensus is rejected, and the yaw error is under 1°."""
    log = coordinated_turn_log(duration_s=120.0, imu_rate_hz=100.0)
    config = EstimatorConfig(earth_rotation=False, imu=NOISE, reset=ResetConfig(reopen_after_gap=True))
    est = EskfEstimator(ORIGIN, config)
    r = log.truth[0]
    P = np.diag([1.0] * 3 + [0.01] * 3 + [1e-6, 1e-6, math.radians(0.05) ** 2] + [1e-4] * 3 + [1e-8] * 3)
    est.initialize(r["t"], r["p_ned"], r["v_ned"], _yaw_rotated(r["q_nb"], math.radians(2.0)), P)
    out = _run(est, log, _fixes(log, 60.0, 72.0), t_end=70.5)
    assert max(o[1] for o in out if o[0] <= 60.0) > 50.0  # the dropout did lose the track
    yaw_sigma = math.degrees(math.sqrt(est.estimate().cov[8, 8]))
    assert yaw_sigma >= 5.0
    assert [e.kind for e in est.events if e.kind != "vertical_divergence"] == ["consensus", "reacquisition"]
    consensus = next(e for e in est.events if e.kind == "consensus")
    assert "tentative estimate that fused exactly these fixes adopted" in consensus.detail
    est2 = EskfEstimator(ORIGIN, config)
    est2.initialize(r["t"], r["p_ned"], r["v_ned"], _yaw_rotated(r["q_nb"], math.radians(2.0)), P)
    out = _run(est2, log, _fixes(log, 60.0, 120.0))
    t = np.array([o[0] for o in out])
    err = np.array([o[1] for o in out])
    assert np.all(err[t >= 75.0] < 3.0 * math.sqrt(2.0) * 3.0), f"max error after 75 s: {err[t >= 75.0].max():.1f} m"
    fix_status = [s for s in est2.aid_log if s.source == "fix"]
    assert [s.reason for s in fix_status[:3]] == ["consensus_hold", "consensus_hold", "consensus"]
    assert all(s.fused for s in fix_status[2:])
    e = est2.estimate()
    R, R_true = quat_to_rot(e.q_nb), quat_to_rot(log.truth["q_nb"][-1])
    d_yaw = math.atan2(R[1, 0], R[0, 0]) - math.atan2(R_true[1, 0], R_true[0, 0])
    assert abs(math.degrees(d_yaw)) < 1.0


def test_reset_rule_recovers_a_quadratic_drift_with_its_curvature():
    """Innovations y(t) = 150 + 10·t + ½·2·t² m (a 2 m/s² acceleration error, e.g. a 12° tilt)
    on north, −40 m east, σ 3 m, 1 Hz, with a wrong match 200 m off in the run. Over 12 s no
    line explains them (the best line leaves ±22 m: χ² ≈ 70 against the 99 % quantile 40 for
    20 degrees of freedom); the quadratic does: its curvature 2 m/s², velocity and position
    shift at the last fix as the generator's derivative and value there. The reset is due on
    the first fix that completes the 12 s span."""
    rng = np.random.default_rng(3)
    rule = FixResetRule(ResetConfig(min_span_s=12.0))
    status = AidStatus(t=0.0, source="fix", observation=np.zeros(2), observation_variance=np.ones(2),
                       innovation=np.zeros(2), innovation_variance=np.ones(2), test_ratio=9.0, fused=False, reason="gate")
    reset, t_done = None, None
    for t in np.arange(0.0, 15.0, 1.0):
        y = np.array([150.0 + 10.0 * t + t * t, -40.0]) + rng.normal(0.0, 3.0, 2)
        if t == 5.0:
            y = y + np.array([0.0, 200.0])
        reset = rule.observe(status, t, y, np.eye(2) * 9.0)
        if reset is not None:
            t_done = t
            break
    assert reset is not None and t_done == 12.0  # 12 s after the first rejection (an outlier among them)
    assert reset.order == 2 and reset.reopen_attitude and reset.n_fixes == 12
    assert reset.accel_ne == pytest.approx([2.0, 0.0], abs=0.4)
    assert reset.velocity_shift_at(12.0) == pytest.approx([10.0 + 2.0 * 12.0, 0.0], abs=2.0)
    assert reset.position_shift_at(12.0) == pytest.approx([150.0 + 120.0 + 144.0, -40.0], abs=4.0)


def test_quadratic_drift_of_a_tilt_error_is_reset_within_15_s():
    """A 3° roll error believed to 0.05°: the filter turns g·sin 3° ≈ 0.5 m/s² into a lateral
    acceleration error, a quadratic drift. 1 Hz fixes (σ 3 m) are rejected from the time the drift
    leaves the filter's σ; the run is reset within 15 s of its first rejection, and the position
    stays on the fixes afterwards (< 9 m) with the tilt reopened."""
    log = coordinated_turn_log(duration_s=60.0, imu_rate_hz=100.0, radius_m=1e6)  # near-straight flight
    est = EskfEstimator(ORIGIN, EstimatorConfig(earth_rotation=False, imu=NOISE))
    r = log.truth[0]
    roll = math.radians(3.0)
    q = np.asarray(r["q_nb"], float)
    dq = np.array([math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0])
    w, x, y, z = q
    q_err = np.array([w * dq[0] - x * dq[1], w * dq[1] + x * dq[0], y * dq[0] + z * dq[1], z * dq[0] - y * dq[1]])
    P = np.diag([0.25] * 3 + [0.01] * 3 + [math.radians(0.05) ** 2] * 3 + [1e-6] * 3 + [1e-10] * 3)
    est.initialize(r["t"], r["p_ned"], r["v_ned"], q_err, P)
    out = _run(est, log, _fixes(log, 1.0, 60.0, rate_hz=1.0))
    fix_status = [s for s in est.aid_log if s.source == "fix"]
    first_rejection = min(s.t for s in fix_status if s.reason == "gate")
    resets = [e.t for e in est.events if e.kind == "reset_to_fixes"]
    assert resets and resets[0] - first_rejection <= 15.0
    t = np.array([o[0] for o in out])
    err = np.array([o[1] for o in out])
    assert np.all(err[t >= resets[0] + 10.0] < 9.0)


def test_confidence_half_fixes_are_accepted_and_cost_under_20_percent():
    """Every fix at confidence 0.5 (R = 2·cov): all are fused, none gated out, and the RMSE stays
    within 20 % of the same fixes at confidence 1 (the weight halves, the information does not vanish)."""
    log = coordinated_turn_log(duration_s=120.0, imu_rate_hz=100.0)

    def rmse(confidence):
        est = EskfEstimator(ORIGIN, EstimatorConfig(earth_rotation=False, imu=NOISE))
        r = log.truth[0]
        est.initialize(r["t"], r["p_ned"], r["v_ned"], r["q_nb"], np.diag([9.0] * 3 + [0.1] * 3 + [1e-4] * 3 + [1e-4] * 3 + [1e-8] * 3))
        out = _run(est, log, _fixes(log, 5.0, 120.0, confidence=confidence))
        fused = [s.fused for s in est.aid_log if s.source == "fix"]
        return math.sqrt(np.mean([o[1] ** 2 for o in out if o[0] >= 10.0])), fused

    rmse_half, fused_half = rmse(0.5)
    rmse_one, _ = rmse(1.0)
    assert len(fused_half) == 23 and all(fused_half)
    assert rmse_half <= 1.2 * rmse_one


def test_self_initialisation_from_0_2_hz_fixes_without_initialize():
    """No initialize(): the filter buffers 0.2 Hz fixes (σ 3 m) and the IMU, starts itself once three
    agree (10 s in, at the latest IMU time), levels from the steady turn's rate vector, takes yaw
    from the course, and is within 10 m of the truth by 60 s."""
    log = coordinated_turn_log(duration_s=70.0, imu_rate_hz=100.0)
    est = EskfEstimator(ORIGIN, EstimatorConfig(earth_rotation=False, imu=NOISE))
    fixes = _fixes(log, 0.0, 70.0)
    out = _run(est, log, fixes)
    init = [e for e in est.events if e.kind == "self_init"]
    assert len(init) == 1 and init[0].t == pytest.approx(10.0, abs=0.01) and "levelled" in init[0].detail
    statuses = [s for s in est.aid_log if s.source == "fix"]
    assert [s.reason for s in statuses[:3]] == ["buffered_for_self_init"] * 2 + ["self_init"]
    e0 = est.estimate()
    t = np.array([o[0] for o in out])
    err = np.array([o[1] for o in out])
    assert np.all(err[t >= 60.0] < 10.0)
    # bank of the turn: atan(V²/(R g)) = atan(40²/(800·9.82)) = 11.5°; the levelling found it
    R0 = quat_to_rot(e0.q_nb)
    assert math.degrees(math.atan2(R0[2, 1], R0[2, 2])) == pytest.approx(11.5, abs=2.0)


def test_fix_from_local_metres_reads_back_as_those_metres():
    """Fix.from_ned: the estimators read the fix back at (n, e) within a millimetre, 3 km out, and
    the latitude offset is n over the meridian radius (WGS-84 M at 60.17° = 6 383 000 m ± 1 km)."""
    from navfuse.aiding.fix import fix_position_ne

    fix = Fix.from_ned(ORIGIN, 2500.0, -1800.0, np.eye(2) * 9.0, t=3.0)
    assert fix_position_ne(fix, ORIGIN) == pytest.approx([2500.0, -1800.0], abs=1e-3)
    assert fix.t == fix.t_arrival == 3.0 and fix.confidence == 1.0
    assert math.radians(fix.lat_deg - ORIGIN.lat_deg) * 6_383_000.0 == pytest.approx(2500.0, rel=2e-3)


def test_vertical_divergence_is_reported_without_a_height_source():
    """Fixes without altitude and no baro: the down σ grows past the 100 m bound and the filter says
    so (event, counter, flag); the same run with baro never does."""
    log = coordinated_turn_log(duration_s=60.0, imu_rate_hz=100.0)
    fixes = _fixes(log, 1.0, 60.0, rate_hz=1.0)

    def run(with_baro):
        est = EskfEstimator(ORIGIN, EstimatorConfig(earth_rotation=False,
                                                    imu=NOISE.model_copy(update={"accel_bias_sigma0": 0.1})))
        r = log.truth[0]
        est.initialize(r["t"], r["p_ned"], r["v_ned"], r["q_nb"], np.diag([1.0] * 3 + [0.1] * 3 + [1e-4] * 3 + [1e-2] * 3 + [1e-8] * 3))
        baro = log.baro if with_baro else []
        j = 0
        k = 0
        for t, f, w in zip(log.imu["t"][1:], log.imu["f_b"][1:], log.imu["omega_b"][1:]):
            while k < len(fixes) and fixes[k].t_arrival <= t:
                est.feed_fix(fixes[k])
                k += 1
            while j < len(baro) and baro[j]["t"] <= t:
                est.feed_baro(float(baro[j]["t"]), float(baro[j]["alt_m"]), float(baro[j]["sigma_m"]))
                j += 1
            est.feed_imu(ImuSample(float(t), f, w))
        return est

    no_baro = run(False)
    assert no_baro.vertical_diverged and no_baro.counters["vertical_divergence"] == 1
    assert "vertical_divergence" in [e.kind for e in no_baro.events]
    assert math.sqrt(no_baro.estimate().cov[2, 2]) > 100.0
    with_baro = run(True)
    assert not with_baro.vertical_diverged and with_baro.counters["vertical_divergence"] == 0


def _noisy_log(rng, accel_bias_rw):
    """The turn with white IMU noise and an accelerometer bias random walk (m/s³/√Hz)."""
    log = coordinated_turn_log(duration_s=150.0, imu_rate_hz=100.0, rng=rng, imu_noise=(NOISE.accel_noise, NOISE.gyro_noise))
    dt = float(log.imu["t"][1] - log.imu["t"][0])
    walk = np.cumsum(rng.normal(0.0, accel_bias_rw * math.sqrt(dt), (len(log.imu), 3)), axis=0)
    log.imu["f_b"] += walk
    return log


def test_nis_monitor_flags_an_imu_configured_100_times_too_optimistic():
    """A rough IMU (accelerometer bias walking at 0.05 m/s³/√Hz) with 0.2 Hz fixes σ 1 m: configured
    with its true densities the fixes' median NIS fits χ²₂ (no flag); configured 100× too
    optimistic (every density and turn-on σ / 100) the monitor says ``noise_too_optimistic``."""
    rng = np.random.default_rng(11)
    log = _noisy_log(rng, 0.05)
    fixes = _fixes(log, 5.0, 150.0, sigma=1.0, seed=2)
    true_noise = NOISE.model_copy(update={"accel_bias_rw": 0.05, "accel_bias_sigma0": 0.01})
    optimistic = ImuNoise(**{k: v / 100.0 for k, v in true_noise.model_dump().items()})
    kinds = {}
    for name, noise in (("true", true_noise), ("optimistic", optimistic)):
        est = EskfEstimator(ORIGIN, EstimatorConfig(earth_rotation=False, imu=noise))
        r = log.truth[0]
        est.initialize(r["t"], r["p_ned"], r["v_ned"], r["q_nb"], np.diag([1.0] * 3 + [0.01] * 3 + [1e-6] * 3
                                                                           + [noise.accel_bias_sigma0**2] * 3 + [1e-10] * 3))
        _run(est, log, fixes)
        kinds[name] = [e.kind for e in est.events if e.kind.startswith("noise_")]
        if name == "true":
            assert est.fix_consistency.state == "consistent" and 0.33 < est.fix_consistency.ratio < 3.0
    assert "noise_too_optimistic" not in kinds["true"]
    assert "noise_too_optimistic" in kinds["optimistic"]


def _dropout_then_wrong_match(backend_factory, log, wrong_offset_e_m=150.0):
    """0.2 Hz fixes (σ 3 m) up to 60 s, none from 60 s to 120 s, then fixes again; the first one after
    the dropout (at 120 s) is a wrong match ``wrong_offset_e_m`` east of the truth. The filter's IMU
    noise is the consumer grade (the simulated IMU here is exact), so after the dropout its position
    σ is hundreds of metres: a χ² gate that wide passes the wrong match like a good fix."""
    fixes = _fixes(log, 5.0, 170.0, dropouts=[(60.0, 120.0)])
    first = min((f for f in fixes if f.t >= 120.0), key=lambda f: f.t)
    p = log.truth["p_ned"][int(np.argmin(np.abs(log.truth["t"] - first.t)))]
    wrong = Fix.from_ned(ORIGIN, p[0], p[1] + wrong_offset_e_m, first.cov_ne, t=first.t, t_arrival=first.t_arrival)
    fixes = [wrong if f is first else f for f in fixes]
    est = backend_factory()
    r = log.truth[0]
    est.initialize(r["t"], r["p_ned"], r["v_ned"], r["q_nb"],
                   np.diag([9.0] * 3 + [0.1] * 3 + [1e-4] * 3 + [1e-4] * 3 + [1e-8] * 3))
    return est, _run(est, log, fixes), first.t


def test_first_fix_after_a_dropout_is_held_until_a_consensus_of_several():
    """The wrong match 150 m off arrives first after a 60 s dropout, inside the gate (σ_S ≫ 50 m).
    Fused alone it would put the estimate ≈ 150 m off with a covariance of a few metres (the next
    good fixes then gated out): it must not be fused. It and the next fixes are held
    (``reason="consensus_hold"``) until three good fixes over 10 s agree (the wrong match left out of
    the consensus); their consensus is then fused and the error is below 3σ of a 2-D fix error
    (12.7 m) from the consensus on. Meanwhile ``estimate()`` reports the tentative estimate, which
    fused the wrong match as a plain gate would (> 100 m off); it is not adopted."""
    log = coordinated_turn_log(duration_s=170.0, imu_rate_hz=100.0)
    config = EstimatorConfig(earth_rotation=False, imu=ImuNoise.preset("consumer"))
    est, out, t_wrong = _dropout_then_wrong_match(lambda: EskfEstimator(ORIGIN, config), log)
    status = {round(s.t, 6): s for s in est.aid_log if s.source == "fix"}
    s_wrong = status[round(t_wrong, 6)]
    assert not s_wrong.fused and s_wrong.reason == "consensus_hold"
    assert s_wrong.test_ratio < 1.0  # the plain gate would have passed it
    consensus = [e for e in est.events if e.kind == "consensus"]
    assert len(consensus) == 1 and consensus[0].detail.startswith("held; 3 fixes")
    assert consensus[0].t == pytest.approx(t_wrong + 15.0, abs=0.01)  # three good fixes: +5, +10, +15 s
    # the event names the fixes it used: the three good ones, not the wrong match
    assert consensus[0].fix_times == pytest.approx((t_wrong + 5.0, t_wrong + 10.0, t_wrong + 15.0), abs=1e-6)
    held = [s for s in est.aid_log if s.source == "fix" and s.reason == "consensus_hold"]
    assert len(held) == 3  # the wrong match and two good fixes, then the consensus fix
    # while held, estimate() reports the tentative estimate, which fused the wrong match by its own
    # gate (what a plain gate does); the consensus does not adopt it (it fused another set of fixes)
    t_all = np.array([o[0] for o in out])
    err_all = np.array([o[1] for o in out])
    assert np.all(err_all[(t_all > t_wrong + 0.5) & (t_all < t_wrong + 5.0)] > 100.0)
    assert "adopted" not in consensus[0].detail
    # once the tentative estimate's gate rejects a held good fix (+5 s on), the two disagree: the
    # reported covariance is the mixture of the tentative estimate and the prediction, whose σ
    # covers the > 100 m error (before: a few metres, error/σ ≫ 3)
    sig_all = np.array([o[2] for o in out])
    disputed = (t_all > t_wrong + 5.5) & (t_all < consensus[0].t - 0.5)
    assert disputed.sum() >= 8 and np.all(err_all[disputed] > 100.0)
    assert np.all(err_all[disputed] < 3.0 * sig_all[disputed]), (err_all[disputed] / sig_all[disputed]).max()
    t = np.array([o[0] for o in out])
    err = np.array([o[1] for o in out])
    assert np.all(err[t >= consensus[0].t + 0.5] < 3.0 * math.sqrt(2.0) * 3.0), err[t >= consensus[0].t + 0.5].max()
    assert all(s.fused for s in est.aid_log if s.source == "fix" and s.t > consensus[0].t)
    # the same run gated fix by fix (the behaviour before): the wrong match is fused alone and the
    # estimate sits ≈ 150 m off it with a covariance of a few metres, gating out the good fixes after it
    plain = EstimatorConfig(earth_rotation=False, imu=ImuNoise.preset("consumer"), reset=ResetConfig(consensus_after_gap=False))
    est0, out0, _ = _dropout_then_wrong_match(lambda: EskfEstimator(ORIGIN, plain), log)
    s0 = {round(s.t, 6): s for s in est0.aid_log if s.source == "fix"}
    assert s0[round(t_wrong, 6)].fused
    t0, err0, sig0 = (np.array(c) for c in zip(*out0))
    after = (t0 > t_wrong) & (t0 < t_wrong + 5.0)
    assert np.all(err0[after] > 100.0) and np.all(sig0[after] < 30.0)


def test_consensus_found_after_three_wrong_matches_before_three_good_fixes():
    """As seed 4 of ``benchmarks/reacquisition.py`` after its dropout: three wrong matches (697,
    419 and 473 m off the prediction, in different directions) come before three good fixes, whose
    innovations follow the prediction's drift, y = (700 + 25·t, −300 + 5·t) m (σ 3 m). Leaving out
    the worst-fitting fix one at a time cannot find them (a line through all six fits a good one
    worst); the rule must still find the three good ones at the third (10 s after the first) and
    shift the position onto them: the drift line's value at the last fix, (950, −250) m within 5 m,
    and its slope (25, 5) m/s within 2 m/s."""
    rule = FixResetRule(ResetConfig())
    R = np.eye(2) * 9.0
    wrong = [(0.0, [697.0, 0.0]), (5.0, [0.0, -419.0]), (10.0, [-300.0, 380.0])]
    good_t = [15.0, 20.0, 25.0]
    noise = [np.array([1.5, -2.0]), np.array([-2.5, 1.0]), np.array([1.0, 1.0])]
    reset = None
    for t, y in wrong:
        assert rule.observe_diverged(t, np.array(y), R) is None
    for t, n in zip(good_t, noise):
        reset = rule.observe_diverged(t, np.array([700.0 + 25.0 * (t - 15.0), -300.0 + 5.0 * (t - 15.0)]) + n, R)
        if t < 25.0:
            assert reset is None
    assert reset is not None and reset.n_fixes == 3
    assert reset.position_shift_at(25.0) == pytest.approx([950.0, -250.0], abs=5.0)
    assert reset.velocity_shift_at(25.0) == pytest.approx([25.0, 5.0], abs=2.0)


def test_levelling_with_the_fixes_acceleration_recovers_roll_and_pitch():
    """A body at roll 5°, pitch 8°, yaw 30° accelerating by (1.0, −0.5, 0) m/s² NED reads
    f_b = Rᵀ(a − g); the plain levelling of f_b is off by the acceleration's tilt
    (≈ atan(1.1/9.81) ≈ 6.4°), :func:`level_with_acceleration` with that acceleration gets roll and
    pitch back to 0.01°."""
    from navfuse.estimators.self_init import level_from_specific_force, level_with_acceleration, quat_from_euler

    roll, pitch, yaw = math.radians(5.0), math.radians(8.0), math.radians(30.0)
    R = quat_to_rot(quat_from_euler(roll, pitch, yaw))
    a = np.array([1.0, -0.5, 0.0])
    f_b = R.T @ (a - np.array([0.0, 0.0, 9.81]))
    r0, p0 = level_from_specific_force(f_b)
    assert math.degrees(math.hypot(r0 - roll, p0 - pitch)) > 5.0
    r1, p1 = level_with_acceleration(f_b, a[:2], yaw, 9.81)
    assert math.degrees(r1) == pytest.approx(5.0, abs=0.01) and math.degrees(p1) == pytest.approx(8.0, abs=0.01)


def _flat_turn_log(yaw_rate_of_t, duration_s, gyro_scale_z=0.0, speed_mps=40.0, imu_rate_hz=100.0):
    """Level flight at constant speed with the yaw rate ``yaw_rate_of_t(t)`` (rad/s) and no bank
    (a flat turn: attitude Rz(ψ), body rate (0, 0, ψ̇), f_b = Rzᵀ(a − g), exact); the gyro's z
    axis reads ``(1 + gyro_scale_z)·ψ̇``."""
    from navfuse.estimators.eskf import gravity_ned
    from navfuse.records import AIRSPEED_DTYPE, BARO_DTYPE, HEADING_DTYPE, IMU_DTYPE, ODOMETRY_DTYPE, TRUTH_DTYPE, FlightLog

    dt = 1.0 / imu_rate_hz
    t = np.arange(0.0, duration_s + 1e-9, dt)
    rate = np.array([yaw_rate_of_t(x) for x in t])
    psi = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * dt)])
    c, s = np.cos(psi), np.sin(psi)
    v = speed_mps * np.stack([c, s, np.zeros_like(t)], 1)
    p = np.concatenate([[np.zeros(3)], np.cumsum(0.5 * (v[1:] + v[:-1]) * dt, axis=0)]) + np.array([0.0, 0.0, -200.0])
    a = speed_mps * rate[:, None] * np.stack([-s, c, np.zeros_like(t)], 1)
    g = np.array([gravity_ned(pp, ORIGIN) for pp in p[:: max(1, len(p) // 50)]]).mean(axis=0)
    f_n = a - g
    f_b = np.stack([c * f_n[:, 0] + s * f_n[:, 1], -s * f_n[:, 0] + c * f_n[:, 1], f_n[:, 2]], 1)
    truth = np.zeros(len(t), TRUTH_DTYPE)
    truth["t"], truth["p_ned"], truth["v_ned"] = t, p, v
    truth["q_nb"] = np.stack([np.cos(psi / 2), np.zeros_like(t), np.zeros_like(t), np.sin(psi / 2)], 1)
    imu = np.zeros(len(t), IMU_DTYPE)
    imu["t"], imu["f_b"] = t, f_b
    imu["omega_b"] = np.stack([np.zeros_like(t), np.zeros_like(t), (1.0 + gyro_scale_z) * rate], 1)
    empty = [np.zeros(0, d) for d in (BARO_DTYPE, HEADING_DTYPE, AIRSPEED_DTYPE, ODOMETRY_DTYPE)]
    return FlightLog(ORIGIN, truth, imu, empty[0], empty[1], empty[2], empty[3], {"scenario_name": "flat turn"})


def test_gyro_scale_factor_keeps_the_yaw_sigma_honest_in_and_after_a_turn():
    """A gyro whose z axis reads 1 % high (bias turn-on σ 1e-4 rad/s), 60 s of a 0.1 rad/s turn
    between straight legs, 1 Hz fixes (σ 3 m) until the turn ends, then 60 s straight without fixes.
    In the turn the scale error is a 1e-3 rad/s rate error, 10× the bias σ: a filter that does not
    model the scale cannot explain it and ends the turn with a yaw error beyond 4σ of its own yaw σ.
    With ``gyro_scale_sigma0`` = 1 % the filter estimates the scale (within 0.5 % of the 1 %) and
    the yaw error stays inside 2σ at the end of the turn and 3σ after the straight leg."""
    rate = lambda t: 0.1 if 40.0 <= t < 100.0 else 0.0  # noqa: E731
    log = _flat_turn_log(rate, 160.0, gyro_scale_z=0.01)
    fixes = _fixes(log, 1.0, 100.0, rate_hz=1.0)

    def yaw_z(est):
        e = est.estimate()
        R, R_true = quat_to_rot(e.q_nb), quat_to_rot(log.truth["q_nb"][int(np.argmin(np.abs(log.truth["t"] - e.t)))])
        err = math.atan2(R[1, 0], R[0, 0]) - math.atan2(R_true[1, 0], R_true[0, 0])
        return abs(err) / math.sqrt(e.cov[8, 8])

    def run(scale_sigma):
        noise = NOISE.model_copy(update={"gyro_scale_sigma0": scale_sigma})
        est = EskfEstimator(ORIGIN, EstimatorConfig(earth_rotation=False, imu=noise))
        r = log.truth[0]
        est.initialize(r["t"], r["p_ned"], r["v_ned"], r["q_nb"],
                       np.diag([9.0] * 3 + [0.1] * 3 + [1e-4] * 3 + [1e-4] * 3 + [1e-8] * 3))
        _run(est, log, fixes, t_end=100.0)
        z_turn, s_z = yaw_z(est), est._x[20]
        _run(est, log, [])
        return z_turn, yaw_z(est), s_z

    z_turn_plain, _, _ = run(0.0)
    z_turn, z_after, s_z = run(0.01)
    assert z_turn_plain > 4.0
    assert z_turn < 2.0 and z_after < 3.0
    assert s_z == pytest.approx(0.01, abs=0.005)


def _bench_module(name):
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(name, Path(__file__).resolve().parents[2] / "benchmarks" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_benchmark_counts_a_held_fix_used_by_the_consensus_as_used_not_rejected():
    """``benchmarks/reacquisition.py``'s good-fix count on a hand-made log: good fixes at 0, 5, …, 45 s,
    a wrong match at 50 s. 0 and 5 s are held for agreement and used by the consensus at 10 s
    (its ``fix_times``); 15 s is held and never used; 25 and 30 s are gate rejections (later used by
    a reset to fixes at 35 s: still rejections); the rest are fused. Rejected: 15, 25, 30 s = 3 of 10
    good decisions; longest run 25–30 s = 5 + 5 = 10 s (15 s alone: 5 s); held then used: 2 of 10, the
    longest hold 10 − 0 = 10 s. Counted as before (every unfused good decision), it was 5 of 10."""
    from types import SimpleNamespace

    from navfuse.estimators.base import EstimatorEvent

    bench = _bench_module("reacquisition")
    times = [5.0 * k for k in range(11)]
    fixes = [SimpleNamespace(t=t, provenance=SimpleNamespace(truth_outlier=t == 50.0)) for t in times]
    decision = {0.0: (False, "consensus_hold"), 5.0: (False, "consensus_hold"), 10.0: (True, "consensus"),
                15.0: (False, "consensus_hold"), 25.0: (False, "gate"), 30.0: (False, "gate"),
                35.0: (True, "reset_to_fixes"), 50.0: (False, "gate")}
    aid_log = [SimpleNamespace(t=t, source="fix", fused=decision.get(t, (True, ""))[0], reason=decision.get(t, (True, ""))[1])
               for t in times]
    events = [EstimatorEvent(10.0, "consensus", "held; 3 fixes", (0.0, 5.0, 10.0)),
              EstimatorEvent(35.0, "reset_to_fixes", "3 fixes", (25.0, 30.0, 35.0))]
    r = bench.good_fix_rejections(SimpleNamespace(fixes=fixes, aid_log=aid_log, events=events), 0.0)
    assert r["good_fixes_rejected_after_reacquisition"] == pytest.approx(0.3)
    assert r["longest_good_fix_rejection_run_s"] == pytest.approx(10.0)
    assert r["good_fixes_held_for_agreement"] == pytest.approx(0.2)
    assert r["longest_hold_s"] == pytest.approx(10.0)


def test_benchmark_horizontal_nees_leaves_the_vertical_out():
    """Ten 1 Hz samples after the denial (60 s), unit horizontal covariance, a vertical σ of 1 m: horizontal
    errors with NEES 1.0 (in the 2-dof 95 % band 0.0506–7.38) on samples 0–7, 9.0 on 8–9 (above it); a
    vertical error of 10 m on every sample (3-D NEES ≥ 100). Horizontal in band: 8 of 10 = 0.8."""
    from types import SimpleNamespace

    bench = _bench_module("reacquisition")
    t = 60.0 + np.arange(10.0)
    e = np.zeros((10, 3))
    e[:8, 0] = 1.0
    e[8:, 0] = 3.0
    e[:, 2] = 10.0
    cov = np.tile(np.eye(15), (10, 1, 1))
    result = SimpleNamespace(fused=SimpleNamespace(t=t, p_ned=e, cov=cov), truth=SimpleNamespace(p_ned=np.zeros((10, 3))),
                             denied_from_s=60.0)
    assert bench.horizontal_nees_in_band(result) == pytest.approx(0.8)
