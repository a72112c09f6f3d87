"""From the estimator's 15×15 covariance to what MAVLink messages report.

Covariance order (see :class:`navfuse.records.NavEstimate`): δp_ned (0:3, m),
δv_ned (3:6, m/s), δθ_ned (6:9, rad), δb_a, δb_g.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from navfuse.mavlink.config import FixTypeBounds

#: GPS_FIX_TYPE values (MAVLink common).
GPS_FIX_TYPE_NO_FIX = 1
GPS_FIX_TYPE_2D_FIX = 2
GPS_FIX_TYPE_3D_FIX = 3


@dataclass(frozen=True)
class Accuracy:
    """1σ accuracies: horizontal (semi-major axis of the NE covariance), vertical, speed (m, m/s)."""

    horizontal_m: float
    vertical_m: float
    speed_mps: float

    @property
    def finite(self) -> bool:
        return bool(np.isfinite([self.horizontal_m, self.vertical_m, self.speed_mps]).all())


def _largest_sigma(cov: np.ndarray) -> float:
    cov = np.asarray(cov, dtype=float)
    if not np.isfinite(cov).all():
        return float("nan")
    return float(np.sqrt(max(np.linalg.eigvalsh(0.5 * (cov + cov.T)).max(), 0.0)))


def accuracy_from_covariance(cov: np.ndarray) -> Accuracy:
    """Horizontal 1σ = √λmax(P_NE), vertical 1σ = √P_DD, speed 1σ = √λmax(P_v)."""
    cov = np.asarray(cov, dtype=float)
    p_dd = cov[2, 2]
    vertical = float(np.sqrt(p_dd)) if np.isfinite(p_dd) and p_dd >= 0 else float("nan")
    return Accuracy(_largest_sigma(cov[0:2, 0:2]), vertical, _largest_sigma(cov[3:6, 3:6]))


def fix_type(accuracy: Accuracy, bounds: FixTypeBounds) -> int:
    """GPS_FIX_TYPE from the 1σ accuracies: 3D, then 2D, then no fix as they grow."""
    if not accuracy.finite:
        return GPS_FIX_TYPE_NO_FIX
    if accuracy.horizontal_m <= bounds.fix3d_max_h_sigma_m and accuracy.vertical_m <= bounds.fix3d_max_v_sigma_m:
        return GPS_FIX_TYPE_3D_FIX
    if accuracy.horizontal_m <= bounds.fix2d_max_h_sigma_m:
        return GPS_FIX_TYPE_2D_FIX
    return GPS_FIX_TYPE_NO_FIX


def euler_from_quaternion(q_nb: np.ndarray) -> tuple[float, float, float]:
    """ZYX Euler angles (roll, pitch, yaw; rad) of the body→NED quaternion (w, x, y, z)."""
    w, x, y, z = np.asarray(q_nb, dtype=float) / np.linalg.norm(q_nb)
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return float(roll), float(pitch), float(yaw)


def rotation_matrix(q_nb: np.ndarray) -> np.ndarray:
    """R_nb (3×3) of the quaternion (w, x, y, z)."""
    w, x, y, z = np.asarray(q_nb, dtype=float) / np.linalg.norm(q_nb)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def euler_jacobian(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """J = ∂(roll, pitch, yaw)/∂δθ_ned, the inverse of δθ_n = M·δ(roll, pitch, yaw).

    M's columns are the axes each Euler angle turns about, in NED:
    Rz(ψ)Ry(θ)·x̂, Rz(ψ)·ŷ, ẑ. Singular at pitch = ±90°.
    """
    del roll  # roll does not enter M
    cp, sp, cy, sy = np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    m = np.array([[cp * cy, -sy, 0.0], [cp * sy, cy, 0.0], [-sp, 0.0, 1.0]])
    return np.linalg.inv(m)


def pose_covariance_6x6(cov: np.ndarray, q_nb: np.ndarray, r_fn: np.ndarray | None = None) -> np.ndarray:
    """6×6 covariance of (x, y, z, roll, pitch, yaw) in the local frame.

    ``r_fn`` rotates NED into the reported local frame (identity for LOCAL_NED); the
    Euler angles are then those of the attitude in that frame.
    """
    r_fn = np.eye(3) if r_fn is None else r_fn
    q_local = quaternion_from_matrix(r_fn @ rotation_matrix(q_nb))
    jac = euler_jacobian(*euler_from_quaternion(q_local)) @ r_fn
    t = np.zeros((6, 6))
    t[0:3, 0:3] = r_fn
    t[3:6, 3:6] = jac
    idx = np.r_[0:3, 6:9]
    return t @ np.asarray(cov, dtype=float)[np.ix_(idx, idx)] @ t.T


def velocity_covariance_6x6(cov: np.ndarray, r_bn: np.ndarray) -> np.ndarray:
    """6×6 covariance of (vx, vy, vz, p, q, r) with the velocity in body FRD
    (``R_bn P_v R_bnᵀ``); the angular-rate block is unknown (NaN diagonal)."""
    out = np.zeros((6, 6))
    out[0:3, 0:3] = r_bn @ np.asarray(cov, dtype=float)[3:6, 3:6] @ r_bn.T
    out[3:6, 3:6] = np.diag([np.nan] * 3)
    return out


def upper_triangle(matrix: np.ndarray) -> list[float]:
    """Row-major upper-right triangle of a 6×6 matrix: 21 floats, as MAVLink's covariances."""
    m = np.asarray(matrix, dtype=float)
    return [float(m[i, j]) for i in range(6) for j in range(i, 6)]


def from_upper_triangle(values) -> np.ndarray:
    """Inverse of :func:`upper_triangle` (symmetric 6×6)."""
    out = np.zeros((6, 6))
    k = 0
    for i in range(6):
        for j in range(i, 6):
            out[i, j] = out[j, i] = values[k]
            k += 1
    return out


def quaternion_from_matrix(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w ≥ 0, of a rotation matrix."""
    r = np.asarray(r, dtype=float)
    tr = np.trace(r)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif r[1, 1] > r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def quaternion_from_euler(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Body→NED quaternion (w, x, y, z) of ZYX Euler angles (rad)."""
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )
