"""Aiding measurement models: Jacobians against finite differences, input checks, the gate."""

from __future__ import annotations

import math

import numpy as np

from navfuse.aiding.altitude import LocalVertical
from navfuse.aiding.baro import baro_measurement
from navfuse.aiding.fix import check_fix, fix_measurement, fix_position_ne, is_valid_covariance
from navfuse.aiding.gate import Measurement, gate_measurement
from navfuse.aiding.heading import heading_measurement, wrap_angle, yaw_of
from navfuse.aiding.odometry import odometry_measurement, skew
from navfuse.estimators.eskf import quat_to_rot, rot_to_quat
from navfuse.records import Fix, FixProvenance, GeoOrigin

ORIGIN = GeoOrigin(60.17, 24.94, 20.0)


def _rotation(roll, pitch, yaw):
    cr, sr, cp, sp, cy, sy = map(lambda f: f, (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                                               math.cos(yaw), math.sin(yaw)))
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return Rz @ Ry @ Rx


def _perturb(R, dtheta):
    """(I + [δθ]×)R to first order, exactly as a rotation: Exp(δθ) R."""
    a = np.linalg.norm(dtheta)
    K = skew(dtheta / a)
    return (np.eye(3) + math.sin(a) * K + (1 - math.cos(a)) * K @ K) @ R


def test_heading_jacobian_matches_finite_differences_when_banked_and_pitched():
    R = _rotation(0.4, -0.2, 2.0)
    H = heading_measurement(0.0, 0.0, 0.01, R).H[0, 6:9]
    eps = 1e-6
    numeric = [(yaw_of(_perturb(R, eps * e)) - yaw_of(R)) / eps for e in np.eye(3)]
    assert np.allclose(H, numeric, atol=1e-5)


def test_odometry_jacobians_match_finite_differences():
    R = _rotation(0.3, 0.1, -1.0)
    v = np.array([30.0, -5.0, 1.0])
    m = odometry_measurement(0.0, np.zeros(3), np.ones(3), R, v)
    eps = 1e-6
    num_theta = np.column_stack([(_perturb(R, eps * e).T @ v - R.T @ v) / eps for e in np.eye(3)])
    assert np.allclose(m.H[:, 6:9], num_theta, atol=1e-4)
    assert np.allclose(m.H[:, 3:6], R.T)


def test_heading_innovation_wraps_across_pi():
    R = _rotation(0.0, 0.0, math.radians(179.0))
    m = heading_measurement(0.0, math.radians(-179.0), 0.01, R)
    assert math.degrees(m.y[0]) == pytest_approx(2.0)
    assert wrap_angle(3 * math.pi) == pytest_approx(math.pi)


def pytest_approx(x):
    import pytest

    return pytest.approx(x, abs=1e-9)


def test_quaternion_round_trip():
    R = _rotation(0.7, -0.3, 2.9)
    assert np.allclose(quat_to_rot(rot_to_quat(R)), R, atol=1e-12)


def _fix(lat=60.171, lon=24.941, cov=np.eye(2) * 25.0, conf=0.8):
    return Fix(10.0, 10.3, lat, lon, cov, conf, FixProvenance("test"))


def test_check_fix_names_each_bad_input():
    assert check_fix(_fix(), ORIGIN, 1e5) is None
    assert check_fix(_fix(cov=np.array([[25.0, 0.0], [0.0, -1.0]])), ORIGIN, 1e5) == "fix_bad_covariance"
    assert check_fix(_fix(cov=np.array([[25.0, 1.0], [0.0, 25.0]])), ORIGIN, 1e5) == "fix_bad_covariance"
    assert check_fix(_fix(lat=float("nan")), ORIGIN, 1e5) == "fix_nonfinite"
    assert check_fix(_fix(lat=61.17), ORIGIN, 1e5) == "fix_outside_map"  # ≈ 111 km north
    assert check_fix(_fix(conf=1.5), ORIGIN, 1e5) == "fix_bad_confidence"
    assert not is_valid_covariance(np.eye(3), 2)


def test_fix_position_ne_is_metres_from_the_origin():
    lat, lon, _ = ORIGIN.to_geodetic(np.array([120.0, -40.0, 0.0]))
    ne = fix_position_ne(_fix(lat=float(lat), lon=float(lon)), ORIGIN)
    assert np.allclose(ne, [120.0, -40.0], atol=1e-6)


def test_gate_ratio_is_one_at_the_chi2_quantile():
    # 2-dof χ² 99 % quantile = 9.2103; y = (3, 0) with S = I·(9/9.2103) → NIS = 9.2103
    H = np.zeros((2, 15))
    H[0, 0] = H[1, 1] = 1.0
    s = 9.0 / 9.21034
    m = Measurement("fix", 0.0, np.array([3.0, 0.0]), np.eye(2) * s, np.zeros(2), H)
    ratio, S, _ = gate_measurement(m, np.zeros((15, 15)), 0.99)
    assert abs(ratio - 1.0) < 1e-4
    assert np.allclose(S, np.eye(2) * s)


def test_chi2_threshold_equals_scipy_stats_to_the_bit_and_the_published_quantiles():
    from scipy.stats import chi2

    from navfuse.estimators.base import chi2_threshold

    probabilities = [1e-9, 1e-4, 0.01, 0.05, 0.1, 0.25, 0.5, 0.682689492137086, 0.75, 0.9, 0.95, 0.975, 0.99, 0.995,
                     0.999, 0.9999, 1 - 1e-9, 0.0, 1.0]
    for dof in range(1, 7):
        for p in probabilities:
            got, want = chi2_threshold(dof, p), float(chi2.ppf(p, dof))
            assert got == want and type(got) is float, (dof, p, got, want)
    # published χ² table (Abramowitz & Stegun 26.8): the 95 % / 99 % / 99.9 % quantiles, 4 decimals
    table = {(1, 0.95): 3.8415, (2, 0.99): 9.2103, (3, 0.99): 11.3449, (4, 0.95): 9.4877, (6, 0.999): 22.4577}
    for (dof, p), q in table.items():
        assert abs(chi2_threshold(dof, p) - q) < 5e-5
    for p in (0.5, 0.9, 0.99, 0.999):  # 2 dof: the exponential distribution, quantile −2·ln(1 − p)
        assert abs(chi2_threshold(2, p) + 2.0 * math.log1p(-p)) < 1e-12 * chi2_threshold(2, p)
    from navfuse.aiding.consistency import _chi2_median

    for dof in range(1, 7):  # the NIS monitor's χ² median
        assert _chi2_median(dof) == float(chi2.median(dof))
    for dof, p in ((0, 0.5), (2, 1.5), (2, -0.1)):  # outside the domain: NaN, as scipy.stats gives
        assert math.isnan(chi2_threshold(dof, p)) and math.isnan(float(chi2.ppf(p, dof)))


def test_fix_covariance_is_divided_by_confidence_and_capped_at_the_inflation():
    from navfuse.estimators.base import fix_covariance_from_confidence

    cov = np.diag([25.0, 16.0])
    assert np.allclose(fix_covariance_from_confidence(cov, 1.0, 25.0), cov)
    assert np.allclose(fix_covariance_from_confidence(cov, 0.5, 25.0), cov * 2.0)
    assert np.allclose(fix_covariance_from_confidence(cov, 0.4, 25.0), cov * 2.5)
    assert np.allclose(fix_covariance_from_confidence(cov, 0.01, 25.0), cov * 25.0)
    assert np.allclose(fix_covariance_from_confidence(cov, 0.0, 25.0), cov * 25.0)


def test_geodetic_height_of_ned_points_matches_pymap3d_within_2_cm_up_to_10_km():
    """Baro and GNSS report height above the ellipsoid; the tangent plane rises 0.7 m above
    it 3 km from the origin and 7.8 m at 10 km, which ``h0 − p_d`` misses."""
    vertical = LocalVertical.of(ORIGIN)
    worst = 0.0
    for r_m in (500.0, 3000.0, 10_000.0):
        for bearing in np.radians([0.0, 45.0, 90.0, 200.0, 300.0]):
            p = np.array([r_m * math.cos(bearing), r_m * math.sin(bearing), -200.0])
            _, _, h = ORIGIN.to_geodetic(p)
            worst = max(worst, abs(vertical.height(p) - float(h)))
    assert worst < 0.02
    flat_error_at_3km = vertical.height([3000.0, 0.0, -200.0]) - (ORIGIN.h_m + 200.0)
    assert 0.65 < flat_error_at_3km < 0.75


def test_baro_and_fix_altitude_jacobians_match_finite_differences():
    vertical = LocalVertical(20.0, 5.0e3)  # small radius: the curvature term matters
    p, v, dt = np.array([1200.0, -800.0, -200.0]), np.array([30.0, 10.0, -1.0]), 0.03
    models = {
        "baro": lambda p_, v_: baro_measurement(0.0, 200.0, 0.5, vertical, p_, v_, dt),
        "fix": lambda p_, v_: fix_measurement(0.0, np.zeros(2), np.eye(2), np.eye(2), p_, v_, dt, alt=(200.0, 9.0, vertical)),
    }
    for name, model in models.items():
        m0 = model(p, v)
        eps = 1e-5
        for k in range(3):
            d = np.zeros(3)
            d[k] = eps
            assert np.allclose((model(p + d, v).h - m0.h) / eps, m0.H[:, k], atol=1e-5), (name, "p", k)
            assert np.allclose((model(p, v + d).h - m0.h) / eps, m0.H[:, 3 + k], atol=1e-5), (name, "v", k)


def _rejected(t):
    from navfuse.records import AidStatus

    return AidStatus(t=t, source="fix", observation=np.zeros(2), observation_variance=np.ones(2), innovation=np.zeros(2),
                     innovation_variance=np.ones(2), test_ratio=5.0, fused=False, reason="gate")


def test_reset_rule_shifts_position_for_constant_innovations_and_velocity_for_drifting_ones():
    """Five rejected fixes over 4 s: a constant 120 m offset (± 3 m) resets the position only;
    innovations drifting at 20 m/s (which never agree as a constant) reset the velocity by the
    drift too, and the position by the line's value at the backend's time."""
    from navfuse.aiding.reset import FixResetRule
    from navfuse.estimators.base import ResetConfig

    rng = np.random.default_rng(4)
    times = [10.0, 11.0, 12.0, 13.0, 14.0]
    rule = FixResetRule(ResetConfig())
    resets = [rule.observe(_rejected(t), t, np.array([120.0, 0.0]) + rng.normal(0, 3.0, 2), np.eye(2) * 25.0) for t in times]
    assert all(r is None for r in resets[:-1]) and resets[-1] is not None
    assert np.allclose(resets[-1].shift_ne, [120.0, 0.0], atol=5.0)
    assert resets[-1].R_v_ne is None and np.allclose(resets[-1].position_shift_at(20.0), resets[-1].shift_ne)

    rule = FixResetRule(ResetConfig())
    drift = [rule.observe(_rejected(t), t, np.array([100.0 + 20.0 * (t - 14.0), -50.0]) + rng.normal(0, 3.0, 2), np.eye(2) * 25.0)
             for t in times]
    reset = drift[-1]
    assert reset is not None and reset.R_v_ne is not None
    assert np.allclose(reset.shift_v_ne, [20.0, 0.0], atol=3.0)
    assert np.allclose(reset.position_shift_at(15.0), [120.0, -50.0], atol=6.0)
    assert np.all(np.diag(reset.R_v_ne) > 0)

    rule = FixResetRule(ResetConfig())  # scattered innovations (outliers): no reset at all
    scattered = [rule.observe(_rejected(t), t, rng.uniform(-300, 300, 2), np.eye(2) * 25.0) for t in times]
    assert all(r is None for r in scattered)
