"""ESKF behaviour on an exact analytic flight (a steady coordinated turn, see conftest)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from navfuse.estimators.base import EstimatorConfig, ImuNoise, ResetConfig
from navfuse.estimators.eskf import EskfEstimator
from navfuse.fixsources.parametric import ParametricFixConfig, ParametricFixSource
from navfuse.metrics import nees_band
from navfuse.records import Fix, FixProvenance, ImuSample

from conftest import ORIGIN, coordinated_turn_log

P0 = np.diag([1.0] * 3 + [0.1] * 3 + [1e-4] * 3 + [1e-4] * 3 + [1e-8] * 3)


def _filter(log, config: EstimatorConfig | None = None, P=P0) -> EskfEstimator:
    est = EskfEstimator(ORIGIN, config or EstimatorConfig(earth_rotation=False))
    r = log.truth[0]
    est.initialize(r["t"], r["p_ned"], r["v_ned"], r["q_nb"], P)
    return est


def _run(est, log, fixes=(), t_end=None, estimate_every_s=None, baro=()):
    """Feed IMU, fixes (and baro) in arrival order; returns [(t, p_ned, cov)] sampled every ``estimate_every_s``."""
    fixes = sorted(fixes, key=lambda f: f.t_arrival)
    k, j, out, next_t = 0, 0, [], 0.0
    for t, f, w in zip(log.imu["t"][1:], log.imu["f_b"][1:], log.imu["omega_b"][1:]):
        if t_end is not None and t > t_end:
            break
        while k < len(fixes) and fixes[k].t_arrival <= t:
            est.feed_fix(fixes[k])
            k += 1
        while j < len(baro) and baro[j]["t"] <= t:
            est.feed_baro(float(baro[j]["t"]), float(baro[j]["alt_m"]), float(baro[j]["sigma_m"]))
            j += 1
        est.feed_imu(ImuSample(float(t), f, w))
        if estimate_every_s and t >= next_t:
            e = est.estimate()
            out.append((e.t, e.p_ned, e.cov))
            next_t += estimate_every_s
    return out


def _truth_p(log, t):
    i = int(np.argmin(np.abs(log.truth["t"] - t)))
    return log.truth["p_ned"][i]


def test_noiseless_imu_with_fixes_tracks_truth_within_half_metre_over_ten_minutes():
    log = coordinated_turn_log(duration_s=600.0, imu_rate_hz=100.0)
    # fixes σ 0.2 m: the filter's own horizontal σ settles near 0.7·σ_fix, so with σ 0.3 m the 0.5 m
    # bound sat at 2.3σ and a consistent filter crossed it by chance (measured: 0.53 m at t = 60 s with
    # every fix at confidence 1); at 0.2 m it is at ~3.4σ and a drift or lag still shows
    src = ParametricFixSource(ParametricFixConfig(rate_hz=1.0, sigma_m=0.2, seed=3))
    cfg = EstimatorConfig(earth_rotation=False, imu=ImuNoise(gyro_noise=1e-5, accel_noise=1e-3, gyro_bias_rw=1e-7,
                                                             accel_bias_rw=1e-5))
    est = _filter(log, cfg, P=np.diag([0.25] * 3 + [0.01] * 3 + [1e-6] * 3 + [1e-6] * 3 + [1e-10] * 3))
    samples = _run(est, log, src.fixes(log.truth, ORIGIN, 1.0, 600.0), estimate_every_s=5.0, baro=log.baro)
    errors = [np.linalg.norm(p - _truth_p(log, t)) for t, p, _ in samples]
    assert samples[-1][0] == pytest.approx(600.0, abs=5.0)
    assert max(errors) < 0.5


def test_without_fixes_covariance_grows_and_nees_stays_in_band():
    rng = np.random.default_rng(7)
    noise = ImuNoise(accel_noise=3.9e-3, gyro_noise=8.7e-5, accel_bias_rw=1e-4, gyro_bias_rw=1e-6,
                     accel_bias_sigma0=0.01, gyro_bias_sigma0=1e-4)
    bias = rng.normal(0.0, 0.01, 3)
    log = coordinated_turn_log(duration_s=60.0, rng=rng, imu_noise=(noise.accel_noise, noise.gyro_noise), accel_bias=bias)
    P = np.diag([1.0] * 3 + [0.01] * 3 + [1e-6] * 3 + [1e-4] * 3 + [1e-8] * 3)
    est = EskfEstimator(ORIGIN, EstimatorConfig(earth_rotation=False, imu=noise))
    r = log.truth[0]
    # start with an error drawn from the initial covariance, as consistency assumes
    est.initialize(r["t"], r["p_ned"] + rng.normal(0, 1.0, 3), r["v_ned"] + rng.normal(0, 0.1, 3), r["q_nb"], P)
    samples = _run(est, log, estimate_every_s=1.0)
    sigma = [math.sqrt(c[0, 0] + c[1, 1]) for _, _, c in samples]
    nees = [float((p - _truth_p(log, t)) @ np.linalg.solve(c[:3, :3], p - _truth_p(log, t))) for t, p, c in samples]
    lo, hi = nees_band()
    assert sigma[-1] > 5.0 * sigma[1]
    assert np.mean([(lo <= x <= hi) for x in nees]) >= 0.9


def _good_fixes(log, t0, t1, sigma=2.0, seed=5, latency=0.0):
    return ParametricFixSource(ParametricFixConfig(rate_hz=1.0, sigma_m=sigma, latency_s=latency, seed=seed)).fixes(
        log.truth, ORIGIN, t0, t1)


def _offset_fix(log, t, offset_ne, sigma=2.0):
    p = _truth_p(log, t)
    lat, lon, _ = ORIGIN.to_geodetic(np.array([p[0] + offset_ne[0], p[1] + offset_ne[1], 0.0]))
    return Fix(t, t, float(lat), float(lon), np.eye(2) * sigma**2, 0.9, FixProvenance("test", truth_outlier=True))


def test_single_200m_outlier_is_rejected_by_the_gate(turn_log):
    est = _filter(turn_log)
    fixes = _good_fixes(turn_log, 1.0, 60.0)
    fixes = [f for f in fixes if abs(f.t - 30.0) > 1e-6] + [_offset_fix(turn_log, 30.0, (200.0, 0.0))]
    _run(est, turn_log, fixes, t_end=60.0)
    status = [a for a in est.aid_log if a.source == "fix" and abs(a.t - 30.0) < 1e-6][0]
    assert not status.fused and status.reason == "gate" and status.test_ratio > 1.0
    assert np.linalg.norm(est.estimate().p_ned - _truth_p(turn_log, est.estimate().t)) < 2.0


def test_slow_30m_fix_bias_shows_in_the_innovations(turn_log):
    def innovation_stats(bias_rate):
        est = _filter(turn_log)
        cfg = ParametricFixConfig(rate_hz=1.0, sigma_m=2.0, bias_rate_ne_mps=(bias_rate, 0.0), seed=9)
        _run_with_odometry(est, turn_log, ParametricFixSource(cfg).fixes(turn_log.truth, ORIGIN, 0.0, 120.0))
        late = [a for a in est.aid_log if a.source == "fix" and a.t > 60.0]
        normalized_north = np.mean([a.innovation[0] / math.sqrt(a.innovation_variance[0]) for a in late])
        return normalized_north, np.mean([a.test_ratio for a in late]), sum(not a.fused for a in late)

    n0, ratio0, rejected0 = innovation_stats(0.0)
    n1, ratio1, rejected1 = innovation_stats(30.0 / 120.0)  # north bias growing to 30 m at 120 s
    assert abs(n0) < 0.2 and n1 > 0.3
    assert ratio1 > 2.0 * ratio0
    assert rejected0 <= 2 and rejected1 >= 5


def _run_with_odometry(est, log, fixes):
    events = [(f.t_arrival, 0, f) for f in fixes] + [(float(r["t"]), 1, r) for r in log.odometry]
    events.sort(key=lambda e: (e[0], e[1]))
    k = 0
    for t, f, w in zip(log.imu["t"][1:], log.imu["f_b"][1:], log.imu["omega_b"][1:]):
        while k < len(events) and events[k][0] <= t:
            _, kind, item = events[k]
            if kind == 0:
                est.feed_fix(item)
            else:
                est.feed_odometry(float(item["t"]), item["v_b"], item["sigma_mps"])
            k += 1
        est.feed_imu(ImuSample(float(t), f, w))


def test_fix_one_second_late_matches_the_same_fix_on_time(make_turn_log):
    rng = np.random.default_rng(21)
    log = make_turn_log(duration_s=45.0, rng=rng, imu_noise=(3.9e-3, 8.7e-5), accel_bias=(0.02, -0.01, 0.0))
    # the fix at 40 s comes after a 30 s gap, alone: with the consensus after a gap it would be held
    # (tests/estimators/test_reacquisition.py); here the delay replay of one fix is what is tested
    cfg = EstimatorConfig(earth_rotation=False, reset=ResetConfig(consensus_after_gap=False))
    fixes_on_time = _good_fixes(log, 1.0, 10.0) + _good_fixes(log, 40.0, 41.0, seed=8)
    late = [Fix(f.t, f.t + 1.0, f.lat_deg, f.lon_deg, f.cov_ne, f.confidence, f.provenance) for f in fixes_on_time]
    a, b, c = _filter(log, cfg), _filter(log, cfg), _filter(log, cfg)
    _run(a, log, fixes_on_time, t_end=42.0)
    _run(b, log, late, t_end=42.0)
    _run(c, log, fixes_on_time[:-1], t_end=42.0)
    pa, pb, pc = a.estimate().p_ned, b.estimate().p_ned, c.estimate().p_ned
    assert np.linalg.norm(pa - pb) < 0.2
    assert np.linalg.norm(pa - pc) > 1.0  # the last fix mattered


def test_bad_inputs_are_counted_and_skipped_and_the_filter_keeps_running(turn_log):
    est = _filter(turn_log)
    imu = turn_log.imu
    for k in range(1, 2001):
        t, f, w = float(imu["t"][k]), imu["f_b"][k].copy(), imu["omega_b"][k]
        if k == 500:
            est.feed_imu(ImuSample(t, np.array([np.nan, 0.0, -9.8]), w))
        if k == 600:
            est.feed_imu(ImuSample(t, np.array([np.inf, 0.0, -9.8]), w))
        est.feed_imu(ImuSample(t, f, w))
        if k == 700:
            est.feed_imu(ImuSample(t, f, w))  # duplicate
            est.feed_imu(ImuSample(t - 0.5, f, w))  # backwards
        if k == 1000:
            good = _good_fixes(turn_log, t, t + 0.5)[0]
            bad_cov = Fix(good.t, good.t, good.lat_deg, good.lon_deg, np.array([[4.0, 0.0], [0.0, -1.0]]), 0.9,
                          good.provenance)
            far = Fix(good.t, good.t, good.lat_deg + 5.0, good.lon_deg, good.cov_ne, 0.9, good.provenance)
            s1, s2 = est.feed_fix(bad_cov), est.feed_fix(far)
    c = est.counters
    assert (c["imu_nonfinite"], c["imu_duplicate"], c["imu_time_backwards"]) == (2, 1, 1)
    assert (c["fix_bad_covariance"], c["fix_outside_map"]) == (1, 1)
    assert not s1.fused and s1.reason == "bad_input:fix_bad_covariance"
    assert not s2.fused and s2.reason == "bad_input:fix_outside_map"
    e = est.estimate()
    assert e.t == pytest.approx(float(imu["t"][2000]))
    assert np.linalg.norm(e.p_ned - _truth_p(turn_log, e.t)) < 1.0


def test_divergence_is_recovered_by_a_consensus_of_fixes_never_by_one_outlier(turn_log):
    """σ_h beyond a 20 m bound: divergence. The first fix after it is a 200 m outlier — it must
    not become the position; the recovery waits until three fixes over ≥ 4 s agree, and then
    sits on them (truth ± a few m), the outlier left out of the consensus."""
    est = _filter(turn_log, EstimatorConfig(earth_rotation=False, max_position_sigma_m=20.0),
                  P=np.diag([1.0] * 3 + [1.0] * 3 + [1e-4] * 3 + [1e-2] * 3 + [1e-6] * 3))
    fixes = [_offset_fix(turn_log, 40.0, (200.0, 0.0))] + _good_fixes(turn_log, 41.0, 46.0)
    _run(est, turn_log, fixes[:2], t_end=41.5)
    assert est.diverged and [e.kind for e in est.events if e.kind != "vertical_divergence"] == ["divergence"]
    statuses = [s for s in est.aid_log if s.source == "fix"]
    assert [s.reason for s in statuses] == ["diverged", "diverged"]
    _run(est, turn_log, fixes[2:], t_end=46.5)
    kinds = [e.kind for e in est.events if e.kind != "vertical_divergence"]
    assert kinds == ["divergence", "recovery"]
    assert est.counters["divergence"] == 1 and est.reset_counter == 1 and not est.diverged
    e = est.estimate()
    assert np.linalg.norm(e.p_ned[:2] - _truth_p(turn_log, e.t)[:2]) < 10.0
    assert math.sqrt(e.cov[0, 0] + e.cov[1, 1]) < 20.0


def test_repeated_consistent_rejections_reset_the_position_to_the_fixes(turn_log):
    est = _filter(turn_log, P=np.diag([0.01] * 3 + [1e-4] * 3 + [1e-6] * 3 + [1e-6] * 3 + [1e-10] * 3))
    est._x[0] += 80.0  # an overconfident 80 m north error: every fix is gated out
    _run(est, turn_log, _good_fixes(turn_log, 1.0, 30.0), t_end=30.0)
    assert [e.kind for e in est.events][:1] == ["reset_to_fixes"]
    assert est.reset_counter >= 1
    assert np.linalg.norm(est.estimate().p_ned[:2] - _truth_p(turn_log, est.estimate().t)[:2]) < 5.0


def test_decimated_transition_matches_van_loan_discretization(turn_log):
    """The closed-form Φ, Q of a covariance step equal filterpy's Van Loan discretisation of the same F, G."""
    from filterpy.common import van_loan_discretization

    cfg = EstimatorConfig()  # Earth rotation on, so F has its Coriolis and Earth-rate blocks
    est = _filter(turn_log, cfg)
    for t, f, w in zip(turn_log.imu["t"][1:9], turn_log.imu["f_b"][1:9], turn_log.imu["omega_b"][1:9]):
        est.feed_imu(ImuSample(float(t), f, w))  # 8 samples: one pending, not yet propagated interval
    Phi, Q = est._transition()
    T = est._T_pending
    F = est._dynamics()
    n = cfg.imu
    sigma = [0.0] * 3 + [n.accel_noise] * 3 + [n.gyro_noise] * 3 + [n.accel_bias_rw] * 3 + [n.gyro_bias_rw] * 3 + [
        cfg.baro_bias_rw_m, cfg.heading_bias_rw_rad] + [0.0] * 3  # the gyro scale factors are random constants
    Phi_vl, Q_vl = van_loan_discretization(F, np.diag(sigma), T)
    # a scale-factor error s makes the rate error −diag(ω)·s: over the step, δθ' = −R·diag(ω̄)·δs
    w_mean = np.mean(turn_log.imu["omega_b"][1:9], axis=0)
    assert F[6:9, 17:20] == pytest.approx(-est._rot() @ np.diag(w_mean), abs=1e-9)
    assert T == pytest.approx(8 / 200.0)
    # Φ is expm(FT) to second order: the third-order terms are ≈ T³·|f|/6 ≈ 1e-4
    assert np.abs(Phi - Phi_vl).max() < 2e-4
    assert np.linalg.norm(Q - Q_vl) / np.linalg.norm(Q_vl) < 1e-3


def test_estimate_at_a_past_time_replays_the_buffer_to_that_time(turn_log):
    """The filtered state at a past IMU time equals the one the filter reported then (no
    later measurement valid before it), a fix valid before ``t`` that arrives later moves
    it, and times outside the buffer are refused."""
    est = _filter(turn_log)
    fixes = _good_fixes(turn_log, 1.0, 30.0)
    live = {}
    k = 0
    for t, f, w in zip(turn_log.imu["t"][1:], turn_log.imu["f_b"][1:], turn_log.imu["omega_b"][1:]):
        if t > 30.0:
            break
        while k < len(fixes) and fixes[k].t_arrival <= t:
            est.feed_fix(fixes[k])
            k += 1
        est.feed_imu(ImuSample(float(t), f, w))
        if t > 29.0:
            live[round(float(t), 6)] = est.estimate()
    now = est.estimate().t
    for back_s in (0.005, 0.23, 0.5, 0.98):
        t_past = min(live, key=lambda x: abs(x - (now - back_s)))
        at = est.estimate_at(t_past)
        assert at.t == pytest.approx(t_past)
        assert np.allclose(at.p_ned, live[t_past].p_ned, atol=1e-6)
        assert np.allclose(at.q_nb, live[t_past].q_nb, atol=1e-9)
        assert np.allclose(at.cov, live[t_past].cov, rtol=1e-6, atol=1e-12)
        # the state *then* (fixes σ 2 m), not the state now, 30 m/s × back_s further on
        assert np.linalg.norm(at.p_ned - _truth_p(turn_log, t_past)) < 4.0
        if back_s > 0.2:
            assert np.linalg.norm(est.estimate().p_ned - _truth_p(turn_log, t_past)) > 6.0
    assert np.allclose(est.estimate_at(now).p_ned, est.estimate().p_ned)
    t_half = min(live, key=lambda x: abs(x - (now - 0.5)))
    est.feed_fix(_offset_fix(turn_log, now - 0.7, (4.0, 0.0)))  # valid before t_half, arrives now
    moved = est.estimate_at(t_half).p_ned - live[t_half].p_ned
    assert moved[0] > 0.3
    with pytest.raises(ValueError, match="before the buffer"):
        est.estimate_at(now - 10.0)
    with pytest.raises(ValueError, match="latest IMU sample"):
        est.estimate_at(now + 1.0)
