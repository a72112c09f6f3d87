"""The reset-to-fixes rule both backends apply (:class:`~navfuse.estimators.base.ResetConfig`).

Consecutive gate rejections of fixes are remembered with their innovations. When
``after_rejections`` of them span at least ``min_span_s`` seconds and their innovations
agree within ``consistency_m`` of their mean — the estimate, not the fixes, is off — the
backend shifts its horizontal position by the mean innovation (m, NE) and takes the mean
fix covariance as its position covariance, like an autopilot's position reset.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from navfuse.estimators.base import ResetConfig
from navfuse.records import AidStatus


@dataclass(frozen=True)
class FixReset:
    """A due reset: ``shift_ne`` (m) to add to the position, ``R_ne`` (m²) its new covariance."""

    shift_ne: np.ndarray
    R_ne: np.ndarray
    detail: str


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
        mean = innovations.mean(axis=0)
        if np.max(np.linalg.norm(innovations - mean, axis=1)) > self.rule.consistency_m:
            return None
        R_mean = np.mean([item[2] for item in self._rejected], axis=0)
        self._rejected.clear()
        detail = (f"{self.rule.after_rejections} fixes rejected over {span_s:.1f} s agreed; "
                  f"shifted {float(np.hypot(*mean)):.1f} m")
        return FixReset(mean, R_mean, detail)
