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
