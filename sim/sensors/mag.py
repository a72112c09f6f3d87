"""Magnetometer-derived heading: true yaw (rad, in (−π, π]) with noise and a constant bias.

``yaw = wrap(ψ_true + b + n)``; ``b`` (1σ ``turn_on_bias_rad``) stands for the residual
declination and hard/soft-iron error after calibration, ``n`` for white noise
(``noise_rad`` 1σ per sample). ``sigma_rad`` reports the white-noise 1σ.
"""

from __future__ import annotations

import numpy as np

from navfuse.records import HEADING_DTYPE
from sim.sensors._schedule import SampleSchedule


def wrap_pi(angle_rad: np.ndarray) -> np.ndarray:
    """Wrap angles to (−π, π]."""
    wrapped = np.mod(np.asarray(angle_rad) + np.pi, 2.0 * np.pi) - np.pi
    return np.where(wrapped == -np.pi, np.pi, wrapped)


def yaw_from_q_nb(q_nb: np.ndarray) -> np.ndarray:
    """ZYX yaw (rad) of body→NED quaternions ``[..., 4]`` (w, x, y, z)."""
    w, x, y, z = np.moveaxis(np.asarray(q_nb), -1, 0)
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class HeadingModel:
    def __init__(self, config, seed_seq: np.random.SeedSequence) -> None:
        self.config = config
        self.schedule = SampleSchedule(config.rate_hz)
        const_ss, white_ss = seed_seq.spawn(2)
        self.bias_rad = config.turn_on_bias_rad * float(np.random.default_rng(const_ss).standard_normal())
        self._white_rng = np.random.default_rng(white_ss)

    def measure(self, truth: np.ndarray) -> np.ndarray:
        idx = self.schedule.indices(truth["t"])
        if len(idx) == 0:  # small chunks (closed loop) mostly hold no sample of a slow sensor
            return np.zeros(0, dtype=HEADING_DTYPE)
        out = np.zeros(len(idx), dtype=HEADING_DTYPE)
        out["t"] = truth["t"][idx]
        noise = self.config.noise_rad * self._white_rng.standard_normal(len(idx))
        out["yaw_rad"] = wrap_pi(yaw_from_q_nb(truth["q_nb"][idx]) + self.bias_rad + noise)
        out["sigma_rad"] = self.config.noise_rad
        return out
