"""Measurement factors of the factor-graph backend, as ``gtsam.CustomFactor`` error functions.

All factors act on a keyframe's pose ``X`` (``gtsam.Pose3``: ``R_nb`` and ``p_ned``) and
velocity ``V`` (NED, m/s). GTSAM's Pose3 tangent is ``[δθ_b, δt_b]`` with, to first order,
``R ← R·Exp(δθ_b)`` and ``p ← p + R·δt_b``; the Jacobians below are written against it.

A measurement valid at ``t`` attached to a keyframe at ``t_k`` is predicted with the
keyframe's own velocity, ``p(t) ≈ p_k + v_k·(t − t_k)`` (``|t − t_k|`` ≤ half a keyframe
interval, so the neglected ``½·a·dt²`` is millimetres at 10 Hz keyframes).

Each module-level ``*_error`` function is pure: state in, residual (and Jacobians) out,
so the same maths serves the factor and the tests.
"""

from __future__ import annotations

from functools import partial

import numpy as np

from navfuse.aiding.altitude import LocalVertical


def skew(v: np.ndarray) -> np.ndarray:
    """[v]×: the cross-product matrix, ``skew(a) @ b == cross(a, b)``."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def wrap_angle(angle_rad: float) -> float:
    """Wrap to (−π, π]."""
    return float(np.pi - np.mod(np.pi - angle_rad, 2.0 * np.pi))


# --------------------------------------------------------------------------------------
# Pure residuals: (R_nb, p_ned, v_ned, measurement) -> residual, d/dPose3, d/dV
# --------------------------------------------------------------------------------------


def horizontal_position_error(
    R_nb: np.ndarray, p_ned: np.ndarray, v_ned: np.ndarray, dt_s: float, z_ne: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fix residual ``(p + v·dt)_NE − z_NE`` (m) and its Jacobians (2×6 pose, 2×3 velocity)."""
    residual = p_ned[:2] + v_ned[:2] * dt_s - z_ne
    H_pose = np.zeros((2, 6))
    H_pose[:, 3:6] = R_nb[:2, :]
    H_vel = np.zeros((2, 3))
    H_vel[0, 0] = H_vel[1, 1] = dt_s
    return residual, H_pose, H_vel


def altitude_error(
    R_nb: np.ndarray, p_ned: np.ndarray, v_ned: np.ndarray, dt_s: float, z_up_m: float, radius_m: float = np.inf
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Altitude residual ``h(p + v·dt) − h0 − z_up`` (m, ``z_up`` relative to the origin height).

    ``h − h0 = −p_d + (p_n² + p_e²)/(2R)`` (:mod:`navfuse.aiding.altitude`; ``radius_m`` =
    ∞ drops the Earth-curvature term), ``∂h/∂p = g = [p_n/R, p_e/R, −1]``, so
    ``∂r/∂δt_b = gᵀR_nb`` and ``∂r/∂v = gᵀ·dt``.
    """
    vertical = LocalVertical(0.0, radius_m)  # heights relative to the origin's
    p = p_ned + v_ned * dt_s
    grad = vertical.gradient(p)
    residual = np.array([vertical.height(p) - z_up_m])
    H_pose = np.zeros((1, 6))
    H_pose[0, 3:6] = grad @ R_nb
    H_vel = (grad * dt_s)[None, :]
    return residual, H_pose, H_vel


def position_error(
    R_nb: np.ndarray, p_ned: np.ndarray, v_ned: np.ndarray, dt_s: float, z_neu: np.ndarray, radius_m: float = np.inf
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fix-with-altitude residual (GNSS-like fixes): the horizontal rows of
    :func:`horizontal_position_error` over the altitude row of :func:`altitude_error`;
    ``z_neu = (north, east, up)``, m, ``up`` relative to the origin height."""
    r_h, Hp_h, Hv_h = horizontal_position_error(R_nb, p_ned, v_ned, dt_s, np.asarray(z_neu[:2], dtype=float))
    r_v, Hp_v, Hv_v = altitude_error(R_nb, p_ned, v_ned, dt_s, float(z_neu[2]), radius_m)
    return np.concatenate([r_h, r_v]), np.vstack([Hp_h, Hp_v]), np.vstack([Hv_h, Hv_v])


def body_velocity_error(
    R_nb: np.ndarray, p_ned: np.ndarray, v_ned: np.ndarray, dt_s: float, z_v_b: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Odometry residual ``R_nbᵀ·v_ned − z_b`` (m/s, body FRD) and its Jacobians.

    With ``R ← R·Exp(δθ)``: ``(R·Exp(δθ))ᵀ v ≈ Rᵀv − [δθ]×Rᵀv = Rᵀv + [Rᵀv]×δθ``.
    """
    v_b = R_nb.T @ v_ned
    residual = v_b - z_v_b
    H_pose = np.zeros((3, 6))
    H_pose[:, 0:3] = skew(v_b)
    return residual, H_pose, R_nb.T.copy()


def yaw_of(R_nb: np.ndarray) -> float:
    """ZYX yaw (rad) of a body→NED rotation."""
    return float(np.arctan2(R_nb[1, 0], R_nb[0, 0]))


def yaw_error(
    R_nb: np.ndarray, p_ned: np.ndarray, v_ned: np.ndarray, dt_s: float, z_yaw_rad: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Heading residual ``wrap(ψ(R) − z)`` (rad) and its Jacobians.

    ``ψ = atan2(r10, r00)``; with ``R ← R(I + [δθ]×)`` the first column changes by
    ``d r_i0 = R[i,1]·δθ_z − R[i,2]·δθ_y``.
    """
    r00, r10 = R_nb[0, 0], R_nb[1, 0]
    norm2 = max(r00 * r00 + r10 * r10, 1e-12)
    d_r00 = np.array([0.0, -R_nb[0, 2], R_nb[0, 1]])
    d_r10 = np.array([0.0, -R_nb[1, 2], R_nb[1, 1]])
    H_pose = np.zeros((1, 6))
    H_pose[0, 0:3] = (r00 * d_r10 - r10 * d_r00) / norm2
    residual = np.array([wrap_angle(yaw_of(R_nb) - z_yaw_rad)])
    return residual, H_pose, np.zeros((1, 3))


def ground_point_error(
    R_nb: np.ndarray, p_ned: np.ndarray, v_ned: np.ndarray, dt_s: float, geometry
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ground-point residual ``h(x) − G_ne`` (m; :mod:`navfuse.aiding.ground_point`) and its Jacobians.

    The aiding module's ``H`` is over the NED error ``[δp, δv, δθ_n]``; on Pose3's tangent
    ``δp = R·δt_b`` and ``δθ_n = R·δθ_b``, so ``H_pose = [H_θ·R | H_p·R]``, ``H_vel = H_v``.
    """
    from navfuse.aiding import ground_point as gp_aid

    h = gp_aid.predicted_ground_point(geometry, p_ned, v_ned, R_nb, dt_s)
    H = gp_aid.ground_point_jacobian(geometry, p_ned, v_ned, R_nb, dt_s)
    H_pose = np.hstack([H[:, 6:9] @ R_nb, H[:, 0:3] @ R_nb])
    return h - geometry.point_ned[:2], H_pose, H[:, 3:6].copy()


# --------------------------------------------------------------------------------------
# gtsam glue
# --------------------------------------------------------------------------------------


def _error_function(residual_fn, dt_s: float, measurement, wrap: bool, keys: list[int]):
    """The ``CustomFactor`` error function of one measurement on ``keys = [X, V]`` or ``[X, V, b]``
    (``b`` an additive sensor bias, baro m or heading rad: ``z = h(x) + b``; ``wrap``: the heading's
    residual wrapped to (−π, π]). The keys are bound here rather than read from the factor at each
    call (iSAM2 calls it at every linearisation); the arithmetic is the residual function's."""
    x_key, v_key = int(keys[0]), int(keys[1])
    if len(keys) == 2:
        def error(this, values, jacobians):
            pose = values.atPose3(x_key)
            residual, H_pose, H_vel = residual_fn(pose.rotation().matrix(), pose.translation(), values.atVector(v_key),
                                                  dt_s, measurement)
            if jacobians is not None:
                jacobians[0] = H_pose
                jacobians[1] = H_vel
            return residual

        return error
    b_key = int(keys[2])

    def error_with_bias(this, values, jacobians):
        pose = values.atPose3(x_key)
        residual, H_pose, H_vel = residual_fn(pose.rotation().matrix(), pose.translation(), values.atVector(v_key),
                                              dt_s, measurement)
        residual = residual + values.atDouble(b_key)
        if wrap:
            residual = np.array([wrap_angle(residual[0])])
        if jacobians is not None:
            jacobians[0] = H_pose
            jacobians[1] = H_vel
            jacobians[2] = np.ones((len(residual), 1))
        return residual

    return error_with_bias


RESIDUALS = {
    "fix": horizontal_position_error,
    "fix_altitude": position_error,
    "baro": altitude_error,
    "odometry": body_velocity_error,
    "heading": yaw_error,
    "fix_heading": yaw_error,  # a fix's heading: no magnetometer bias key
    "ground_point": ground_point_error,
}


#: Residuals that take the Earth radius of the origin (geodetic height, :mod:`navfuse.aiding.altitude`).
HEIGHT_KINDS = ("fix_altitude", "baro")


def make_factor(kind: str, keys: list[int], dt_s: float, measurement, noise_model, radius_m: float = np.inf):
    """A ``gtsam.CustomFactor`` of ``kind`` (``fix``/``fix_altitude``/``baro``/``odometry``/``heading``/
    ``fix_heading``/``ground_point``) on
    ``keys = [X, V]`` or ``[X, V, b]`` with ``b`` a scalar additive sensor bias (``z = h(x) + b``);
    ``radius_m``: the origin's Gaussian Earth radius for the height kinds."""
    import gtsam

    residual_fn = partial(RESIDUALS[kind], radius_m=float(radius_m)) if kind in HEIGHT_KINDS else RESIDUALS[kind]
    keys = list(keys)
    return gtsam.CustomFactor(noise_model, keys, _error_function(residual_fn, float(dt_s), measurement, kind == "heading", keys))


# --------------------------------------------------------------------------------------
# Joint prior in NED (re-anchoring the smoother, see FactorGraphEstimator._reanchor)
# --------------------------------------------------------------------------------------


def so3_left_jacobian_inverse(phi: np.ndarray) -> np.ndarray:
    """``J_l(φ)⁻¹``: ``Log(Exp(δ)·Exp(φ)) ≈ φ + J_l(φ)⁻¹ δ``."""
    angle = float(np.linalg.norm(phi))
    K = skew(phi)
    if angle < 1e-8:
        return np.eye(3) - 0.5 * K
    return np.eye(3) - 0.5 * K + (1.0 / angle**2 - (1.0 + np.cos(angle)) / (2.0 * angle * np.sin(angle))) * (K @ K)


def ned_prior_error(
    R_nb: np.ndarray, p_ned: np.ndarray, v_ned: np.ndarray, bias: np.ndarray, extra: np.ndarray, mean: dict
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Residual of a joint Gaussian prior on one keyframe written in the NED error of
    :class:`~navfuse.records.NavEstimate`, ``[δp, δv, δθ_ned, δb_a, δb_g, extra…]``, and its
    Jacobians on the Pose3 tangent ``[δθ_b, δt_b]``, the NED velocity, the bias
    ``[b_a, b_g]`` and the scalar ``extra`` keys (sensor biases).

    ``δp = p − p₀`` in NED: unlike a Pose3 prior (whose translation error lives in the
    body frame of its linearisation point), the position error does not turn with the
    attitude, so an unobserved, km-wide vertical stays vertical when the attitude
    moves. ``δθ_ned = Log(R R₀ᵀ)``; with ``R ← R·Exp(δθ_b)`` its Jacobian is ``J_l⁻¹·R``;
    ``∂p/∂δt_b = R`` (Pose3's retraction at zero).
    """
    import gtsam

    e_theta = np.asarray(gtsam.Rot3.Logmap(gtsam.Rot3(R_nb @ mean["R_nb"].T)))
    n = 15 + len(extra)
    residual = np.concatenate([p_ned - mean["p_ned"], v_ned - mean["v_ned"], e_theta, bias - mean["bias"],
                               np.asarray(extra, float) - mean["extra"]])
    H_pose = np.zeros((n, 6))
    H_pose[0:3, 3:6] = R_nb
    H_pose[6:9, 0:3] = so3_left_jacobian_inverse(e_theta) @ R_nb
    H_vel = np.zeros((n, 3))
    H_vel[3:6, :] = np.eye(3)
    H_bias = np.zeros((n, 6))
    H_bias[9:15, :] = np.eye(6)
    H_extra = np.zeros((n, len(extra)))
    H_extra[15:, :] = np.eye(len(extra))
    return residual, H_pose, H_vel, H_bias, H_extra


def _ned_prior_custom_error(mean, this, values, jacobians):
    keys = this.keys()
    pose = values.atPose3(keys[0])
    bias = values.atConstantBias(keys[2]).vector()
    extra = np.array([values.atDouble(k) for k in keys[3:]])
    residual, H_pose, H_vel, H_bias, H_extra = ned_prior_error(
        pose.rotation().matrix(), pose.translation(), values.atVector(keys[1]), np.asarray(bias), extra, mean)
    if jacobians is not None:
        jacobians[0] = H_pose
        jacobians[1] = H_vel
        jacobians[2] = H_bias
        for i in range(len(keys) - 3):
            jacobians[3 + i] = H_extra[:, i : i + 1].copy()
    return residual


def make_ned_prior(keys: list[int], R_nb: np.ndarray, p_ned: np.ndarray, v_ned: np.ndarray, bias: np.ndarray,
                   extra: np.ndarray, cov: np.ndarray):
    """A ``gtsam.CustomFactor`` joint prior (:func:`ned_prior_error`) on ``keys = [X, V, B, extra…]``
    with mean (R_nb, p, v, bias ``[b_a, b_g]``, extra) and covariance ``cov`` in that error's order."""
    import gtsam

    mean = {"R_nb": np.asarray(R_nb, float), "p_ned": np.asarray(p_ned, float), "v_ned": np.asarray(v_ned, float),
            "bias": np.asarray(bias, float), "extra": np.asarray(extra, float)}
    return gtsam.CustomFactor(gtsam.noiseModel.Gaussian.Covariance(np.asarray(cov, float)), list(keys),
                              partial(_ned_prior_custom_error, mean))
