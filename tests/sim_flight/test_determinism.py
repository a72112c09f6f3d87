"""Reproducibility: same seed → bit-identical logs; another seed → other noise; chunking changes nothing."""

import numpy as np
import pytest

from sim.flight import FlightSimulator, simulate
from sim_flight.helpers import edited_scenario

STREAMS = ("truth", "imu", "baro", "heading", "airspeed", "odometry")


@pytest.fixture(scope="module")
def seed1_twice():
    sc = edited_scenario(duration_s=20.0)  # consumer IMU, light turbulence, all sensors on
    return simulate(sc), simulate(sc)


def test_same_seed_gives_bit_identical_streams(seed1_twice):
    a, b = seed1_twice
    for name in STREAMS:
        assert len(getattr(a, name)) > 0
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name


def test_different_seed_gives_different_sensor_noise_and_turbulence(seed1_twice):
    a = seed1_twice[0]
    c = simulate(edited_scenario(duration_s=20.0, seed=2))
    imu_diff = np.abs(a.imu["omega_b"] - c.imu["omega_b"])
    assert np.mean(imu_diff > 0) > 0.9
    for name in ("baro", "heading", "airspeed", "odometry"):
        assert not np.array_equal(getattr(a, name), getattr(c, name)), name
    assert not np.array_equal(a.truth["p_ned"], c.truth["p_ned"])  # turbulence seed differs too


def test_stepping_in_odd_chunks_gives_the_same_log_as_one_call(seed1_twice):
    whole = seed1_twice[0]
    sim = FlightSimulator(edited_scenario(duration_s=20.0))
    chunks = [sim.step()]
    while not sim.done:
        chunks.append(sim.run_until(sim.t + 0.37))
    for name in STREAMS:
        stitched = np.concatenate([getattr(c, name) for c in chunks])
        assert stitched.tobytes() == getattr(whole, name).tobytes(), name


def test_step_returns_one_new_truth_and_imu_sample():
    sim = FlightSimulator(edited_scenario(duration_s=1.0))
    first = sim.step()  # the initial state and the first step
    second = sim.step()
    assert len(first.truth) == 2 and len(second.truth) == 1 and len(second.imu) == 1
    assert second.truth["t"][0] == pytest.approx(2 / 200.0)


def test_duration_that_is_not_a_whole_number_of_imu_periods_ends_on_the_last_whole_one():
    log = simulate(edited_scenario(duration_s=1.003))
    assert len(log.truth) == 201 and log.truth["t"][-1] == pytest.approx(1.0)
