"""Body-frame velocity (optical flow × AGL, FRD, m/s): ``v_b = R_nbᵀ v_ned``.

With ``R_true = (I + [δθ]×) R``: ``v_b ≈ Rᵀv + Rᵀδv + Rᵀ[v]×δθ``, so
``H_v = Rᵀ`` and ``H_θ = Rᵀ[v]×``.
"""

from __future__ import annotations

import numpy as np

from navfuse.aiding.gate import N_ERR, TH_IDX, V_IDX, Measurement

SOURCE = "odometry"


def skew(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def check_odometry(t: float, v_b: np.ndarray, sigma_mps: np.ndarray) -> str | None:
    v = np.asarray(v_b, dtype=float)
    s = np.asarray(sigma_mps, dtype=float)
    if v.shape != (3,) or not (np.isfinite(t) and np.all(np.isfinite(v))):
        return "odometry_nonfinite"
    if s.shape != (3,) or not np.all(np.isfinite(s) & (s > 0)):
        return "odometry_bad_sigma"
    return None


def odometry_measurement(t: float, v_b: np.ndarray, sigma_mps: np.ndarray, R_nb: np.ndarray, v_ned: np.ndarray,
                         n_err: int = N_ERR) -> Measurement:
    """``n_err``: columns of ``H`` (a filter with appended states; theirs are zero)."""
    Rt = R_nb.T
    H = np.zeros((3, n_err))
    H[:, V_IDX:V_IDX + 3] = Rt
    H[:, TH_IDX:TH_IDX + 3] = Rt @ skew(v_ned)
    h = Rt @ v_ned
    return Measurement(SOURCE, t, np.asarray(v_b, dtype=float), np.diag(np.asarray(sigma_mps, dtype=float) ** 2), h, H)
