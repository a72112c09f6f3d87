"""The reset-to-fixes rule both backends apply (:class:`~navfuse.estimators.base.ResetConfig`).

Consecutive gate rejections of fixes are remembered with their innovations. When
``after_rejections`` of them span at least ``min_span_s`` seconds and their innovations
agree within ``consistency_m`` of their mean — the estimate, not the fixes, is off — the
backend shifts its horizontal position by the mean innovation (m, NE) and takes the mean
fix covariance as its position covariance, like an autopilot's position reset.

When they do not agree as a constant but do agree with a straight line in time (within
``consistency_m`` of a least-squares fit ``a + b·(t − t_last)``), the estimate's *velocity*
is off too — after a long dead-reckoning stretch, or a reset that kept a drifted velocity,
the innovations of good fixes drift at tens of m/s and never agree as a constant (measured:
the factor graph without odometry then lost the track on 2 of 20 seeds). The reset then
also shifts the velocity by ``b`` (m/s, NE) with the fit's covariance, and the position by
the line's value at the backend's time.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from navfuse.estimators.base import ResetConfig
from navfuse.records import AidStatus


@dataclass(frozen=True)
class FixReset:
    """A due reset: ``shift_ne`` (m) to add to the position at ``t_ref``, ``R_ne`` (m²) its new
    covariance; ``shift_v_ne`` (m/s) to add to the velocity and ``R_v_ne`` (m²/s²) its
    covariance — zero and None when the velocity is kept. A backend at time ``t`` shifts the
    position by ``shift_ne + shift_v_ne·(t − t_ref)``."""

    shift_ne: np.ndarray
    R_ne: np.ndarray
    detail: str
    t_ref: float = 0.0
    shift_v_ne: np.ndarray = field(default_factory=lambda: np.zeros(2))
    R_v_ne: np.ndarray | None = None

    def position_shift_at(self, t: float) -> np.ndarray:
        return self.shift_ne + self.shift_v_ne * (float(t) - self.t_ref)


class FixResetRule:
    """Watches the fix gate decisions and says when a reset to the fixes is due."""

    def __init__(self, rule: ResetConfig) -> None:
        self.rule = rule
        self._rejected: deque[tuple[float, np.ndarray, np.ndarray]] = deque(maxlen=rule.after_rejections)

    def clear(self) -> None:
        self._rejected.clear()

    def observe(self, status: AidStatus, t: float, innovation_ne: np.ndarray, R_ne: np.ndarray) -> FixReset | None:
        """Feed one fix's gate decision (innovation m, NE; covariance m²); a :class:`FixReset` when due.

        A fused fix ends the run of rejections; a fix refused for another reason than the
        gate (bad input, stale) neither counts nor ends it. The run is cleared once a reset
        is returned.
        """
        if status.fused:
            self._rejected.clear()
            return None
        if status.reason != "gate":
            return None
        self._rejected.append((float(t), np.array(innovation_ne[:2], dtype=float), np.array(R_ne[:2, :2], dtype=float)))
        if len(self._rejected) < self.rule.after_rejections:
            return None
        times = [item[0] for item in self._rejected]
        span_s = times[-1] - times[0]
        if span_s < self.rule.min_span_s:
            return None
        innovations = np.array([item[1] for item in self._rejected])
        R_mean = np.mean([item[2] for item in self._rejected], axis=0)
        mean = innovations.mean(axis=0)
        if np.max(np.linalg.norm(innovations - mean, axis=1)) <= self.rule.consistency_m:
            self._rejected.clear()
            detail = (f"{self.rule.after_rejections} fixes rejected over {span_s:.1f} s agreed; "
                      f"shifted {float(np.hypot(*mean)):.1f} m")
            return FixReset(mean, R_mean, detail, t_ref=times[-1])
        dt = np.array(times) - times[-1]
        A = np.column_stack([np.ones_like(dt), dt])
        coef, *_ = np.linalg.lstsq(A, innovations, rcond=None)  # rows: value at t_last, drift (m/s)
        if np.max(np.linalg.norm(innovations - A @ coef, axis=1)) > self.rule.consistency_m:
            return None
        cov_coef = np.linalg.inv(A.T @ A)  # × the fix covariance: the fit's covariance per axis
        self._rejected.clear()
        detail = (f"{self.rule.after_rejections} fixes rejected over {span_s:.1f} s agreed on a drift of "
                  f"{float(np.hypot(*coef[1])):.1f} m/s; shifted {float(np.hypot(*coef[0])):.1f} m and the velocity")
        return FixReset(coef[0], R_mean * cov_coef[0, 0], detail, t_ref=times[-1], shift_v_ne=coef[1],
                        R_v_ne=R_mean * cov_coef[1, 1])
