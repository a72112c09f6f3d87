"""Pitot-static true airspeed (m/s): ``v = (1 + s) · v_true + n``, clipped at 0.

``s`` (1σ ``scale_factor_sigma``, drawn once) stands for calibration/position error,
``n`` for white noise (``noise_mps`` 1σ per sample).
"""

from __future__ import annotations

import numpy as np

from navfuse.records import AIRSPEED_DTYPE
from sim.sensors._schedule import SampleSchedule


class AirspeedModel:
    def __init__(self, config, seed_seq: np.random.SeedSequence) -> None:
        self.config = config
        self.schedule = SampleSchedule(config.rate_hz)
        const_ss, white_ss = seed_seq.spawn(2)
        self.scale_error = config.scale_factor_sigma * float(np.random.default_rng(const_ss).standard_normal())
        self._white_rng = np.random.default_rng(white_ss)

    def measure(self, truth: np.ndarray) -> np.ndarray:
        idx = self.schedule.indices(truth["t"])
        if len(idx) == 0:  # small chunks (closed loop) mostly hold no sample of a slow sensor
            return np.zeros(0, dtype=AIRSPEED_DTYPE)
        out = np.zeros(len(idx), dtype=AIRSPEED_DTYPE)
        out["t"] = truth["t"][idx]
        noise = self.config.noise_mps * self._white_rng.standard_normal(len(idx))
        out["airspeed_mps"] = np.maximum((1.0 + self.scale_error) * truth["airspeed_mps"][idx] + noise, 0.0)
        out["sigma_mps"] = self.config.noise_mps
        return out
