"""Overlapping Allan deviation, for checking sensor noise against its specification."""

from __future__ import annotations

import numpy as np


def allan_deviation(rate: np.ndarray, dt_s: float, taus_s: np.ndarray) -> np.ndarray:
    """Overlapping Allan deviation of a rate signal ``rate`` ``[n]`` or ``[n, k]`` sampled every ``dt_s``.

    ``σ²(τ) = ⟨(θ_{i+2m} − 2θ_{i+m} + θ_i)²⟩ / (2τ²)`` with ``θ`` the integrated signal
    and ``m = τ/Δt`` (IEEE Std 952). White noise of density ``N`` gives ``N/√τ``; a bias
    random walk of density ``K`` gives ``K·√(τ/3)``. Returns ``[len(taus)]`` or ``[len(taus), k]``.
    """
    y = np.asarray(rate, dtype=float)
    theta = np.concatenate([np.zeros((1,) + y.shape[1:]), np.cumsum(y, axis=0) * dt_s])
    out = []
    for tau in np.atleast_1d(taus_s):
        m = int(round(tau / dt_s))
        if m < 1 or 2 * m >= len(theta):
            raise ValueError(f"tau={tau} s needs 1 ≤ m ≤ {(len(theta) - 1) // 2} samples, got m={m}")
        d = theta[2 * m :] - 2.0 * theta[m:-m] + theta[: -2 * m]
        out.append(np.sqrt(np.mean(d * d, axis=0) / (2.0 * (m * dt_s) ** 2)))
    return np.array(out)
