"""Innovation-consistency monitor: does the configured noise fit the data?

A filter whose IMU noise is set too low claims a small covariance, its innovations are
larger than their predicted covariance ``S``, and the gate starts refusing good fixes — it
drifts without saying why. The normalised innovation squared ``NIS = yᵀ S⁻¹ y`` of a
consistent filter is χ²-distributed with the measurement's dimension ``k``; this monitor
keeps the NIS per degree of freedom of the last ``window`` gate-tested fixes (fused *and*
rejected: an over-optimistic filter rejects the very fixes that show it) and compares their
median with the χ²_k median per degree of freedom (0.693 for k = 2). The median, so that
the tenth of wrong matches a CVGL source produces does not decide.

``ratio = median(NIS/k) / (χ²_k median / k)``: ≈ 1 when the noise fits; above
``too_optimistic_ratio`` the configuration is too optimistic (state ``"too_optimistic"``), below
``too_pessimistic_ratio`` too pessimistic. With 20 fixes the median of χ²₂/2 lies within a
factor 0.55–1.6 of its value 9 times in 10, so the default factors 3 and 0.2 are rarely
crossed by a consistent filter. The estimator logs an ``EstimatorEvent`` on each change of
state (``"noise_too_optimistic"``, ``"noise_too_pessimistic"``, ``"noise_consistent"``).
"""

from __future__ import annotations

from collections import deque
from functools import lru_cache

import numpy as np


class NisMonitor:
    """Median-NIS consistency of one aiding source (see module doc)."""

    def __init__(self, window: int = 20, too_optimistic_ratio: float = 3.0, too_pessimistic_ratio: float = 0.2) -> None:
        self.window = int(window)
        self.too_optimistic_ratio = float(too_optimistic_ratio)
        self.too_pessimistic_ratio = float(too_pessimistic_ratio)
        self._nis_per_dof: deque[float] = deque(maxlen=self.window)
        self._dof: deque[int] = deque(maxlen=self.window)
        self.state = "unknown"

    def add(self, nis: float, dof: int) -> str | None:
        """Add one NIS (``yᵀS⁻¹y``, dimension ``dof``); returns the new state when it changed."""
        if not (np.isfinite(nis) and dof > 0):
            return None
        self._nis_per_dof.append(float(nis) / dof)
        self._dof.append(int(dof))
        if len(self._nis_per_dof) < self.window:
            return None
        r = self.ratio
        state = ("too_optimistic" if r > self.too_optimistic_ratio
                 else "too_pessimistic" if r < self.too_pessimistic_ratio else "consistent")
        if state != self.state:
            self.state = state
            return state
        return None

    @property
    def ratio(self) -> float:
        """Median NIS per dof over the window, divided by the χ² median per dof (nan until full)."""
        if len(self._nis_per_dof) < self.window:
            return float("nan")
        k = int(np.median(self._dof))
        return float(np.median(self._nis_per_dof) / (_chi2_median(k) / k))


@lru_cache(maxsize=64)
def _chi2_median(dof: int) -> float:
    """χ²_dof median (cached, asked once per fix): ``scipy.stats.chi2.median(dof)``, which is its
    ``ppf(0.5, dof)`` — :func:`~navfuse.estimators.base.chi2_threshold` at 0.5, equal to the bit
    without importing scipy.stats (≈ 0.8 s at start-up)."""
    from navfuse.estimators.base import chi2_threshold

    return chi2_threshold(dof, 0.5)
