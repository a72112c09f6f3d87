"""The ESKF's process noise against the white-acceleration integral, written down by hand.

Found by mutation testing (``benchmarks/mutation.py --modules navfuse/estimators --sample 30``):
the position diagonal of Q (``Q[p_i, p_i] = q_a·T³/3``) written off the diagonal passed every
selected test. A position error driven by white acceleration of density σ_a (m/s²/√Hz) has,
after t seconds from a known state, var p = σ_a²·t³/3, cov(p, v) = σ_a²·t²/2, var v = σ_a²·t
(the double integral of white noise); the other noise sources are made negligible here.
"""

from __future__ import annotations

import numpy as np
import pytest

from navfuse.records import GeoOrigin, ImuSample


def test_position_and_velocity_covariance_of_a_stationary_filter_follow_the_white_acceleration_integral():
    """σ_a = 0.1 m/s²/√Hz, 10 s of a stationary level IMU at 100 Hz, no aiding: var p = 0.01·1000/3
    = 3.333 m², cov(p, v) = 0.01·100/2 = 0.5 m²/s, var v = 0.01·10 = 0.1 m²/s² on each axis."""
    from navfuse.estimators import create
    from navfuse.estimators.base import EstimatorConfig, ImuNoise

    noise = ImuNoise(accel_noise=0.1, gyro_noise=1e-9, gyro_bias_rw=1e-12, accel_bias_rw=1e-12)
    est = create(GeoOrigin(60.17, 24.94, 20.0), EstimatorConfig(backend="eskf", earth_rotation=False, imu=noise))
    P0 = np.eye(15) * 1e-14
    est.initialize(0.0, [0.0, 0.0, -100.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], P0)
    for k in range(1, 1001):
        est.feed_imu(ImuSample(k / 100.0, np.array([0.0, 0.0, -9.8189]), np.zeros(3)))
    P = est.estimate().cov
    for i in range(3):
        assert P[i, i] == pytest.approx(0.01 * 10.0**3 / 3.0, rel=1e-3)
        assert P[i, 3 + i] == pytest.approx(0.01 * 10.0**2 / 2.0, rel=1e-3)
        assert P[3 + i, 3 + i] == pytest.approx(0.01 * 10.0, rel=1e-3)
    assert abs(P[0, 1]) < 1e-6  # no cross terms between axes


def test_one_propagation_step_adds_the_white_acceleration_integral_over_that_step():
    """One IMU interval of T = 0.02 s from a known state: var p = σ_a²T³/3 = 2.667e-8 m², cov(p, v) =
    σ_a²T²/2 = 2e-6 m²/s, var v = σ_a²T = 2e-4 m²/s² on each axis. Over many steps the position
    variance is dominated by the integrated velocity variance, so this term shows only here
    (verified failing with ``Q[p_i, p_i]`` written at ``Q[p_i, p_−i]``)."""
    from navfuse.estimators import create
    from navfuse.estimators.base import EstimatorConfig, ImuNoise

    noise = ImuNoise(accel_noise=0.1, gyro_noise=1e-9, gyro_bias_rw=1e-12, accel_bias_rw=1e-12)
    est = create(GeoOrigin(60.17, 24.94, 20.0), EstimatorConfig(backend="eskf", earth_rotation=False, imu=noise))
    est.initialize(0.0, [0.0, 0.0, -100.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], np.eye(15) * 1e-16)
    est.feed_imu(ImuSample(0.02, np.array([0.0, 0.0, -9.8189]), np.zeros(3)))
    P = est.estimate().cov
    T = 0.02
    for i in range(3):
        assert P[i, i] == pytest.approx(0.01 * T**3 / 3.0, rel=1e-3)
        assert P[i, 3 + i] == pytest.approx(0.01 * T**2 / 2.0, rel=1e-3)
        assert P[3 + i, 3 + i] == pytest.approx(0.01 * T, rel=1e-3)
