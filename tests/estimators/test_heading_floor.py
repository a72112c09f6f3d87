"""Heading samples are fused with σ no smaller than ``EstimatorConfig.heading_sigma_floor_rad``."""

from __future__ import annotations

import math

import numpy as np
import pytest

from navfuse.estimators import create
from navfuse.estimators.base import EstimatorConfig
from navfuse.records import ImuSample

from conftest import ORIGIN


def _started(log, backend: str, **config):
    est = create(ORIGIN, EstimatorConfig(backend=backend, earth_rotation=False, **config))
    t0 = log.truth[0]
    est.initialize(float(t0["t"]), t0["p_ned"], t0["v_ned"], t0["q_nb"], np.diag([1.0] * 3 + [0.01] * 3 + [1e-4] * 3 + [1e-4] * 3 + [1e-6] * 3))
    for row in log.imu[1:201]:  # 1 s
        est.feed_imu(ImuSample(float(row["t"]), row["f_b"], row["omega_b"]))
    return est, log.truth[200]


def _yaw(q) -> float:
    w, x, y, z = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


@pytest.mark.parametrize("backend", ["eskf", "gtsam"])
def test_a_precise_heading_is_fused_at_the_floor_and_a_coarse_one_as_reported(turn_log, backend):
    assert EstimatorConfig().heading_sigma_floor_rad == 0.005
    est, row = _started(turn_log, backend)
    t, yaw = float(row["t"]), _yaw(row["q_nb"])
    precise = est.feed_heading(t, yaw, 1e-4)
    assert precise.fused
    assert precise.observation_variance[0] == pytest.approx(0.005**2)
    coarse = est.feed_heading(t, yaw, 0.02)
    assert coarse.observation_variance[0] == pytest.approx(0.02**2)


@pytest.mark.parametrize("backend", ["eskf", "gtsam"])
def test_floor_zero_fuses_the_reported_sigma(turn_log, backend):
    est, row = _started(turn_log, backend, heading_sigma_floor_rad=0.0)
    status = est.feed_heading(float(row["t"]), _yaw(row["q_nb"]), 1e-4)
    assert status.observation_variance[0] == pytest.approx(1e-8)
