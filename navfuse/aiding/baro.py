"""Barometric altitude (m, positive up, datum of the origin's ``h_m``): the geodetic height
of the position extrapolated to the sample time, ``alt = h(p + v·dt)`` with
:class:`~navfuse.aiding.altitude.LocalVertical` (``h0 − p_d`` plus the Earth-curvature term).

``H = [∂h/∂p | v: ∂h/∂p·dt | 0 …]`` with ``∂h/∂p = [p_n/R, p_e/R, −1]`` (state taken ``dt`` s
before the sample).
"""

from __future__ import annotations

import math

import numpy as np

from navfuse.aiding.altitude import LocalVertical
from navfuse.aiding.gate import N_ERR, P_IDX, V_IDX, Measurement

SOURCE = "baro"


def check_baro(t: float, alt_m: float, sigma_m: float) -> str | None:
    """``"baro_nonfinite"`` / ``"baro_bad_sigma"`` or None."""
    if not (math.isfinite(t) and math.isfinite(alt_m)):
        return "baro_nonfinite"
    if not (math.isfinite(sigma_m) and sigma_m > 0):
        return "baro_bad_sigma"
    return None


def baro_measurement(t: float, alt_m: float, sigma_m: float, vertical: LocalVertical, p_ned: np.ndarray, v_ned: np.ndarray,
                     dt: float, n_err: int = N_ERR) -> Measurement:
    """``vertical``: the origin's height model with ``h0`` including the baro bias estimate;
    ``n_err``: columns of ``H`` (a filter with appended states; theirs are zero)."""
    dt = float(dt)
    (pn, pe, pd), (vn, ve, vd) = map(float, p_ned), map(float, v_ned)
    p = (pn + vn * dt, pe + ve * dt, pd + vd * dt)  # p + v·dt
    gn, ge, gd = vertical.gradient(p).tolist()
    H = np.zeros((1, n_err))
    H[0, P_IDX:P_IDX + 3] = gn, ge, gd
    H[0, V_IDX:V_IDX + 3] = gn * dt, ge * dt, gd * dt
    h = np.array([vertical.height(p)])
    return Measurement(SOURCE, t, np.array([alt_m]), np.array([[sigma_m**2]]), h, H)
