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
