"""Estimator details against values written down by hand, a brute-force fit or a closed form.

Found by mutation testing (``benchmarks/mutation.py --modules navfuse/estimators --sample 30``
and ``--sample 70 --sample-seed 2``): self-initialisation (levelling, course, covariances),
the reasons and counters of refused inputs, the gate each kind of aid is tested against and
the reset counter were pinned by no selected test.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from navfuse.records import GeoOrigin

ORIGIN = GeoOrigin(60.17, 24.94, 20.0)
G = 9.81


def _specific_force(roll, pitch):
    """f_b = −R_nbᵀ·(0, 0, g) of a body at rest (FRD), written out for roll φ and pitch θ:
    (g sin θ, −g sin φ cos θ, −g cos φ cos θ)."""
    return np.array([G * math.sin(pitch), -G * math.sin(roll) * math.cos(pitch), -G * math.cos(roll) * math.cos(pitch)])


def test_levelling_reads_roll_and_pitch_from_the_specific_force_at_rest():
    from navfuse.estimators.self_init import level_from_specific_force

    for roll, pitch in ((0.1, 0.0), (0.0, -0.2), (-0.3, 0.25)):
        assert level_from_specific_force(_specific_force(roll, pitch)) == pytest.approx((roll, pitch), abs=1e-12)


def test_levelling_in_a_steady_turn_reads_the_bank_from_the_rate_vector():
    """A 20° bank turning right at 0.1 rad/s: the body sees ψ̇·(−sin θ, sin φ cos θ, cos φ cos θ)."""
    from navfuse.estimators.self_init import level_from_turn_rate

    phi, theta = math.radians(20.0), math.radians(3.0)
    w = 0.1 * np.array([-math.sin(theta), math.sin(phi) * math.cos(theta), math.cos(phi) * math.cos(theta)])
    assert level_from_turn_rate(w) == pytest.approx((phi, theta), abs=1e-12)
    assert level_from_turn_rate(-w) == pytest.approx((phi, theta), abs=1e-12)  # turning left, same bank sign


def _fixes(velocity_ne=(8.0, 6.0), var=4.0, n=5, alt=None):
    from navfuse.estimators.self_init import FixSample

    v = np.asarray(velocity_ne)
    return [FixSample(float(t), np.array([100.0, -50.0]) + v * t, np.eye(2) * var,
                      None if alt is None else alt, None if alt is None else 9.0) for t in range(n)]


def _polyfit_cov(ts, var, t0, order=2):
    """numpy's weighted polyfit covariance (unscaled) of the coefficients in powers of (t − t0), low order first."""
    x = np.asarray(ts, float) - t0
    y = 0.3 * x  # any data: the unscaled covariance depends only on the design and weights
    _, cov = np.polyfit(x, y, order, w=np.full(len(x), 1.0 / math.sqrt(var)), cov="unscaled")
    return cov[::-1, ::-1]


def test_self_initialisation_from_five_fixes_on_a_line_and_a_tilted_imu():
    """Fixes every second at (100, −50) + (8, 6)·t m, σ² 4 m², IMU at rest rolled 5°, pitched −2°:
    at t0 = 4 s the state is (132, −26) m, (8, 6) m/s, yaw atan2(6, 8) = 36.87°, roll 5°, pitch −2°.
    Variances: position and velocity those of a weighted parabola fit (numpy.polyfit here), the
    velocity's raised by the 1 m/s floor²; yaw σ² = max var v / 10² + (10°)²; tilt (2°)²; height (300 m)²."""
    from navfuse.estimators.base import ImuNoise, SelfInitConfig
    from navfuse.aiding.altitude import LocalVertical
    from navfuse.estimators.self_init import initial_state
    from sim.camera.model import quat_to_rot, euler_to_rot

    cfg, noise = SelfInitConfig(), ImuNoise()
    f = np.tile(_specific_force(math.radians(5.0), math.radians(-2.0)), (100, 1))
    w = np.zeros((100, 3))
    s = initial_state(_fixes(), f, w, 4.0, cfg, noise, LocalVertical(20.0, 6.4e6), g_mps2=G)
    assert s.n_fixes == 5 and s.levelled
    assert s.p_ned[:2] == pytest.approx([132.0, -26.0], abs=1e-9)
    assert s.v_ned == pytest.approx([8.0, 6.0, 0.0], abs=1e-9)
    R = quat_to_rot(s.q_nb)
    assert R == pytest.approx(euler_to_rot(math.radians(5.0), math.radians(-2.0), math.atan2(6.0, 8.0)), abs=1e-9)
    cov = _polyfit_cov(range(5), 4.0, 4.0)
    d = np.diag(s.cov)
    assert d[0] == pytest.approx(cov[0, 0], rel=1e-9) and d[1] == pytest.approx(cov[0, 0], rel=1e-9)
    assert d[3] == pytest.approx(cov[1, 1] + 1.0, rel=1e-9) and d[4] == pytest.approx(cov[1, 1] + 1.0, rel=1e-9)
    assert d[2] == pytest.approx(300.0**2) and d[5] == pytest.approx(3.0**2)
    assert d[6] == pytest.approx(math.radians(2.0) ** 2) and d[7] == pytest.approx(math.radians(2.0) ** 2)
    assert d[8] == pytest.approx((cov[1, 1] + 1.0) / 100.0 + math.radians(10.0) ** 2, rel=1e-9)
    assert d[9:12] == pytest.approx([noise.accel_bias_sigma0**2] * 3)
    assert d[12:15] == pytest.approx([noise.gyro_bias_sigma0**2] * 3)


def test_self_initialisation_below_the_course_speed_and_with_an_unsteady_imu():
    """1 m/s (below min_speed 3 m/s): yaw 0 with σ π. An IMU reading 2 g: not levelled, tilt σ 20°."""
    from navfuse.estimators.base import ImuNoise, SelfInitConfig
    from navfuse.aiding.altitude import LocalVertical
    from navfuse.estimators.self_init import initial_state

    f = np.tile([0.0, 0.0, -2.0 * G], (10, 1))
    s = initial_state(_fixes((1.0, 0.0)), f, np.zeros((10, 3)), 4.0, SelfInitConfig(), ImuNoise(),
                      LocalVertical(20.0, 6.4e6), g_mps2=G)
    assert not s.levelled
    assert s.q_nb == pytest.approx([1.0, 0.0, 0.0, 0.0], abs=1e-12)
    d = np.diag(s.cov)
    assert d[8] == pytest.approx(math.pi**2)
    assert d[6] == pytest.approx(math.radians(20.0) ** 2)
    spinning = np.tile([0.0, 0.0, math.radians(5.0)], (10, 1))  # steady 1 g but turning 5°/s level: levelled by rate
    s = initial_state(_fixes(), np.tile([0.0, 0.0, -G], (10, 1)), spinning, 4.0, SelfInitConfig(), ImuNoise(),
                      LocalVertical(20.0, 6.4e6), g_mps2=G)
    assert s.levelled


def test_self_initialisation_takes_the_height_from_the_fix_altitudes():
    """Fixes with altitude 150 m (σ² 9 m²) near an origin 20 m high: p_d = height(p_ne, 0) − 150 m,
    i.e. −130 m plus the curvature drop ‖p_ne‖²/2R; variance 9/5 m²."""
    from navfuse.estimators.base import ImuNoise, SelfInitConfig
    from navfuse.aiding.altitude import LocalVertical
    from navfuse.estimators.self_init import initial_state

    s = initial_state(_fixes(alt=150.0), np.zeros((0, 3)), np.zeros((0, 3)), 4.0, SelfInitConfig(), ImuNoise(),
                      LocalVertical(20.0, 6.4e6), g_mps2=G)
    assert s.p_ned[2] == pytest.approx(-130.0 + (132.0**2 + 26.0**2) / (2 * 6.4e6), abs=1e-9)
    assert s.cov[2, 2] == pytest.approx(9.0 / 5.0)


def test_an_estimator_starts_itself_from_fixes_and_an_imu_at_rest():
    """Both backends: level IMU samples, then fixes 1 s apart on a 10 m/s northward line: after
    the third fix spanning 4 s … the filter starts, heading north, at the fixes' position."""
    from navfuse.estimators import create
    from navfuse.estimators.base import EstimatorConfig
    from navfuse.records import Fix, FixProvenance, ImuSample

    for backend in ("eskf", "gtsam"):
        est = create(ORIGIN, EstimatorConfig(backend=backend, earth_rotation=False))
        statuses = []
        for k in range(0, 401):
            t = k / 100.0
            est.feed_imu(ImuSample(t, np.array([0.0, 0.0, -9.8189]), np.zeros(3)))
            if k % 100 == 0:
                lat, lon, _ = ORIGIN.to_geodetic(np.array([10.0 * t, 0.0, 0.0]))
                statuses.append(est.feed_fix(Fix(t, t, float(lat), float(lon), np.eye(2) * 4.0, 1.0, FixProvenance("test"))))
        assert [s.reason for s in statuses] == ["buffered_for_self_init"] * 4 + ["self_init"], backend
        assert est.initialized and est.events[-1].kind == "self_init"
        e = est.estimate()
        assert e.p_ned[:2] == pytest.approx([40.0, 0.0], abs=0.5)
        assert e.v_ned[:2] == pytest.approx([10.0, 0.0], abs=0.2)


# ---------------------------------------------------------------------------------------------
# The filters themselves: a level, stationary IMU (gravity at 60.17° N, 9.8189 m/s²), no Earth rate.

F_REST = np.array([0.0, 0.0, -9.8189])


def _started(backend, p_ned=(0.0, 0.0, -100.0), var=(1.0, 1.0, 100.0), **cfg):
    from navfuse.estimators import create
    from navfuse.estimators.base import EstimatorConfig

    est = create(ORIGIN, EstimatorConfig(backend=backend, earth_rotation=False, **cfg))
    P = np.diag([*var, 0.01, 0.01, 0.01, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-10, 1e-10, 1e-10])
    est.initialize(0.0, np.array(p_ned, float), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), P)
    return est


def _fix(t, north=0.0, east=0.0, **kw):
    from navfuse.records import Fix, FixProvenance

    lat, lon, _ = ORIGIN.to_geodetic(np.array([north, east, 0.0]))
    cov = kw.pop("cov", np.eye(2))
    return Fix(t, t, float(lat), float(lon), cov, kw.pop("confidence", 1.0), FixProvenance("test"), **kw)


def _fly(est, t0, t1):
    from navfuse.records import ImuSample

    for k in range(int(round(t0 * 100)) + 1, int(round(t1 * 100)) + 1):
        est.feed_imu(ImuSample(k / 100.0, F_REST, np.zeros(3)))


def test_a_freshly_started_filter_reports_no_body_rate():
    est = _started("eskf")
    assert est.estimate().omega_b.tolist() == [0.0, 0.0, 0.0]


def test_a_fix_altitude_corrects_the_height_by_the_scalar_kalman_gain():
    """Height prior 120 m (d = −100 m over an origin 20 m high) with σ² 100 m², a fix over the
    origin reading 130 m with σ² 1 m²: the height moves by 10·100/101 = 9.90 m (its gradient
    at the origin is (0, 0, −1)); the variance becomes 100·1/101 = 0.990 m²."""
    est = _started("eskf")
    _fly(est, 0.0, 0.01)
    status = est.feed_fix(_fix(0.01, alt_m=130.0, alt_var_m2=1.0))
    assert status.fused and len(status.innovation) == 3
    assert status.innovation[2] == pytest.approx(10.0, abs=1e-3)
    e = est.estimate()
    assert -e.p_ned[2] + 20.0 == pytest.approx(120.0 + 10.0 * 100.0 / 101.0, abs=2e-3)
    assert e.cov[2, 2] == pytest.approx(100.0 / 101.0, rel=2e-3)


@pytest.mark.parametrize("backend", ["eskf", "gtsam"])
def test_a_run_of_agreeing_rejected_fixes_200_m_east_resets_the_position_east(backend):
    """Fixes 200 m east of a filter sure of its position to 1 m, every second: each is refused by
    the gate; the fifth (4 s of agreeing rejections, the ResetConfig defaults) resets the position
    200 m east — north and down untouched — and counts one reset."""
    est = _started(backend)
    reasons = []
    for t in range(1, 6):
        _fly(est, t - 1.0, float(t))
        reasons.append(est.feed_fix(_fix(float(t), 0.0, 200.0)).reason)
    _fly(est, 5.0, 5.5)
    assert reasons == ["gate"] * 4 + ["reset_to_fixes"]
    assert est.aid_log[-1].reason == "reset_to_fixes"
    assert est.reset_counter == 1
    assert [e.kind for e in est.events].count("reset_to_fixes") == 1
    e = est.estimate()
    assert e.p_ned == pytest.approx([0.0, 200.0, -100.0], abs=1.0)
    assert e.reset_counter == 1


@pytest.mark.parametrize("backend", ["eskf", "gtsam"])
def test_a_fix_heading_is_fused_at_its_confidence_inflation_and_a_bad_one_is_counted(backend):
    """Yaw 0.1 rad, σ 0.05 rad, confidence 0.5: fused with σ²/0.5 = 5e-3 rad² (R = σ²·min(1/c, 25)).
    A fix heading with a non-finite σ is refused as bad input and counted, the position still fused."""
    from navfuse.aiding.heading import FIX_HEADING_SOURCE

    est = _started(backend)
    _fly(est, 0.0, 0.2)
    est.feed_fix(_fix(0.2, confidence=0.5, yaw_rad=0.1, yaw_sigma_rad=0.05))
    heading = [s for s in est.aid_log if s.source == FIX_HEADING_SOURCE]
    assert len(heading) == 1 and heading[0].fused
    assert heading[0].observation_variance[0] == pytest.approx(0.05**2 / 0.5, rel=1e-9)
    _fly(est, 0.2, 0.4)
    position = est.feed_fix(_fix(0.4, yaw_rad=0.1, yaw_sigma_rad=float("nan")))
    heading = [s for s in est.aid_log if s.source == FIX_HEADING_SOURCE]
    assert position.fused
    assert len(heading) == 2 and not heading[1].fused and heading[1].reason == "bad_input:heading_bad_sigma"
    assert est.counters["heading_bad_sigma"] == 1


def test_initialising_from_given_fixes_skips_those_beyond_the_map_and_says_how_it_levelled():
    """Fixes at 10 m/s north from t = 0 to 4 s, and one 5 km east (beyond max_fix_distance_m
    2 km): the far one is not used (four fixes), the filter levels from the buffered IMU."""
    from navfuse.estimators import create
    from navfuse.estimators.base import EstimatorConfig

    est = create(ORIGIN, EstimatorConfig(backend="eskf", earth_rotation=False, max_fix_distance_m=2000.0))
    _fly(est, 0.0, 4.0)
    fixes = [_fix(float(t), 10.0 * t, 0.0, cov=np.eye(2) * 4.0) for t in (0, 1, 3, 4)] + [_fix(2.0, 20.0, 5000.0)]
    assert est.initialize_from_fixes(fixes)
    assert est.events[-1].detail == "from 4 fixes, levelled from the IMU"
    e = est.estimate()
    assert e.p_ned[:2] == pytest.approx([40.0, 0.0], abs=0.2)


@pytest.mark.parametrize("axis", ["roll", "pitch"])
def test_a_constant_roll_or_pitch_rate_leaves_a_stationary_filter_at_rest(axis):
    """The IMU of a body rolling at 1 rad/s about its nose without moving reads ω = (1, 0, 0) and
    f_b(t) = −R_nb(t)ᵀ(0, 0, g) = (0, −g sin t, −g cos t); pitching, ω = (0, 1, 0) and
    f_b = (g sin t, 0, −g cos t). Over 1 s at 100 Hz the strapdown (the specific force rotated to
    mid-interval) keeps the velocity below 1 cm/s and the angle at 1 rad."""
    from navfuse.records import ImuSample
    from sim.camera.model import quat_to_rot

    est = _started("eskf", var=(1.0, 1.0, 1.0))
    g = 9.8189
    for k in range(1, 101):
        t = k / 100.0
        tm = t - 0.005  # the sample describes the interval (t − dt, t]: its mid-interval attitude
        if axis == "roll":
            f, w = [0.0, -g * math.sin(tm), -g * math.cos(tm)], [1.0, 0.0, 0.0]
        else:
            f, w = [g * math.sin(tm), 0.0, -g * math.cos(tm)], [0.0, 1.0, 0.0]
        est.feed_imu(ImuSample(t, np.array(f), np.array(w)))
    e = est.estimate()
    assert np.linalg.norm(e.v_ned) < 0.01
    R = quat_to_rot(e.q_nb)
    angle = math.atan2(R[2, 1], R[2, 2]) if axis == "roll" else -math.asin(R[2, 0])
    assert angle == pytest.approx(1.0, abs=1e-9)


def test_the_factor_graph_covariance_between_keyframes_is_symmetric_and_grows_with_white_acceleration():
    """0.05 s after the start (half a 10 Hz keyframe interval) the factor graph reports the
    covariance of its pending preintegration: symmetric, and on the velocity diagonal the white
    acceleration's σ_a²·t (σ_a 0.1 m/s²/√Hz: 5e-4 m²/s²) over the started 0.01 m²/s²."""
    from navfuse.estimators.base import ImuNoise

    noise = ImuNoise(accel_noise=0.1, gyro_noise=1e-9, gyro_bias_rw=1e-12, accel_bias_rw=1e-12)
    est = _started("gtsam", imu=noise)
    _fly(est, 0.0, 0.05)
    P = est.estimate().cov
    assert np.max(np.abs(P - P.T)) <= 1e-12 * np.max(np.abs(P))
    assert np.diag(P)[3:6] == pytest.approx([0.01 + 0.01 * 0.05] * 3, rel=2e-3)


def test_the_analytic_flight_carries_aid_streams_at_the_aid_rate():
    """10 s at 200 Hz (t = 0 … 10 s, both ends: 2001 samples) with aids at 10 Hz: every 20th IMU
    time, 101 samples each, from t = 0 to 10 s."""
    from navfuse.estimators.factor_graph_analytic import analytic_flight

    log = analytic_flight(10.0)
    for stream in (log.baro, log.heading, log.odometry, log.airspeed):
        assert len(stream) == 101 and len(log.imu) == 2001
        assert stream["t"][:3] == pytest.approx(log.imu["t"][[0, 20, 40]])


def test_three_baro_samples_on_one_keyframe_weigh_as_one_of_a_third_the_variance():
    """Least squares: three independent readings of σ 1 m of the same height carry the information
    of one reading of σ 1/√3 m. The factor graph fed three baro samples per keyframe (at the
    keyframe time and ±20 ms) and one fed a single sample of σ 1/√3 m at the keyframe end with
    the same height and the same down variance (to 1e-6)."""
    def run(triple):
        est = _started("gtsam", var=(1.0, 1.0, 100.0))
        t = 0.0
        for k in range(1, 11):
            tk = k / 10.0
            _fly(est, t, tk + 0.03)
            t = tk + 0.03
            if triple:
                for dt in (-0.02, 0.0, 0.02):
                    assert est.feed_baro(tk + dt, 125.0, 1.0).reason in ("", "queued"), k
            else:
                est.feed_baro(tk, 125.0, 1.0 / math.sqrt(3.0))
        _fly(est, t, 1.5)
        assert est.counters.get("imu_time_backwards", 0) == 0
        return est.estimate()

    a, b = run(True), run(False)
    assert a.p_ned[2] == pytest.approx(b.p_ned[2], abs=1e-6)
    assert a.cov[2, 2] == pytest.approx(b.cov[2, 2], rel=1e-6)


# ---------------------------------------------------------------------------------------------
# Survivors of a fresh sample (``--sample 70 --sample-seed 3``).


def test_a_baro_offset_is_learnt_as_the_baro_bias_and_the_next_reading_agrees():
    """Height known to 1 cm (σ² 1e-4 m²), baro bias σ0 5 m, a baro reading 5 m high with σ 0.5 m:
    the scalar gain on the bias is 25/(25 + 1e-4 + 0.25) = 0.990, so the bias becomes 4.95 m and the
    next identical reading's innovation is 5 − 4.95 = 0.05 m (not 10 m)."""
    est = _started("eskf", var=(1.0, 1.0, 1e-4))
    _fly(est, 0.0, 0.1)
    first = est.feed_baro(0.1, 125.0, 0.5)  # the state says 120 m
    assert first.fused and first.innovation[0] == pytest.approx(5.0, abs=1e-3)
    _fly(est, 0.1, 0.2)
    second = est.feed_baro(0.2, 125.0, 0.5)
    assert second.innovation[0] == pytest.approx(5.0 * (1.0 - 25.0 / 25.2501), abs=0.01)


def test_the_factor_graph_gates_a_baro_reading_with_its_bias_uncertainty():
    """The same 15 m baro offset over a height known to 1 cm: with the baro bias σ0 5 m the innovation
    variance is 1e-4 + 1 + 25 m², NIS 225/26 = 8.7 below χ²₁(0.999) = 10.8: fused (without the bias
    variance it would be 225 and refused)."""
    est = _started("gtsam", var=(1.0, 1.0, 1e-4))
    _fly(est, 0.0, 0.1)
    status = est.feed_baro(0.1, 135.0, 1.0)
    assert status.reason != "gate"
    assert status.test_ratio == pytest.approx(225.0 / 26.0 / 10.828, rel=2e-3)


@pytest.mark.parametrize("backend", ["eskf", "gtsam"])
def test_a_heading_more_precise_than_the_floor_is_fused_at_the_floor(backend):
    """σ 0.001 rad reported, floor heading_sigma_floor_rad 0.005 rad: fused with 2.5e-5 rad²."""
    est = _started(backend)
    _fly(est, 0.0, 0.1)
    status = est.feed_heading(0.1, 0.0, 0.001)
    assert status.observation_variance[0] == pytest.approx(0.005**2, rel=1e-9)


def test_the_factor_graph_logs_what_it_refuses_before_initialisation_and_outside_its_window():
    from navfuse.estimators import create
    from navfuse.estimators.base import EstimatorConfig

    est = create(ORIGIN, EstimatorConfig(backend="gtsam", earth_rotation=False))
    early = est.feed_baro(0.0, 120.0, 1.0)
    assert early.reason == "not_initialized" and early.observation.tolist() == [120.0]
    assert est.aid_log[-1] is early
    est = _started("gtsam", delay_window_s=10.0)
    _fly(est, 0.0, 8.0)
    old = est.feed_baro(1.0, 120.0, 1.0)  # not stale (10 s window) but before the 5 s smoother lag
    assert old.reason == "outside_window" and old.observation.tolist() == [120.0]
    assert est.aid_log[-1] is old


def test_a_delayed_fix_after_a_reset_replays_through_the_reset():
    """After the reset of the 200 m east run (at t = 5 s), a fix valid at 4.9 s arriving at 5.5 s
    (inside the 1.5 s delay window), itself 200 m east: the ESKF replays from 4.9 s, the reset
    included — the position stays 200 m east, and a second late fix replays as well."""
    est = _started("eskf")
    for t in range(1, 6):
        _fly(est, t - 1.0, float(t))
        est.feed_fix(_fix(float(t), 0.0, 200.0))
    _fly(est, 5.0, 5.5)
    late = est.feed_fix(_fix(4.9, 0.0, 200.0))
    assert late is not None
    _fly(est, 5.5, 5.7)
    est.feed_fix(_fix(5.2, 0.0, 200.0))
    e = est.estimate()
    assert e.p_ned == pytest.approx([0.0, 200.0, -100.0], abs=1.0)
    assert est.reset_counter == 1


@pytest.mark.parametrize("backend", ["eskf", "gtsam"])
def test_a_diverged_filter_recovers_at_the_fixes_when_they_agree(backend):
    """A filter whose horizontal σ (45 m each axis) exceeds its 44 m divergence bound: diverged.
    Fixes 300 m north, 1 s apart, agree: after 4 s of them (≥ 3 fixes) it recovers there —
    position (300, 0) m."""
    est = _started(backend, var=(45.0**2, 45.0**2, 1.0), max_position_sigma_m=44.0)
    _fly(est, 0.0, 0.2)
    assert [e.kind for e in est.events].count("divergence") == 1
    reasons = []
    for t in range(1, 6):
        _fly(est, t - 1.0 + (0.2 if t == 1 else 0.0), float(t))
        reasons.append(est.feed_fix(_fix(float(t), 300.0, 0.0)).reason)
    assert reasons[-1] == "recovery"
    assert [e.kind for e in est.events].count("recovery") == 1
    e = est.estimate()
    assert e.p_ned[:2] == pytest.approx([300.0, 0.0], abs=1.0)


def test_datasheet_figures_convert_to_si_densities():
    """ARW 0.1 °/√h = 0.1·(π/180)/60 rad/√s; VRW 0.05 m/s/√h = 0.05/60 m/s/√s; rate random walk
    2 °/h/√h = 2·(π/180)/3600/60 rad/s/√s; an accelerometer bias random walk given in m/s³/√Hz as is."""
    from navfuse.estimators.imu_noise import datasheet_densities

    d = datasheet_densities(gyro_arw_deg_sqrt_h=0.1, accel_vrw_mps_sqrt_h=0.05, gyro_rate_random_walk_deg_h_sqrt_h=2.0,
                            accel_bias_rw_mps3_sqrt_hz=2e-4)
    assert d["gyro_noise"] == pytest.approx(0.1 * math.pi / 180.0 / 60.0, rel=1e-12)
    assert d["accel_noise"] == pytest.approx(0.05 / 60.0, rel=1e-12)
    assert d["gyro_bias_rw"] == pytest.approx(2.0 * math.pi / 180.0 / 3600.0 / 60.0, rel=1e-12)
    assert d["accel_bias_rw"] == pytest.approx(2e-4, rel=1e-12)


def test_an_aid_older_than_the_delay_window_is_logged_stale_with_its_observation():
    est = _started("eskf")
    _fly(est, 0.0, 3.0)
    status = est.feed_baro(1.0, 121.0, 1.0)  # 2 s old, the window is 1.5 s
    assert status.reason == "stale" and status.observation.tolist() == [121.0] and not status.fused
    assert est.aid_log[-1] is status


def test_a_yaw_gyro_bias_learnt_from_heading_does_not_tilt_the_filter():
    """A level IMU at rest whose z gyro reads a 0.01 rad/s bias, heading fixed at 0 (σ 0.01 rad,
    10 Hz), fixes at the start point (1 Hz): the filter learns b_g,z ≈ 0.01 rad/s and the body
    stays level — a z bias subtracted from the y rate would pitch it by ~0.01 rad/s."""
    from navfuse.estimators.base import ImuNoise
    from navfuse.records import ImuSample
    from sim.camera.model import quat_to_rot

    est = _started("eskf", imu=ImuNoise(gyro_bias_sigma0=0.02))
    P = np.diag([1.0, 1.0, 1.0, 0.01, 0.01, 0.01, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 4e-4, 4e-4, 4e-4])
    est.initialize(0.0, np.array([0.0, 0.0, -100.0]), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), P)
    for k in range(1, 3001):
        t = k / 100.0
        est.feed_imu(ImuSample(t, F_REST, np.array([0.0, 0.0, 0.01])))
        if k % 10 == 0:
            est.feed_heading(t, 0.0, 0.01)
        if k % 100 == 0:
            est.feed_fix(_fix(t))
    e = est.estimate()
    assert e.b_g[2] == pytest.approx(0.01, abs=1e-3)
    R = quat_to_rot(e.q_nb)
    assert abs(math.asin(R[2, 0])) < 2e-3 and abs(math.atan2(R[2, 1], R[2, 2])) < 2e-3


# ---------------------------------------------------------------------------------------------
# Survivors of the next fresh sample (``--sample 70 --sample-seed 4``).


def test_an_imu_gap_is_counted_and_the_estimate_has_three_gyro_biases():
    from navfuse.estimators.eskf import MAX_IMU_DT
    from navfuse.records import ImuSample

    est = _started("eskf")
    _fly(est, 0.0, 0.1)
    est.feed_imu(ImuSample(0.1 + 2.0 * MAX_IMU_DT, F_REST, np.zeros(3)))
    assert est.counters["imu_gap"] == 1
    e = est.estimate()
    assert e.b_g.shape == (3,) and e.b_a.shape == (3,)


@pytest.mark.parametrize("backend", ["eskf", "gtsam"])
def test_a_reset_to_drifting_fixes_adds_their_drift_to_the_velocity(backend):
    """The filter believes 2 m/s east and is sure of it; the fixes say the drone is 200 m east and
    moving 20 m/s faster (innovations y(t) = 200 + 20·t m: an offset leaves ±40 m residuals, far
    beyond the 5 m consistency): the reset adds the 20 m/s, giving 22 m/s east, and puts the
    position on the fixes' line at the reset time."""
    from navfuse.estimators import create
    from navfuse.estimators.base import EstimatorConfig
    from navfuse.records import ImuSample

    est = create(ORIGIN, EstimatorConfig(backend=backend, earth_rotation=False))
    P = np.diag([1.0, 1.0, 1.0, 1e-4, 1e-4, 1e-4, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-10, 1e-10, 1e-10])
    est.initialize(0.0, np.array([0.0, 0.0, -100.0]), np.array([0.0, 2.0, 0.0]), np.array([1.0, 0.0, 0.0, 0.0]), P)
    reasons = []
    for t in range(1, 6):
        for k in range((t - 1) * 100 + 1, t * 100 + 1):
            est.feed_imu(ImuSample(k / 100.0, F_REST, np.zeros(3)))
        reasons.append(est.feed_fix(_fix(float(t), 0.0, 2.0 * t + 200.0 + 20.0 * t)).reason)
    assert reasons[-1] == "reset_to_fixes"
    e = est.estimate()
    assert e.v_ned[1] == pytest.approx(22.0, abs=0.2)
    assert e.p_ned[1] == pytest.approx(2.0 * 5 + 200.0 + 20.0 * 5, abs=1.0)


def test_the_factor_graph_logs_the_kind_of_a_stale_or_early_aid_and_reports_its_body_rate():
    from navfuse.estimators import create
    from navfuse.estimators.base import EstimatorConfig
    from navfuse.records import ImuSample

    est = create(ORIGIN, EstimatorConfig(backend="gtsam", earth_rotation=False))
    early = est.feed_odometry(0.0, [10.0, 0.0, 0.0], [0.1] * 3)
    assert early.reason == "not_initialized" and early.source == "odometry" and early.observation.tolist() == [10.0, 0.0, 0.0]
    est = _started("gtsam")
    for k in range(1, 301):
        est.feed_imu(ImuSample(k / 100.0, F_REST, np.array([0.0, 0.0, 0.02])))
    stale = est.feed_baro(1.0, 120.0, 1.0)
    assert stale.reason == "stale" and stale.source == "baro"
    assert est.estimate().omega_b == pytest.approx([0.0, 0.0, 0.02], abs=1e-9)


def test_an_allan_fit_takes_a_log_of_exactly_100_samples():
    """The documented minimum is 100 samples: 100 are fitted, 99 refused."""
    from navfuse.estimators.imu_noise import fit_allan

    y = np.random.default_rng(0).normal(0.0, 0.01, 100)
    out = fit_allan(y, 0.01)
    assert np.all(np.isfinite(out["N"])) and out["N"][0] > 0
    assert len(out["taus"]) == len(out["adev"]) > 0
    with pytest.raises(ValueError, match="≥ 100"):
        fit_allan(y[:99], 0.01)


# ---------------------------------------------------------------------------------------------
# Survivors of the sample after that (``--sample 70 --sample-seed 5``).


@pytest.mark.parametrize("angle_axis", [(math.pi, (1.0, 0.0, 0.0)), (math.pi, (0.0, 1.0, 0.0)), (math.pi, (0.0, 0.0, 1.0)),
                                        (2.5, (1.0, 2.0, -2.0)), (0.3, (0.0, 0.6, 0.8))])
def test_rotation_to_quaternion_of_half_turns_and_large_angles(angle_axis):
    """q = (cos θ/2, sin θ/2·n) for a rotation θ about the unit axis n (Rodrigues' matrix built here),
    w ≥ 0: half turns and 2.5 rad take the negative-trace branch."""
    from navfuse.estimators.eskf import rot_to_quat

    theta, axis = angle_axis
    n = np.asarray(axis) / np.linalg.norm(axis)
    K = np.array([[0.0, -n[2], n[1]], [n[2], 0.0, -n[0]], [-n[1], n[0], 0.0]])
    R = np.eye(3) + math.sin(theta) * K + (1.0 - math.cos(theta)) * K @ K
    q = rot_to_quat(R)
    want = np.r_[math.cos(theta / 2), math.sin(theta / 2) * n]
    assert q == pytest.approx(want, abs=1e-9)


@pytest.mark.parametrize("backend", ["eskf", "gtsam"])
def test_a_baro_reading_between_the_fix_and_the_aid_gate_is_fused(backend):
    """Aids are gated at χ²(0.999), fixes at χ²(0.99) (the defaults). A baro 15 m off a height known
    to 1 cm, σ 1 m, baro bias σ0 5 m: NIS 225/26 = 8.65, between χ²₁(0.99) = 6.63 and χ²₁(0.999) = 10.83:
    fused (the bias takes it), not refused at the fix gate."""
    est = _started(backend, var=(1.0, 1.0, 1e-4))
    _fly(est, 0.0, 0.1)
    status = est.feed_baro(0.1, 135.0, 1.0)
    assert status.test_ratio == pytest.approx(225.0 / 26.0 / 10.828, rel=2e-3)
    assert status.reason != "gate"


def test_the_eskf_names_its_refusals_of_early_fixes_and_its_odometry():
    est = _started("eskf")
    _fly(est, 0.0, 0.5)
    ahead = est.feed_fix(_fix(2.0))  # valid 1.5 s after the latest IMU sample
    assert ahead.reason == "ahead_of_imu" and not ahead.fused
    odo = est.feed_odometry(0.5, [0.0, 0.0, 0.0], [0.1] * 3)
    assert odo.source == "odometry"
    _fly(est, 0.5, 3.0)
    stale = est.feed_odometry(1.0, [0.0, 0.0, 0.0], [0.1] * 3)
    assert stale.source == "odometry" and stale.reason == "stale" and est.counters["odometry_stale"] == 1


def test_initialising_from_given_fixes_takes_their_altitude():
    """Fixes at 150 m geodetic height (σ² 9 m²) over an origin 20 m high: the filter starts 130 m up."""
    from navfuse.estimators import create
    from navfuse.estimators.base import EstimatorConfig

    est = create(ORIGIN, EstimatorConfig(backend="eskf", earth_rotation=False))
    _fly(est, 0.0, 4.0)
    fixes = [_fix(float(t), 10.0 * t, 0.0, cov=np.eye(2) * 4.0, alt_m=150.0, alt_var_m2=9.0) for t in range(5)]
    assert est.initialize_from_fixes(fixes)
    assert -est.estimate().p_ned[2] == pytest.approx(130.0, abs=0.5)


def test_a_delayed_fix_after_a_divergence_recovery_replays_through_the_recovery():
    """The recovery 300 m north (as above), then a fix valid 0.2 s before it arrives late: the
    replay passes the recovery again and the position stays 300 m north."""
    est = _started("eskf", var=(45.0**2, 45.0**2, 1.0), max_position_sigma_m=44.0)
    _fly(est, 0.0, 1.0)
    for t in range(1, 6):
        if t > 1:
            _fly(est, t - 1.0, float(t))
        est.feed_fix(_fix(float(t), 300.0, 0.0))
    _fly(est, 5.0, 5.5)
    est.feed_fix(_fix(4.8, 300.0, 0.0))
    assert est.estimate().p_ned[:2] == pytest.approx([300.0, 0.0], abs=1.0)


# ---------------------------------------------------------------------------------------------
# Survivors of the last sample (``--sample 70 --sample-seed 6``).


def test_a_fix_confidence_inflates_its_covariance_by_its_inverse_up_to_the_cap():
    """R = cov·min(1/c, 25): c = 0.5 → 2, c = 0.04 → 25, c = 0.02 → 25 (capped, not 50), c = 1 → 1."""
    from navfuse.estimators.base import fix_covariance_from_confidence

    for c, k in ((1.0, 1.0), (0.5, 2.0), (0.04, 25.0), (0.02, 25.0), (0.0, 25.0)):
        assert fix_covariance_from_confidence(np.eye(2) * 3.0, c, 25.0) == pytest.approx(np.eye(2) * 3.0 * k, rel=1e-12), c


@pytest.mark.parametrize("backend", ["eskf", "gtsam"])
def test_a_heading_is_gated_with_its_bias_uncertainty(backend):
    """Yaw known to 1 mrad, a heading 0.2 rad off with σ 0.05 rad, heading bias σ0 0.05 rad: NIS
    0.04/(1e-6 + 0.0025 + 0.0025) = 8.0 below χ²₁(0.999) = 10.83: fused (without the bias variance,
    16: refused)."""
    est = _started(backend)
    _fly(est, 0.0, 0.1)
    status = est.feed_heading(0.1, 0.2, 0.05)
    assert status.test_ratio == pytest.approx(0.04 / (1e-6 + 0.0025 + 0.0025) / 10.828, rel=5e-3)
    assert status.reason != "gate"
