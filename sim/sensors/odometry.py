"""Optical-flow odometry: ground-relative velocity in body FRD (m/s), noise ∝ height.

A downward optical-flow sensor measures the angular rate of the ground texture; scaled
by the height above ground (rangefinder) it gives velocity over ground. Its error is an
angular-rate error times the height, so ``σ_v = max(flow_noise_rad_s · h_agl, min_noise_mps)``
on each axis (the vertical axis, from the rangefinder's rate, uses the same figure).
``v_b = R_bn v_ned + σ_v · n``.
"""

from __future__ import annotations

import numpy as np

from navfuse.records import ODOMETRY_DTYPE
from sim.sensors._schedule import SampleSchedule


def rotation_matrix_nb(q_nb: np.ndarray) -> np.ndarray:
    """Body→NED rotation matrices ``[..., 3, 3]`` of quaternions ``[..., 4]`` (w, x, y, z)."""
    w, x, y, z = np.moveaxis(np.asarray(q_nb, dtype=float), -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


class OdometryModel:
    def __init__(self, config, seed_seq: np.random.SeedSequence) -> None:
        self.config = config
        self.schedule = SampleSchedule(config.rate_hz)
        self._white_rng = np.random.default_rng(seed_seq)

    def measure(self, truth: np.ndarray) -> np.ndarray:
        idx = self.schedule.indices(truth["t"])
        if len(idx) == 0:  # small chunks (closed loop) mostly hold no sample of a slow sensor
            return np.zeros(0, dtype=ODOMETRY_DTYPE)
        rows = truth[idx]
        r_nb = rotation_matrix_nb(rows["q_nb"])
        v_b_true = np.einsum("nji,nj->ni", r_nb, rows["v_ned"])  # R_bn = R_nbᵀ
        sigma = np.maximum(self.config.flow_noise_rad_s * np.maximum(rows["h_agl_m"], 0.0), self.config.min_noise_mps)
        out = np.zeros(len(idx), dtype=ODOMETRY_DTYPE)
        out["t"] = rows["t"]
        out["v_b"] = v_b_true + sigma[:, None] * self._white_rng.standard_normal((len(idx), 3))
        out["sigma_mps"] = np.repeat(sigma[:, None], 3, axis=1)
        return out
