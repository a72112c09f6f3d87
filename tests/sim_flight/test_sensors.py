"""Baro, heading, airspeed and odometry streams: rates, noise levels, switching off."""

import math

import numpy as np
import pytest

from navfuse.records import FlightLog
from sim.flight import simulate
from sim.sensors.mag import wrap_pi, yaw_from_q_nb
from sim.sensors.odometry import rotation_matrix_nb
from sim_flight.helpers import edited_scenario


@pytest.fixture(scope="module")
def log60():
    return simulate(edited_scenario(duration_s=60.0))


def _truth_at(log, t):
    idx = np.searchsorted(log.truth["t"], t - 1e-9)
    return log.truth[idx]


def test_streams_have_their_configured_rates(log60):
    counts = {name: len(getattr(log60, name)) for name in ("truth", "imu", "baro", "heading", "airspeed", "odometry")}
    assert counts == {"truth": 12001, "imu": 12001, "baro": 1501, "heading": 601, "airspeed": 601, "odometry": 601}
    assert np.allclose(np.diff(log60.baro["t"]), 1 / 25.0)


def test_baro_error_is_offset_plus_white_noise_of_the_configured_size(log60):
    err = log60.baro["alt_m"] - _truth_at(log60, log60.baro["t"])["alt_m"]
    noise = np.diff(err) / math.sqrt(2.0)  # the offset and slow walk cancel in differences
    assert np.std(noise) == pytest.approx(0.5, rel=0.1)
    bias = log60.metadata["sensor_constants_truth"]["baro"]["turn_on_bias_m"]
    assert np.mean(err) == pytest.approx(bias, abs=0.3)
    assert np.all(log60.baro["sigma_m"] == 0.5)


def test_heading_is_wrapped_true_yaw_with_its_bias_and_noise(log60):
    yaw_true = yaw_from_q_nb(_truth_at(log60, log60.heading["t"])["q_nb"])
    err = wrap_pi(log60.heading["yaw_rad"] - yaw_true)
    bias = log60.metadata["sensor_constants_truth"]["heading"]["bias_rad"]
    assert np.mean(err) == pytest.approx(bias, abs=0.003)
    assert np.std(err) == pytest.approx(math.radians(1.0), rel=0.15)
    assert np.all((log60.heading["yaw_rad"] > -math.pi) & (log60.heading["yaw_rad"] <= math.pi))


def test_wrap_pi_maps_minus_pi_to_plus_pi():
    np.testing.assert_allclose(wrap_pi(np.array([-math.pi, 3 * math.pi, 0.5])), [math.pi, math.pi, 0.5])


def test_odometry_is_body_frame_ground_velocity_with_noise_proportional_to_height(log60):
    rows = _truth_at(log60, log60.odometry["t"])
    v_b_true = np.einsum("nji,nj->ni", rotation_matrix_nb(rows["q_nb"]), rows["v_ned"])
    err = log60.odometry["v_b"] - v_b_true
    expected_sigma = 0.005 * rows["h_agl_m"]  # flow noise 0.005 rad/s × ~200 m ≈ 1 m/s
    np.testing.assert_allclose(log60.odometry["sigma_mps"][:, 0], expected_sigma)
    assert np.std(err / expected_sigma[:, None]) == pytest.approx(1.0, rel=0.1)
    assert np.mean(v_b_true[:, 0]) > 25.0  # forward flight shows up on body x


def test_airspeed_tracks_true_airspeed_with_scale_error_and_noise(log60):
    rows = _truth_at(log60, log60.airspeed["t"])
    scale = log60.metadata["sensor_constants_truth"]["airspeed"]["scale_error"]
    err = log60.airspeed["airspeed_mps"] - (1 + scale) * rows["airspeed_mps"]
    assert np.std(err) == pytest.approx(0.5, rel=0.15) and abs(np.mean(err)) < 0.1


def test_switched_off_sensors_give_empty_streams_and_the_log_still_saves(tmp_path):
    sc = edited_scenario(
        duration_s=2.0,
        sensors__baro__enabled=False,
        sensors__heading__enabled=False,
        sensors__airspeed__enabled=False,
        sensors__odometry__enabled=False,
        sensors__imu__enabled=False,
    )
    log = simulate(sc)
    assert len(log.truth) == 401
    assert all(len(getattr(log, n)) == 0 for n in ("imu", "baro", "heading", "airspeed", "odometry"))
    back = FlightLog.load(log.save(tmp_path / "flight.npz"))
    assert back.truth.tobytes() == log.truth.tobytes() and len(back.imu) == 0
