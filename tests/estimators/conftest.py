"""Shared test data: an exact analytic flight (a steady coordinated turn) as a FlightLog.

The specific force and body rates are computed in closed form from the trajectory with
the filter's own gravity model and no Earth rotation, so a noise-free filter configured
with ``earth_rotation=False`` should reproduce the truth up to integration error.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from navfuse.estimators.eskf import gravity_ned, rot_to_quat
from navfuse.records import (
    AIRSPEED_DTYPE, BARO_DTYPE, HEADING_DTYPE, IMU_DTYPE, ODOMETRY_DTYPE, TRUTH_DTYPE, FlightLog, GeoOrigin,
)

ORIGIN = GeoOrigin(60.17, 24.94, 20.0)


def _rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _rot_x(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def coordinated_turn_log(
    duration_s: float = 120.0, imu_rate_hz: float = 200.0, speed_mps: float = 40.0, radius_m: float = 800.0,
    height_m: float = 200.0, aid_rate_hz: float = 10.0, rng: np.random.Generator | None = None,
    imu_noise: tuple[float, float] = (0.0, 0.0), accel_bias: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> FlightLog:
    """A level circle flown at constant speed and bank; IMU exact unless ``imu_noise`` (accel, gyro
    densities) and ``accel_bias`` (m/s²) are given; baro/heading/odometry noise-free at ``aid_rate_hz``
    with nominal σ 0.5 m / 0.02 rad / 0.1 m/s."""
    dt = 1.0 / imu_rate_hz
    t = np.arange(0.0, duration_s + 1e-9, dt)
    yaw_rate = speed_mps / radius_m
    n = len(t)
    truth = np.zeros(n, TRUTH_DTYPE)
    imu = np.zeros(n, IMU_DTYPE)
    for k, tk in enumerate(t):
        psi = yaw_rate * tk
        p = np.array([radius_m * math.sin(psi), radius_m * (1 - math.cos(psi)), -height_m])
        v = speed_mps * np.array([math.cos(psi), math.sin(psi), 0.0])
        a = speed_mps * yaw_rate * np.array([-math.sin(psi), math.cos(psi), 0.0])
        g = gravity_ned(p, ORIGIN)
        bank = math.atan2(a @ np.array([-math.sin(psi), math.cos(psi), 0.0]), g[2])
        R = _rot_z(psi) @ _rot_x(bank)
        f_b = R.T @ (a - g)
        w_b = np.array([0.0, yaw_rate * math.sin(bank), yaw_rate * math.cos(bank)])
        truth[k] = (tk, 0.0, 0.0, ORIGIN.h_m + height_m, p, v, rot_to_quat(R), w_b, f_b, height_m, speed_mps)
        imu[k] = (tk, f_b, w_b)
    if rng is not None:
        sa, sg = imu_noise
        imu["f_b"] += rng.normal(0.0, sa / math.sqrt(dt), (n, 3)) + np.asarray(accel_bias)
        imu["omega_b"] += rng.normal(0.0, sg / math.sqrt(dt), (n, 3))
    step = int(round(imu_rate_hz / aid_rate_hz))
    sel = truth[::step]
    baro = np.zeros(len(sel), BARO_DTYPE)
    baro["t"], baro["alt_m"], baro["sigma_m"] = sel["t"], ORIGIN.h_m - sel["p_ned"][:, 2], 0.5
    heading = np.zeros(len(sel), HEADING_DTYPE)
    heading["t"] = sel["t"]
    heading["yaw_rad"] = [math.atan2(2 * (q[0] * q[3] + q[1] * q[2]), 1 - 2 * (q[2] ** 2 + q[3] ** 2)) for q in sel["q_nb"]]
    heading["sigma_rad"] = 0.02
    odo = np.zeros(len(sel), ODOMETRY_DTYPE)
    odo["t"] = sel["t"]
    from navfuse.estimators.eskf import quat_to_rot

    odo["v_b"] = [quat_to_rot(q).T @ v for q, v in zip(sel["q_nb"], sel["v_ned"])]
    odo["sigma_mps"] = 0.1
    return FlightLog(ORIGIN, truth, imu, baro, heading, np.zeros(0, AIRSPEED_DTYPE), odo, {"scenario": "analytic turn"})


@pytest.fixture(scope="session")
def turn_log() -> FlightLog:
    """120 s exact coordinated turn, 200 Hz IMU."""
    return coordinated_turn_log()


@pytest.fixture
def make_turn_log():
    return coordinated_turn_log
