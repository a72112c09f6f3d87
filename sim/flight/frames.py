"""Frame conversions between JSBSim's local frame and the scenario's NED frame.

JSBSim reports velocity and attitude in the *local* NED frame at the vehicle (geodetic
vertical). The flight log uses one NED frame anchored at the scenario origin (the
tangent plane of ``pymap3d.geodetic2ned``). The two differ by the rotation
``R_n0n = R_en(φ0, λ0)ᵀ R_en(φ, λ)`` (≈ 1.6e-4 rad per km flown), applied here so that
``p_ned``, ``v_ned`` and ``q_nb`` of the log are all in the same frame.
"""

from __future__ import annotations

import numpy as np


def rotation_ned_to_ecef(lat_rad: np.ndarray, lon_rad: np.ndarray) -> np.ndarray:
    """``R_en`` ``[..., 3, 3]``: NED (geodetic vertical) vectors → ECEF."""
    sl, cl = np.sin(lat_rad), np.cos(lat_rad)
    so, co = np.sin(lon_rad), np.cos(lon_rad)
    zero = np.zeros_like(sl)
    return np.stack(
        [
            np.stack([-sl * co, -so, -cl * co], -1),
            np.stack([-sl * so, co, -cl * so], -1),
            np.stack([cl, zero, -sl], -1),
        ],
        -2,
    )


def rotation_from_euler(phi: np.ndarray, theta: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """Body→NED rotation ``R_nb`` ``[..., 3, 3]`` from ZYX Euler angles (rad)."""
    cf, sf = np.cos(phi), np.sin(phi)
    ct, st = np.cos(theta), np.sin(theta)
    cp, sp = np.cos(psi), np.sin(psi)
    return np.stack(
        [
            np.stack([ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp], -1),
            np.stack([ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp], -1),
            np.stack([-st, sf * ct, cf * ct], -1),
        ],
        -2,
    )


def quaternion_from_rotation(r: np.ndarray) -> np.ndarray:
    """Unit quaternions ``[..., 4]`` (w, x, y, z, w ≥ 0) of rotation matrices ``[..., 3, 3]``."""
    r = np.asarray(r, dtype=float)
    m00, m11, m22 = r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]
    # Four candidate forms; use the numerically largest per sample (Shepperd's method).
    cand = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    which = np.argmax(cand, axis=-1)
    s = 2.0 * np.sqrt(np.maximum(np.take_along_axis(cand, which[..., None], -1)[..., 0], 1e-300))
    q = np.empty(r.shape[:-2] + (4,))
    d21, d02, d10 = r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]
    s21, s02, s10 = r[..., 2, 1] + r[..., 1, 2], r[..., 0, 2] + r[..., 2, 0], r[..., 1, 0] + r[..., 0, 1]
    forms = [
        np.stack([s / 4, d21 / s, d02 / s, d10 / s], -1),
        np.stack([d21 / s, s / 4, s10 / s, s02 / s], -1),
        np.stack([d02 / s, s10 / s, s / 4, s21 / s], -1),
        np.stack([d10 / s, s02 / s, s21 / s, s / 4], -1),
    ]
    for k, form in enumerate(forms):
        mask = which == k
        q[mask] = form[mask]
    q *= np.where(q[..., :1] < 0, -1.0, 1.0)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quaternion_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a ⊗ b`` of quaternions ``[..., 4]`` (w, x, y, z), broadcasting."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = aw * bw - ax * bx - ay * by - az * bz
    out[..., 1] = aw * bx + ax * bw + ay * bz - az * by
    out[..., 2] = aw * by - ax * bz + ay * bw + az * bx
    out[..., 3] = aw * bz + ax * by - ay * bx + az * bw
    return out


def quaternion_from_euler(phi: np.ndarray, theta: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """Body→NED quaternion ``[..., 4]`` of ZYX Euler angles (rad): ``q_z(ψ) ⊗ q_y(θ) ⊗ q_x(φ)``."""
    cf, sf = np.cos(0.5 * phi), np.sin(0.5 * phi)
    ct, st = np.cos(0.5 * theta), np.sin(0.5 * theta)
    cp, sp = np.cos(0.5 * psi), np.sin(0.5 * psi)
    return np.stack(
        [
            cp * ct * cf + sp * st * sf,
            cp * ct * sf - sp * st * cf,
            cp * st * cf + sp * ct * sf,
            sp * ct * cf - cp * st * sf,
        ],
        axis=-1,
    )


def quaternion_ned_to_ecef(lat_rad: np.ndarray, lon_rad: np.ndarray) -> np.ndarray:
    """Quaternion ``[..., 4]`` of ``R_en`` = R_z(λ) R_y(−φ − π/2) (NED → ECEF)."""
    half_lon = 0.5 * np.asarray(lon_rad, dtype=float)
    half_a = 0.5 * (-np.asarray(lat_rad, dtype=float) - 0.5 * np.pi)
    cz, sz, cy, sy = np.cos(half_lon), np.sin(half_lon), np.cos(half_a), np.sin(half_a)
    return np.stack([cz * cy, -sz * sy, cz * sy, sz * cy], axis=-1)  # q_z ⊗ q_y
