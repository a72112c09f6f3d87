"""Which truth samples a slower sensor samples: sample k is taken at the first truth time ≥ k/rate."""

from __future__ import annotations

import numpy as np

_EPS_S = 1e-9


class SampleSchedule:
    """Stateful sampler of a ``rate_hz`` sensor over consecutive blocks of truth times.

    Across blocks the selection is the same as over the whole stream at once, so a
    flight flown in chunks gives the same sensor stream as one flown in one go.
    """

    def __init__(self, rate_hz: float) -> None:
        self.rate_hz = float(rate_hz)
        self._next_k = 0

    def indices(self, t: np.ndarray) -> np.ndarray:
        """Indices into this block's truth times ``t`` (s, increasing) where a sample falls."""
        if len(t) == 0:
            return np.zeros(0, dtype=np.int64)
        k_last = int(np.floor((t[-1] + _EPS_S) * self.rate_hz))
        if k_last < self._next_k:
            return np.zeros(0, dtype=np.int64)
        ks = np.arange(self._next_k, k_last + 1)
        idx = np.searchsorted(t, ks / self.rate_hz - _EPS_S, side="left")
        self._next_k = k_last + 1
        return np.unique(idx[idx < len(t)])
