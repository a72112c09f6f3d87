"""From the estimator's 15×15 covariance to what MAVLink messages report.

Covariance order (see :class:`navfuse.records.NavEstimate`): δp_ned (0:3, m),
δv_ned (3:6, m/s), δθ_ned (6:9, rad), δb_a, δb_g.
"""

from __future__ import annotations

import math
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


def _largest_sigma_2x2(a: float, b: float, d: float) -> float:
    """√λmax of [[a, b], [b, d]] (closed form)."""
    half_tr, half_diff = 0.5 * (a + d), 0.5 * (a - d)
    return math.sqrt(max(half_tr + math.sqrt(half_diff * half_diff + b * b), 0.0))


def _largest_sigma_3x3(c: np.ndarray) -> float:
    """√λmax of a symmetric 3×3 matrix (closed form, Smith 1961)."""
    a, d, f = float(c[0, 0]), float(c[1, 1]), float(c[2, 2])
    b, e, g = 0.5 * float(c[0, 1] + c[1, 0]), 0.5 * float(c[1, 2] + c[2, 1]), 0.5 * float(c[0, 2] + c[2, 0])
    off = b * b + e * e + g * g
    if off == 0.0:
        return math.sqrt(max(a, d, f, 0.0))
    q = (a + d + f) / 3.0
    p = math.sqrt(((a - q) ** 2 + (d - q) ** 2 + (f - q) ** 2 + 2.0 * off) / 6.0)
    if p == 0.0:
        return math.sqrt(max(q, 0.0))
    ba, bd, bf = (a - q) / p, (d - q) / p, (f - q) / p
    bb, be, bg = b / p, e / p, g / p
    det = ba * (bd * bf - be * be) - bb * (bb * bf - be * bg) + bg * (bb * be - bd * bg)
    phi = math.acos(min(max(0.5 * det, -1.0), 1.0)) / 3.0
    return math.sqrt(max(q + 2.0 * p * math.cos(phi), 0.0))


def accuracy_from_covariance(cov: np.ndarray) -> Accuracy:
    """Horizontal 1σ = √λmax(P_NE), vertical 1σ = √P_DD, speed 1σ = √λmax(P_v)."""
    cov = np.asarray(cov, dtype=float)
    block = cov[0:6, 0:6]
    if not np.isfinite(block).all():
        nan = float("nan")
        return Accuracy(nan, nan, nan)
    horizontal = _largest_sigma_2x2(block[0, 0], 0.5 * (block[0, 1] + block[1, 0]), block[1, 1])
    vertical = math.sqrt(max(block[2, 2], 0.0))
    return Accuracy(horizontal, vertical, _largest_sigma_3x3(block[3:6, 3:6]))


def fix_type(accuracy: Accuracy, bounds: FixTypeBounds) -> int:
    """GPS_FIX_TYPE from the 1σ accuracies: 3D, then 2D, then no fix as they grow."""
    if not accuracy.finite:
        return GPS_FIX_TYPE_NO_FIX
    if accuracy.horizontal_m <= bounds.fix3d_max_h_sigma_m and accuracy.vertical_m <= bounds.fix3d_max_v_sigma_m:
        return GPS_FIX_TYPE_3D_FIX
    if accuracy.horizontal_m <= bounds.fix2d_max_h_sigma_m:
        return GPS_FIX_TYPE_2D_FIX
    return GPS_FIX_TYPE_NO_FIX


def euler_from_quaternion(q_nb) -> tuple[float, float, float]:
    """ZYX Euler angles (roll, pitch, yaw; rad) of the body→NED quaternion (w, x, y, z)."""
    w, x, y, z = np.asarray(q_nb, dtype=float).tolist()
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / norm, x / norm, y / norm, z / norm
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(min(max(2.0 * (w * y - z * x), -1.0), 1.0))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def rotation_matrix(q_nb) -> np.ndarray:
    """R_nb (3×3) of the quaternion (w, x, y, z)."""
    w, x, y, z = np.asarray(q_nb, dtype=float).tolist()
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / norm, x / norm, y / norm, z / norm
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
    Rz(ψ)Ry(θ)·x̂, Rz(ψ)·ŷ, ẑ, so M = [[cθcψ, −sψ, 0], [cθsψ, cψ, 0], [−sθ, 0, 1]] and
    J = [[cψ/cθ, sψ/cθ, 0], [−sψ, cψ, 0], [tθ·cψ, tθ·sψ, 1]]. Singular at pitch = ±90°.
    """
    del roll  # roll does not enter M
    cp, tp, cy, sy = math.cos(pitch), math.tan(pitch), math.cos(yaw), math.sin(yaw)
    return np.array([[cy / cp, sy / cp, 0.0], [-sy, cy, 0.0], [tp * cy, tp * sy, 1.0]])


_POSE_INDEX = np.ix_(np.r_[0:3, 6:9], np.r_[0:3, 6:9])


def pose_covariance_6x6(cov: np.ndarray, q_local: np.ndarray, r_fn: np.ndarray | None = None) -> np.ndarray:
    """6×6 covariance of (x, y, z, roll, pitch, yaw) in the local frame.

    The (δp_ned, δθ_ned) block of ``cov`` mapped by T = diag(R_fn, J·R_fn): ``r_fn``
    rotates NED into the reported local frame (None: LOCAL_NED itself) and ``q_local``
    is the attitude in that frame, whose Euler angles (and J) are reported.
    """
    pose = np.asarray(cov, dtype=float)[_POSE_INDEX]
    jac = euler_jacobian(*euler_from_quaternion(q_local))
    t = np.zeros((6, 6))
    if r_fn is None:
        t[0, 0] = t[1, 1] = t[2, 2] = 1.0
    else:
        t[0:3, 0:3] = r_fn
        jac = jac @ r_fn
    t[3:6, 3:6] = jac
    return t @ pose @ t.T


def velocity_covariance_6x6(cov: np.ndarray, r_bn: np.ndarray) -> np.ndarray:
    """6×6 covariance of (vx, vy, vz, p, q, r) with the velocity in body FRD
    (``R_bn P_v R_bnᵀ``); the angular-rate block is unknown (NaN diagonal)."""
    out = np.zeros((6, 6))
    out[0:3, 0:3] = r_bn @ np.asarray(cov, dtype=float)[3:6, 3:6] @ r_bn.T
    out[3, 3] = out[4, 4] = out[5, 5] = np.nan
    return out


_UPPER_6 = np.triu_indices(6)


def upper_triangle(matrix: np.ndarray) -> list[float]:
    """Row-major upper-right triangle of a 6×6 matrix: 21 floats, as MAVLink's covariances."""
    return np.asarray(matrix, dtype=float)[_UPPER_6].tolist()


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
