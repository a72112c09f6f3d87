"""The perfect-attitude filter of ``benchmarks/fusion_bound.py --flight-seeds``: a study's own
measurements through a linear filter told the attitude."""

from __future__ import annotations

import dataclasses
import importlib.util
from pathlib import Path

import numpy as np
import pytest

from navfuse.estimators.base import EstimatorConfig
from navfuse.fixsources.parametric import ParametricFixConfig
from navfuse.metrics import study_metrics
from navfuse.runner import StudyConfig, run_study
from sim.sensors.odometry import rotation_matrix_nb

from conftest import coordinated_turn_log

_spec = importlib.util.spec_from_file_location(
    "fusion_bound", Path(__file__).resolve().parents[2] / "benchmarks" / "fusion_bound.py")
bound = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bound)


@pytest.fixture(scope="module")
def noisy_turn():
    """120 s coordinated turn, consumer-grade IMU noise and a 20 mg accelerometer bias, odometry and baro
    with the white noise they report (0.1 m/s, 0.5 m); 1 Hz fixes σ 5 m with 10 % outliers, one 20 s
    dropout; the ESKF study on it."""
    rng = np.random.default_rng(4)
    log = coordinated_turn_log(rng=rng, imu_noise=(3.9e-3, 8.7e-5), accel_bias=(0.2, -0.1, 0.0))
    log.odometry["v_b"] += rng.normal(0.0, 0.1, log.odometry["v_b"].shape)
    log.baro["alt_m"] += rng.normal(0.0, 0.5, len(log.baro))
    config = StudyConfig(
        estimator=EstimatorConfig(earth_rotation=False), gnss_denied_from_s=30.0,
        fixes=ParametricFixConfig(rate_hz=1.0, sigma_m=5.0, outlier_probability=0.1, dropouts=[(60.0, 80.0)], seed=5),
    )
    return log, config, run_study(config, flight_log=log)


def test_told_the_true_attitude_it_is_no_worse_than_its_covariance_and_beats_the_eskf(noisy_turn):
    log, config, study = noisy_turn
    rmse, expected = bound.perfect_attitude_filter(log, study, config)
    # not overconfident (its σ also carries the consumer grade's bias random walk, which this
    # log's constant bias lacks, so it may well be pessimistic: 0.17 m against 0.36 m here)
    assert rmse < 1.5 * expected
    assert rmse < 0.5  # odometry σ 0.1 m/s at 10 Hz: decimetres
    assert rmse < study_metrics(study)["fused"]["horizontal_rmse_m"]


def test_a_wrong_attitude_costs_accuracy(noisy_turn):
    """The same measurements with the attitude 20 mrad off in yaw: odometry rotated into NED by the
    wrong heading drifts 0.8 m/s across track at 40 m/s, which the 1 Hz σ 5 m fixes cannot hide."""
    log, config, study = noisy_turn
    rmse_true, _ = bound.perfect_attitude_filter(log, study, config)
    c, s = np.cos(0.02), np.sin(0.02)
    yaw_error = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    R_wrong = yaw_error @ rotation_matrix_nb(log.truth["q_nb"])
    rmse_wrong, _ = bound.perfect_attitude_filter(log, study, config, R_nb=R_wrong)
    assert rmse_wrong > 1.0
    assert rmse_wrong > 5.0 * rmse_true


def test_truth_and_imu_must_share_their_sample_times(noisy_turn):
    log, config, study = noisy_turn
    shifted = log.imu.copy()
    shifted["t"] = shifted["t"] + 1e-3
    with pytest.raises(ValueError, match="share them"):
        bound.perfect_attitude_filter(dataclasses.replace(log, imu=shifted), study, config)
