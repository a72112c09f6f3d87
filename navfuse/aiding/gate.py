"""The χ² innovation gate and the aid-status record it fills (PX4 EKF2's pattern)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from navfuse.records import AidStatus

#: Error-state size and block offsets (order of NavEstimate.cov).
N_ERR = 15
P_IDX, V_IDX, TH_IDX, BA_IDX, BG_IDX = 0, 3, 6, 9, 12


@dataclass(frozen=True)
class Measurement:
    """One linearised measurement: ``z ≈ h + H·δx + noise(R)``.

    ``z``: observation (k,), ``R``: its covariance (k×k) as fused, ``h``: the prediction
    from the nominal state (k,), ``H``: Jacobian w.r.t. the 15-state error (k×15).
    ``innovation`` overrides ``z − h`` where the difference needs wrapping (angles).
    ``R_gate``: covariance the gate tests against (defaults to ``R``; fixes gate on
    their *reported* covariance and fuse at the confidence-inflated one).
    """

    source: str
    t: float
    z: np.ndarray
    R: np.ndarray
    h: np.ndarray
    H: np.ndarray
    innovation: np.ndarray | None = None
    R_gate: np.ndarray | None = None

    @property
    def y(self) -> np.ndarray:
        return self.z - self.h if self.innovation is None else self.innovation


def _solve_error_state():
    """The floating-point error state ``numpy.linalg.solve`` runs its LAPACK gufunc under (a
    singular matrix raises ``LinAlgError``), or None where this numpy keeps it elsewhere."""
    try:
        from numpy._core.umath import _extobj_contextvar
        from numpy.linalg import _umath_linalg
        from numpy.linalg._linalg import _raise_linalgerror_singular
    except ImportError:
        return None
    with np.errstate(call=_raise_linalgerror_singular, invalid="call", over="ignore", divide="ignore", under="ignore"):
        extobj = _extobj_contextvar.get()
    return _extobj_contextvar, extobj, _umath_linalg.solve1, _umath_linalg.solve


_SOLVE = _solve_error_state()


def solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``numpy.linalg.solve(a, b)`` for a float64 ``a`` (k×k) and ``b`` ((k,) or (k, n)): the same
    LAPACK gufunc (``_umath_linalg.solve1`` / ``solve``, signature ``dd->d``) under the same error
    state — the same doubles, ``LinAlgError("Singular matrix")`` on a singular ``a`` — without the
    wrapper's per-call type handling (≈ 4 µs of 6 on a 1×1; the filters solve ~100 times per
    simulated second). Anything else goes through ``numpy.linalg.solve``."""
    if (_SOLVE is None or type(a) is not np.ndarray or type(b) is not np.ndarray or a.dtype.char != "d"
            or b.dtype.char != "d" or a.ndim != 2 or a.shape[0] != a.shape[1] or not 1 <= b.ndim <= 2):
        return np.linalg.solve(a, b)
    var, extobj, solve1, solve2 = _SOLVE
    token = var.set(extobj)
    try:
        return (solve1 if b.ndim == 1 else solve2)(a, b, signature="dd->d")
    finally:
        var.reset(token)


@lru_cache(maxsize=64)
def _threshold(dof: int, probability: float) -> float:
    from navfuse.estimators.base import chi2_threshold

    return chi2_threshold(dof, probability)


def gate_measurement(m: Measurement, P: np.ndarray, probability: float) -> tuple[float, np.ndarray, np.ndarray]:
    """χ² test of ``m`` against the error covariance ``P`` (15×15).

    Returns ``(test_ratio, S, S_gate)``: ``test_ratio = yᵀ S_gate⁻¹ y / χ²_k(probability)``
    (> 1 → reject), ``S = H P Hᵀ + R`` (used for the update) and ``S_gate`` with
    ``R_gate``. A singular ``S_gate`` gives ``test_ratio = inf``.
    """
    H = m.H
    HPHt = (H @ P) @ H.T
    S = HPHt + m.R
    S_gate = S if m.R_gate is None else HPHt + m.R_gate
    y = m.y
    try:
        nis = float(y @ solve(S_gate, y))
    except np.linalg.LinAlgError:
        return float("inf"), S, S_gate
    if not math.isfinite(nis):
        return float("inf"), S, S_gate
    return nis / _threshold(len(y), probability), S, S_gate


def nominal_status(m: Measurement, S: np.ndarray, test_ratio: float, fused: bool, reason: str = "") -> AidStatus:
    """The :class:`AidStatus` of one update (per-axis variances from the diagonals)."""
    return AidStatus(
        t=m.t,
        source=m.source,
        observation=np.array(m.z, dtype=float),
        observation_variance=np.asarray(m.R).diagonal().copy(),  # np.diag of the 2-D matrix, without its wrapper
        innovation=np.array(m.y, dtype=float),
        innovation_variance=np.asarray(S).diagonal().copy(),
        test_ratio=float(test_ratio),
        fused=fused,
        reason=reason,
    )


def rejected_input(t: float, source: str, observation, reason: str) -> AidStatus:
    """Status of a measurement skipped before any update (bad input, stale, diverged …)."""
    obs = np.atleast_1d(np.asarray(observation, dtype=float))
    nan = np.full(obs.shape, np.nan)
    return AidStatus(
        t=float(t), source=source, observation=obs, observation_variance=nan, innovation=nan,
        innovation_variance=nan, test_ratio=float("nan"), fused=False, reason=reason,
    )
