"""IMU error model: Allan deviation, bias random walk, presets, chunk invariance, ideal grade."""

import dataclasses
import math

import numpy as np
import pytest

from sim.sensors.allan import allan_deviation
from sim.sensors.imu import IMU_GRADES, ImuModel, ImuSpec, ImuTriadSpec

G0 = 9.80665


def _static_imu(spec: ImuSpec, rate_hz: float, duration_s: float, seed: int = 7) -> np.ndarray:
    n = int(duration_s * rate_hz)
    model = ImuModel(spec, rate_hz, np.random.SeedSequence(seed))
    f_b = np.tile([0.0, 0.0, -G0], (n, 1))
    return model.measure(np.arange(n) / rate_hz, f_b, np.zeros((n, 3)))


def _expected_adev_1s(triad: ImuTriadSpec, dt_s: float) -> float:
    """White noise (plus rounding, LSB²·Δt/12 as a density) and bias random walk at τ = 1 s."""
    white_sq = triad.noise_density**2 + triad.lsb**2 * dt_s / 12.0
    return math.sqrt(white_sq + triad.bias_random_walk**2 / 3.0)


@pytest.mark.parametrize("grade", ["consumer", "tactical"])
def test_allan_deviation_at_1s_matches_the_grade_within_10_percent(grade):
    spec = IMU_GRADES[grade]
    out = _static_imu(spec, 200.0, 1200.0)
    for field, triad in (("omega_b", spec.gyro), ("f_b", spec.accel)):
        adev = allan_deviation(out[field], 1 / 200.0, [1.0])[0]
        expected = _expected_adev_1s(triad, 1 / 200.0)
        assert np.all(np.abs(adev / expected - 1.0) < 0.10), (field, adev, expected)


def test_white_noise_alone_gives_allan_deviation_sigma_over_sqrt_tau():
    density = 1.6968e-4  # EuRoC ADIS16448 gyro, rad/s/√Hz
    triad = ImuTriadSpec(density, 0.0, 0.0, 0.0, 0.0, 0.0, math.inf)
    out = _static_imu(ImuSpec("white", triad, triad), 200.0, 1200.0)
    adev = allan_deviation(out["omega_b"], 1 / 200.0, [1.0, 10.0])
    np.testing.assert_allclose(adev[0], density / 1.0, rtol=0.10)
    np.testing.assert_allclose(adev[1], density / math.sqrt(10.0), rtol=0.10)


def test_bias_random_walk_gives_slope_one_half_at_long_tau():
    walk = 1e-3  # rad/s²/√Hz, large so it dominates from τ ≈ 1 s
    triad = ImuTriadSpec(1e-4, walk, 0.0, 0.0, 0.0, 0.0, math.inf)
    out = _static_imu(ImuSpec("walk", triad, triad), 10.0, 20000.0)
    taus = np.array([20.0, 200.0])
    adev = allan_deviation(out["omega_b"], 0.1, taus).mean(axis=1)
    slope = math.log(adev[1] / adev[0]) / math.log(taus[1] / taus[0])
    assert abs(slope - 0.5) < 0.06
    np.testing.assert_allclose(adev, walk * np.sqrt(taus / 3.0), rtol=0.15)


def test_ideal_grade_output_equals_the_truth_exactly():
    rng = np.random.default_rng(3)
    f_b, omega = rng.normal(size=(500, 3)), rng.normal(size=(500, 3))
    out = ImuModel(IMU_GRADES["ideal"], 200.0, np.random.SeedSequence(1)).measure(np.arange(500) / 200, f_b, omega)
    assert np.array_equal(out["f_b"], f_b) and np.array_equal(out["omega_b"], omega)


def test_output_is_the_same_whether_produced_in_one_block_or_many():
    spec = IMU_GRADES["consumer"]
    rng = np.random.default_rng(0)
    n = 1000
    t, f_b, omega = np.arange(n) / 200, rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    whole = ImuModel(spec, 200.0, np.random.SeedSequence(5)).measure(t, f_b, omega)
    model = ImuModel(spec, 200.0, np.random.SeedSequence(5))
    parts = np.concatenate([model.measure(t[a:b], f_b[a:b], omega[a:b]) for a, b in [(0, 1), (1, 333), (333, n)]])
    assert whole.tobytes() == parts.tobytes()


def test_outputs_are_quantized_to_the_lsb():
    spec = IMU_GRADES["consumer"]
    out = _static_imu(spec, 200.0, 5.0)
    for field, triad in (("omega_b", spec.gyro), ("f_b", spec.accel)):
        counts = out[field] / triad.lsb
        assert np.max(np.abs(counts - np.round(counts))) < 1e-6


def test_turn_on_bias_spread_over_seeds_matches_its_sigma():
    spec = IMU_GRADES["consumer"]
    biases = np.array([ImuModel(spec, 200.0, np.random.SeedSequence(s)).gyro.turn_on_bias for s in range(400)])
    np.testing.assert_allclose(biases.std(), spec.gyro.turn_on_bias_sigma, rtol=0.1)


def test_grade_presets_carry_the_datasheet_white_noise_densities():
    assert IMU_GRADES["consumer"].gyro.noise_density == pytest.approx(math.radians(0.005))  # MPU-6000
    assert IMU_GRADES["consumer"].accel.noise_density == pytest.approx(400e-6 * G0, rel=0.01)
    assert dataclasses.astuple(IMU_GRADES["tactical"].gyro)[:2] == (1.6968e-4, 1.9393e-5)  # EuRoC
    assert dataclasses.astuple(IMU_GRADES["tactical"].accel)[:2] == (2.0e-3, 3.0e-3)


def test_bias_history_records_the_total_bias_once_per_second():
    spec = IMU_GRADES["consumer"]
    model = ImuModel(spec, 200.0, np.random.SeedSequence(4))
    n = 200 * 10
    t = np.arange(n) / 200.0
    out = model.measure(t, np.zeros((n, 3)), np.zeros((n, 3)))
    history = np.array(model.bias_history)
    assert history.shape == (10, 7) and np.allclose(history[:, 0], np.arange(10.0))
    # with zero input the output is the bias plus white noise (and rounding): compare 1-s means
    mean_gyro = out["omega_b"].reshape(10, 200, 3).mean(axis=1)
    np.testing.assert_allclose(mean_gyro, history[:, 1:4], atol=5 * spec.gyro.noise_density)
