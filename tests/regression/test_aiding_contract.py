"""Aiding details against values written down by hand.

Found by mutation testing (``benchmarks/mutation.py --modules navfuse/aiding --sample 60``):
the sign of a height bias shift, a fix altitude with its variance, the ``fused`` flag of a
rejected input, a stabilised ground-point observation and the wrapped innovation of a fix
heading were pinned by no selected test.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from navfuse.records import GeoOrigin

ORIGIN = GeoOrigin(60.17, 24.94, 20.0)


def test_a_height_model_shifted_by_a_bias_reads_that_much_higher():
    """h = h0 − d + (n² + e²)/(2R): at (100, 0, −50) m with h0 20 m and R 6.4e6 m, 20 + 50 +
    10000/12.8e6 m; shifted by +3 m (a sensor reading 3 m high), 3 m more."""
    from navfuse.aiding.altitude import LocalVertical

    vertical = LocalVertical(20.0, 6.4e6)
    assert vertical.height([100.0, 0.0, -50.0]) == pytest.approx(70.0 + 10000.0 / 12.8e6, abs=1e-12)
    assert vertical.shifted(3.0).height([100.0, 0.0, -50.0]) == pytest.approx(73.0 + 10000.0 / 12.8e6, abs=1e-12)
    assert vertical.shifted(3.0).radius_m == 6.4e6


def test_a_fix_with_an_altitude_and_its_variance_is_usable_and_one_without_a_variance_is_not():
    from navfuse.aiding.fix import check_fix
    from navfuse.records import Fix, FixProvenance

    def fix(**alt):
        return Fix(1.0, 1.0, ORIGIN.lat_deg, ORIGIN.lon_deg, np.eye(2), 1.0, FixProvenance("test"), **alt)

    assert check_fix(fix(alt_m=120.0, alt_var_m2=4.0), ORIGIN, 1000.0) is None
    assert check_fix(fix(), ORIGIN, 1000.0) is None
    assert check_fix(fix(alt_m=120.0), ORIGIN, 1000.0) == "fix_bad_altitude"
    assert check_fix(fix(alt_m=120.0, alt_var_m2=0.0), ORIGIN, 1000.0) == "fix_bad_altitude"


def test_a_rejected_input_is_reported_not_fused():
    from navfuse.aiding.gate import rejected_input

    status = rejected_input(2.0, "fix", [1.0, 2.0], "bad_input:fix_nonfinite")
    assert status.fused is False and status.reason == "bad_input:fix_nonfinite"
    assert status.observation.tolist() == [1.0, 2.0] and np.isnan(status.innovation).all()


def test_a_stabilised_ground_point_observation_stays_stabilised_in_the_ned_frame():
    """The map point at the origin's own latitude/longitude, 20 m geodetic height, is NED (0, 0, 0)."""
    from navfuse.aiding.ground_point import geometry_of
    from navfuse.records import GroundPointObservation

    obs = GroundPointObservation(ORIGIN.lat_deg, ORIGIN.lon_deg, 20.0, np.eye(2), np.array([0.0, 0.0, 2.0]), np.eye(3),
                                 np.zeros(3), True)
    g = geometry_of(obs, ORIGIN)
    assert g.stabilized is True
    assert g.point_ned == pytest.approx([0.0, 0.0, 0.0], abs=1e-6)
    assert g.ray_c.tolist() == [0.0, 0.0, 1.0]


def test_a_fix_heading_across_the_antimeridian_of_yaw_has_the_short_innovation():
    """Fix heading +179°, estimate −179°: the innovation is −2°, not +358°; fused at σ²·inflation,
    gated at σ²."""
    from navfuse.aiding.heading import fix_heading_measurement
    from sim.camera.model import euler_to_rot

    sigma = math.radians(1.0)
    m = fix_heading_measurement(0.0, math.radians(179.0), sigma, 4.0, euler_to_rot(0.0, 0.0, math.radians(-179.0)))
    assert math.degrees(m.y[0]) == pytest.approx(-2.0, abs=1e-9)
    assert m.R[0, 0] == pytest.approx(4.0 * sigma**2) and m.R_gate[0, 0] == pytest.approx(sigma**2)


# ---------------------------------------------------------------------------------------------
# Survivors of a second sample (``--sample 70 --sample-seed 2``) and the rest of the first one.


def test_the_nis_monitor_waits_for_twenty_fixes_and_flags_beyond_three_times_or_below_a_fifth_of_the_chi2_median():
    """The documented defaults (window 20, factors 3 and 0.2). χ²₂ is exponential with mean 2, so its
    median is 2·ln 2 = 1.3863 and the median per degree of freedom ln 2 = 0.6931: 20 fixes of NIS
    2·ln 2·r give the ratio r."""
    from navfuse.aiding.consistency import NisMonitor

    def fed(r):
        m = NisMonitor()
        changes = [m.add(2.0 * math.log(2.0) * r, 2) for _ in range(20)]
        return m, changes

    m, changes = fed(1.0)
    assert changes[:19] == [None] * 19 and changes[19] == "consistent"
    assert m.ratio == pytest.approx(1.0, rel=1e-12)
    assert fed(3.05)[1][19] == "too_optimistic" and fed(2.95)[1][19] == "consistent"
    assert fed(0.19)[1][19] == "too_pessimistic" and fed(0.21)[1][19] == "consistent"
    partial = NisMonitor()
    for _ in range(19):
        partial.add(1.0, 2)
    assert math.isnan(partial.ratio)


@pytest.mark.parametrize("lat, lon, origin_lat, origin_lon", [
    (90.0, 0.0, 89.995, 0.0),      # the north pole, 556 m from the origin
    (-90.0, 0.0, -89.995, 0.0),
    (0.0, 180.0, 0.0, 179.995),    # the antimeridian, 557 m east of the origin
    (0.0, -180.0, 0.0, -179.995),
])
def test_a_fix_on_the_pole_or_the_antimeridian_is_inside_the_valid_range(lat, lon, origin_lat, origin_lon):
    """Latitude ±90° and longitude ±180° are valid coordinates (closed ranges); 0.005° is 556 m."""
    from navfuse.aiding.fix import check_fix
    from navfuse.records import Fix, FixProvenance

    origin = GeoOrigin(origin_lat, origin_lon, 0.0)
    assert check_fix(Fix(1.0, 1.0, lat, lon, np.eye(2), 1.0, FixProvenance("test")), origin, 1000.0) is None
    beyond = Fix(1.0, 1.0, lat * 1.0001 if lat else 0.0, lon * 1.0001 if not lat else 0.0, np.eye(2), 1.0,
                 FixProvenance("test"))
    assert check_fix(beyond, origin, 1000.0) == "fix_outside_map"


def _rule(**kw):
    from navfuse.aiding.reset import FixResetRule
    from navfuse.estimators.base import ResetConfig

    return FixResetRule(ResetConfig(**kw))


def _gate_rejection(t):
    from navfuse.records import AidStatus

    return AidStatus(t=t, source="fix", observation=np.zeros(2), observation_variance=np.ones(2), innovation=np.zeros(2), innovation_variance=np.ones(2),
                     test_ratio=5.0, fused=False, reason="gate")


def _quadratic_run(accel_n, t_now=None, **kw):
    """Rejected fixes at t = 0…4 s with innovations y(t) = (20 + ½·a·t², −10 + 3·t) m, exact, σ 0.1 m:
    an acceleration error a north, a velocity error of 3 m/s east. Returns what each fix said."""
    rule = _rule(consistency_m=0.01, **kw)
    out = []
    for t in range(5):
        y = np.array([20.0 + 0.5 * accel_n * t * t, -10.0 + 3.0 * t])
        out.append(rule.observe(_gate_rejection(float(t)), float(t), y, 0.01 * np.eye(2), t_now=t_now))
    return out


def test_a_quadratic_drift_of_the_rejected_fixes_resets_position_velocity_and_acceleration():
    """a = 1.2 m/s²: neither an offset nor a line explains five fixes 0.1 m apart from a parabola (the
    line through 0.6·t² misses by 1.2 m), the parabola does. At the last fix (t_ref = 4 s) the shift
    is (29.6, 2) m, the velocity (4.8, 3) m/s, the acceleration (1.2, 0) m/s²; at 6 s, (41.6, 8) m and
    (7.2, 3) m/s. Applied at t_now = 6 s the velocity covariance is wider than at t_ref (the
    curvature's uncertainty grows it)."""
    out = _quadratic_run(1.2)
    assert out[:4] == [None] * 4
    a = out[4]
    assert a.order == 2 and a.n_fixes == 5 and a.t_ref == 4.0
    assert a.shift_ne == pytest.approx([29.6, 2.0], abs=1e-9)
    assert a.shift_v_ne == pytest.approx([4.8, 3.0], abs=1e-9)
    assert a.accel_ne == pytest.approx([1.2, 0.0], abs=1e-9)
    assert a.position_shift_at(6.0) == pytest.approx([41.6, 8.0], abs=1e-9)
    assert a.velocity_shift_at(6.0) == pytest.approx([7.2, 3.0], abs=1e-9)
    assert a.detail == "5 fixes over 4.0 s agreed on a quadratic drift; shifted 29.7 m, 5.7 m/s"
    later = _quadratic_run(1.2, t_now=6.0)[4]
    assert np.all(np.diag(later.R_v_ne) > np.diag(a.R_v_ne) * 1.5)


@pytest.mark.parametrize("t_now", [4.0, 4.5, 6.0])
def test_the_velocity_covariance_of_a_quadratic_reset_is_that_of_the_parabola_slope_at_the_apply_time(t_now):
    """The slope of the fitted parabola c0 + c1·τ + c2·τ² at τ = t_now − t_ref is c1 + 2c2·τ, of
    variance gᵀCg with g = (0, 1, 2τ) and C the coefficients' covariance — here from numpy.polyfit
    (weights 1/σ, σ² = 0.01 + 0.01² m² per fix, the reported variance plus consistency_m²). Its cross
    term 4τ·cov(c1, c2) is positive when the fit ends at t_ref (it once was left out: half the
    variance at τ = 2 s)."""
    reset = _quadratic_run(1.2, t_now=t_now)[4]
    tau = np.arange(5.0) - 4.0
    _, C = np.polyfit(tau, 0.0 * tau, 2, w=np.full(5, 1.0 / math.sqrt(0.01 + 0.01**2)), cov="unscaled")
    C = C[::-1, ::-1]  # c0, c1, c2
    g = np.array([0.0, 1.0, 2.0 * (t_now - 4.0)])
    assert np.diag(reset.R_v_ne) == pytest.approx([g @ C @ g] * 2, rel=1e-9)


def test_reacquisition_needs_both_the_gap_and_the_shift():
    """Defaults: a gap of at least 20 s *and* an innovation beyond 50 m."""
    from navfuse.aiding.reset import reacquisition_due
    from navfuse.estimators.base import ResetConfig

    rule = ResetConfig()
    assert reacquisition_due(20.0, np.array([40.0, 40.0]), rule)  # 56.6 m after 20 s
    assert not reacquisition_due(19.0, np.array([40.0, 40.0]), rule)
    assert not reacquisition_due(60.0, np.array([30.0, 30.0]), rule)  # 42.4 m


def test_a_quadratic_drift_beyond_the_plausible_curvature_is_no_reset():
    """The same run with 4 m/s²: above max_drift_accel 3 m/s², and neither an offset nor a line
    explains it, so no reset; with the limit at 5 m/s² it is one."""
    assert _quadratic_run(4.0) == [None] * 5
    relaxed = _quadratic_run(4.0, max_drift_accel_mps2=5.0)[4]
    assert relaxed is not None and relaxed.order == 2 and relaxed.accel_ne == pytest.approx([4.0, 0.0], abs=1e-9)


def test_rejections_exactly_window_s_apart_stay_in_one_run():
    """window_s 10 s: fixes at 0 and 10 s belong to one run (older than 10 s is forgotten, not 10 s)."""
    rule = _rule(window_s=10.0, min_span_s=10.0, min_fixes=3)
    assert rule.observe(_gate_rejection(0.0), 0.0, np.array([30.0, 0.0]), np.eye(2)) is None
    assert rule.observe(_gate_rejection(5.0), 5.0, np.array([30.0, 0.0]), np.eye(2)) is None
    reset = rule.observe(_gate_rejection(10.0), 10.0, np.array([30.0, 0.0]), np.eye(2))
    assert reset is not None and reset.n_fixes == 3 and reset.order == 0
    assert reset.shift_ne == pytest.approx([30.0, 0.0], abs=1e-9)
    assert reset.detail.startswith("3 fixes over 10.0 s agreed on a offset")
    # the weighted mean of three fixes of variance R + consistency_m² = 1 + 25 m²: (26 / 3) m²
    assert reset.R_ne == pytest.approx(np.eye(2) * 26.0 / 3.0, rel=1e-12)


def test_the_offset_covariance_adds_the_model_error_to_each_fix():
    """consistency_m 2 m, fixes σ² 1 m²: each counts with 1 + 4 m², three of them 5/3 m²."""
    rule = _rule(consistency_m=2.0)
    out = [rule.observe(_gate_rejection(t), t, np.array([-40.0, 12.0]), np.eye(2)) for t in (0.0, 2.0, 4.0)]
    assert out[:2] == [None, None]
    assert out[2].R_ne == pytest.approx(np.eye(2) * 5.0 / 3.0, rel=1e-12)
    assert out[2].shift_ne == pytest.approx([-40.0, 12.0], abs=1e-9)


def test_an_outlier_inside_a_run_of_agreeing_rejections_is_left_out():
    """Rejected fixes 30 m north at t = 0, 1, 3, 4 s and one 300 m north at t = 2 s (a wrong match):
    at t = 4 s the four agree on the 30 m offset once the outlier is dropped."""
    rule = _rule()
    out = [rule.observe(_gate_rejection(float(t)), float(t), np.array([300.0 if t == 2 else 30.0, 0.0]), np.eye(2))
           for t in range(5)]
    assert out[:4] == [None] * 4
    assert out[4].n_fixes == 4 and out[4].order == 0
    assert out[4].shift_ne == pytest.approx([30.0, 0.0], abs=1e-9)


def test_an_odometry_velocity_or_a_lever_arm_with_a_nan_is_bad_input():
    from navfuse.aiding.ground_point import check_ground_point
    from navfuse.aiding.odometry import check_odometry
    from navfuse.records import GroundPointObservation

    assert check_odometry(1.0, [10.0, 0.0, 0.0], [0.1] * 3) is None
    assert check_odometry(1.0, [np.nan, 0.0, 0.0], [0.1] * 3) == "odometry_nonfinite"
    assert check_odometry(np.nan, [10.0, 0.0, 0.0], [0.1] * 3) == "odometry_nonfinite"
    assert check_odometry(1.0, [10.0, 0.0, 0.0], [0.1, 0.0, 0.1]) == "odometry_bad_sigma"

    def obs(lever):
        return GroundPointObservation(ORIGIN.lat_deg, ORIGIN.lon_deg, 20.0, np.eye(2), np.array([0.0, 0.0, 1.0]),
                                      np.eye(3), np.asarray(lever, dtype=float), False)

    assert check_ground_point(obs([0.1, 0.0, 0.2])) is None
    assert check_ground_point(obs([np.nan, 0.0, 0.2])) == "ground_point_nonfinite"


def test_a_covariance_asymmetric_beyond_1e_9_is_refused():
    """Symmetric to rtol 1e-6 and atol 1e-9 m²: an off-diagonal pair (5e-9, 0) is not symmetric,
    (5e-10, 0) is (rounding)."""
    from navfuse.aiding.fix import is_valid_covariance

    assert is_valid_covariance([[1.0, 5e-10], [0.0, 1.0]], 2)
    assert not is_valid_covariance([[1.0, 5e-9], [0.0, 1.0]], 2)
