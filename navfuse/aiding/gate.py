"""The χ² innovation gate and the aid-status record it fills (PX4 EKF2's pattern)."""

from __future__ import annotations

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
    HP = m.H @ P
    HPHt = HP @ m.H.T
    S = HPHt + m.R
    S_gate = S if m.R_gate is None else HPHt + m.R_gate
    y = m.y
    try:
        nis = float(y @ np.linalg.solve(S_gate, y))
    except np.linalg.LinAlgError:
        return float("inf"), S, S_gate
    if not np.isfinite(nis):
        return float("inf"), S, S_gate
    return nis / _threshold(len(y), probability), S, S_gate


def nominal_status(m: Measurement, S: np.ndarray, test_ratio: float, fused: bool, reason: str = "") -> AidStatus:
    """The :class:`AidStatus` of one update (per-axis variances from the diagonals)."""
    return AidStatus(
        t=m.t,
        source=m.source,
        observation=np.array(m.z, dtype=float),
        observation_variance=np.diag(m.R).copy(),
        innovation=np.array(m.y, dtype=float),
        innovation_variance=np.diag(S).copy(),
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
