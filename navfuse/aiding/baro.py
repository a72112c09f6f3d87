"""Barometric altitude: ``alt = h0 − p_d`` (m, positive up, datum of the origin's ``h_m``).

``H = [0 0 −1 | v: 0 0 −dt | 0 …]`` (state taken ``dt`` s before the sample).
"""

from __future__ import annotations

import math

import numpy as np

from navfuse.aiding.gate import N_ERR, P_IDX, V_IDX, Measurement

SOURCE = "baro"


def check_baro(t: float, alt_m: float, sigma_m: float) -> str | None:
    """``"baro_nonfinite"`` / ``"baro_bad_sigma"`` or None."""
    if not (math.isfinite(t) and math.isfinite(alt_m)):
        return "baro_nonfinite"
    if not (math.isfinite(sigma_m) and sigma_m > 0):
        return "baro_bad_sigma"
    return None


def baro_measurement(t: float, alt_m: float, sigma_m: float, h0_m: float, p_ned: np.ndarray, v_ned: np.ndarray, dt: float) -> Measurement:
    H = np.zeros((1, N_ERR))
    H[0, P_IDX + 2] = -1.0
    H[0, V_IDX + 2] = -dt
    h = np.array([h0_m - (p_ned[2] + v_ned[2] * dt)])
    return Measurement(SOURCE, t, np.array([alt_m]), np.array([[sigma_m**2]]), h, H)
