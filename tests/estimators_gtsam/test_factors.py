"""Measurement factors: analytic Jacobians against numerical ones; covariance frame mapping."""

from __future__ import annotations

from functools import partial

import gtsam
import numpy as np
import pytest

from navfuse.estimators import factor_graph_factors as ff
from navfuse.estimators.factor_graph import ned_covariance_from_keys, pose_covariance_from_ned

MEASUREMENTS = {
    "fix": np.array([12.0, -7.0]),
    "fix_altitude": np.array([12.0, -7.0, 201.0]),
    "baro": 201.0,
    "odometry": np.array([40.0, 1.0, -0.5]),
    "heading": 0.8,
}


def _state():
    rot = gtsam.Rot3.Ypr(0.7, 0.1, -0.25)
    return gtsam.Pose3(rot, np.array([10.0, -5.0, -200.0])), np.array([30.0, 25.0, -1.0])


@pytest.mark.parametrize("kind", sorted(MEASUREMENTS))
def test_factor_jacobians_match_numerical_derivatives(kind):
    pose, v = _state()
    dt = 0.04
    # a small Earth radius makes the curvature term of the height kinds large enough to check
    fn = partial(ff.RESIDUALS[kind], radius_m=5.0e3) if kind in ff.HEIGHT_KINDS else ff.RESIDUALS[kind]
    z = MEASUREMENTS[kind]
    r0, H_pose, H_vel = fn(pose.rotation().matrix(), pose.translation(), v, dt, z)
    eps = 1e-6
    num_pose = np.zeros_like(H_pose)
    for k in range(6):
        d = np.zeros(6)
        d[k] = eps
        p1 = pose.retract(d)
        r1, _, _ = fn(p1.rotation().matrix(), p1.translation(), v, dt, z)
        num_pose[:, k] = (r1 - r0) / eps
    num_vel = np.zeros_like(H_vel)
    for k in range(3):
        d = np.zeros(3)
        d[k] = eps
        r1, _, _ = fn(pose.rotation().matrix(), pose.translation(), v + d, dt, z)
        num_vel[:, k] = (r1 - r0) / eps
    assert np.allclose(H_pose, num_pose, atol=1e-4)
    assert np.allclose(H_vel, num_vel, atol=1e-4)


def test_custom_factor_error_is_half_whitened_residual_squared():
    pose, v = _state()
    values = gtsam.Values()
    values.insert(1, pose)
    values.insert(2, v)
    values.insert(3, 0.4)  # baro bias, m
    factor = ff.make_factor("baro", [1, 2, 3], 0.0, 201.0, gtsam.noiseModel.Isotropic.Sigma(1, 0.5))
    residual = -pose.translation()[2] + 0.4 - 201.0  # −p_d + b − z_up = 200 + 0.4 − 201
    assert abs(factor.error(values) - 0.5 * (residual / 0.5) ** 2) < 1e-9
    linear = factor.linearize(values)
    A, b = linear.jacobian()
    assert np.allclose(A[0, -1], 1.0 / 0.5)  # whitened ∂r/∂b


def test_pose_covariance_maps_body_axes_into_ned():
    R = gtsam.Rot3.Yaw(np.pi / 2).matrix()  # body x points east
    cov_pose = np.diag([1e-4, 2e-4, 3e-4, 4.0, 1.0, 9.0])  # [δθ_b, δt_b]
    cov = ned_covariance_from_keys(R, cov_pose, np.eye(3) * 0.25, np.eye(6) * 1e-6)
    assert np.allclose(np.diag(cov)[0:3], [1.0, 4.0, 9.0])  # body y → north (−), body x → east
    assert np.allclose(np.diag(cov)[6:9], [2e-4, 1e-4, 3e-4])
    assert np.allclose(np.diag(cov)[3:6], 0.25)
    assert np.allclose(pose_covariance_from_ned(R, cov), cov_pose)


def test_joint_covariance_keeps_cross_terms_in_ned():
    from navfuse.estimators.factor_graph import ned_covariance_from_joint

    R = gtsam.Rot3.Yaw(np.pi / 2).matrix()  # body x → east
    tangent = np.eye(15) * 1e-2
    tangent[3, 6] = tangent[6, 3] = 0.005  # δt_b,x with δv_north
    cov = ned_covariance_from_joint(R, tangent)
    assert abs(cov[1, 3] - 0.005) < 1e-12  # δp_east with δv_north
    assert abs(cov[0, 3]) < 1e-12
    assert np.allclose(cov, cov.T)
