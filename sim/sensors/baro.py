"""Barometric altimeter: altitude (m, positive up, same datum as the origin's ``h_m``).

``alt = h_true + b_on + b_rw(t) + n``: white noise ``noise_m`` (1σ per sample), a
turn-on offset (1σ ``turn_on_bias_m``: QNH error, static-port position error) and a
slow drift modelled as a random walk ``σ_b √Δt`` per sample (weather, temperature).
"""

from __future__ import annotations

import math

import numpy as np

from navfuse.records import BARO_DTYPE
from sim.sensors._schedule import SampleSchedule


class BaroModel:
    def __init__(self, config, seed_seq: np.random.SeedSequence) -> None:
        self.config = config
        self.schedule = SampleSchedule(config.rate_hz)
        const_ss, white_ss, walk_ss = seed_seq.spawn(3)
        self.turn_on_bias_m = config.turn_on_bias_m * float(np.random.default_rng(const_ss).standard_normal())
        self._white_rng = np.random.default_rng(white_ss)
        self._walk_rng = np.random.default_rng(walk_ss)
        self._walk_m = 0.0
        self._walk_step_m = config.bias_random_walk_m_per_sqrt_s * math.sqrt(1.0 / config.rate_hz)

    def measure(self, truth: np.ndarray) -> np.ndarray:
        """Baro rows for the truth block ``truth`` (``TRUTH_DTYPE``)."""
        idx = self.schedule.indices(truth["t"])
        if len(idx) == 0:  # small chunks (closed loop) mostly hold no sample of a slow sensor
            return np.zeros(0, dtype=BARO_DTYPE)
        n = len(idx)
        steps = self._walk_step_m * self._walk_rng.standard_normal(n)
        walk = np.cumsum(np.concatenate([[self._walk_m], steps]))[1:]  # bit-identical however chunked
        if n:
            self._walk_m = float(walk[-1])
        out = np.zeros(n, dtype=BARO_DTYPE)
        out["t"] = truth["t"][idx]
        noise = self.config.noise_m * self._white_rng.standard_normal(n)
        out["alt_m"] = truth["alt_m"][idx] + self.turn_on_bias_m + walk + noise
        out["sigma_m"] = self.config.noise_m
        return out
