"""Magnetometer heading (true yaw, rad): ``ψ = atan2(R₁₀, R₀₀)`` of ``R_nb``.

With the NED-frame attitude error ``R_true = (I + [δθ]×) R``, the body x axis
``r = R[:, 0]`` moves by ``δθ × r``, so
``∂ψ/∂δθ = [−R₀₀R₂₀, −R₁₀R₂₀, R₀₀² + R₁₀²] / (R₀₀² + R₁₀²)`` (``[0, 0, 1]`` when level).
The innovation is wrapped to (−π, π].

A fix's heading (CVGL registration's rotation, ``Fix.yaw_rad``) uses the same model under
its own source name (:func:`fix_heading_measurement`): it observes true yaw, so the
backends fuse it without the magnetometer's bias state.
"""

from __future__ import annotations

import math

import numpy as np

from navfuse.aiding.gate import N_ERR, TH_IDX, Measurement

SOURCE = "heading"
#: The heading a fix carries (``Fix.yaw_rad``), fused apart from the magnetometer's.
FIX_HEADING_SOURCE = "fix_heading"


def wrap_angle(a: float) -> float:
    """Angle wrapped to (−π, π]."""
    return math.pi - (math.pi - a) % (2.0 * math.pi)


def check_heading(t: float, yaw_rad: float, sigma_rad: float) -> str | None:
    if not (math.isfinite(t) and math.isfinite(yaw_rad)):
        return "heading_nonfinite"
    if not (math.isfinite(sigma_rad) and sigma_rad > 0):
        return "heading_bad_sigma"
    return None


def yaw_of(R_nb: np.ndarray) -> float:
    return math.atan2(R_nb[1, 0], R_nb[0, 0])


def _yaw_gradient_floats(r00: float, r10: float, r20: float) -> tuple[float, float, float]:
    den = max(r00 * r00 + r10 * r10, 1e-9)
    return -r00 * r20 / den, -r10 * r20 / den, 1.0 if den > 1e-9 else 0.0


def yaw_gradient(R_nb: np.ndarray) -> np.ndarray:
    """``∂ψ/∂δθ_ned`` (1/rad · rad, shape (3,)) of the module doc."""
    return np.array(_yaw_gradient_floats(float(R_nb[0, 0]), float(R_nb[1, 0]), float(R_nb[2, 0])))


def heading_measurement(t: float, yaw_rad: float, sigma_rad: float, R_nb: np.ndarray, n_err: int = N_ERR) -> Measurement:
    """``n_err``: columns of ``H`` (a filter with appended states; theirs are zero)."""
    r00, r10, r20 = (float(c) for c in np.asarray(R_nb)[:, 0])
    H = np.zeros((1, n_err))
    H[0, TH_IDX:TH_IDX + 3] = _yaw_gradient_floats(r00, r10, r20)
    yaw_pred = math.atan2(r10, r00)
    y = np.array([wrap_angle(yaw_rad - yaw_pred)])
    return Measurement(SOURCE, t, np.array([yaw_rad]), np.array([[sigma_rad**2]]), np.array([yaw_pred]), H, innovation=y)


def fix_heading_measurement(t: float, yaw_rad: float, sigma_rad: float, inflation: float, R_nb: np.ndarray,
                            n_err: int = N_ERR) -> Measurement:
    """A fix's heading (CVGL registration: true yaw, no magnetometer bias): the heading model
    above, fused at ``σ²·inflation`` (the fix's confidence inflation) and gated at ``σ²``."""
    m = heading_measurement(t, yaw_rad, sigma_rad, R_nb, n_err)
    return Measurement(FIX_HEADING_SOURCE, t, m.z, m.R * inflation, m.h, m.H, innovation=m.innovation, R_gate=m.R)
