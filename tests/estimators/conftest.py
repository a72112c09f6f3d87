"""Shared test data: an exact analytic flight (a steady coordinated turn) as a FlightLog.

The specific force and body rates are computed in closed form from the trajectory with
the filter's own gravity model and no Earth rotation, so a noise-free filter configured
with ``earth_rotation=False`` should reproduce the truth up to integration error.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from navfuse.estimators.eskf import R_EARTH, gravity_ned, quat_to_rot
from navfuse.records import (
    AIRSPEED_DTYPE, BARO_DTYPE, HEADING_DTYPE, IMU_DTYPE, ODOMETRY_DTYPE, TRUTH_DTYPE, FlightLog, GeoOrigin,
)

ORIGIN = GeoOrigin(60.17, 24.94, 20.0)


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
    psi = yaw_rate * t
    c, s = np.cos(psi), np.sin(psi)
    p = np.stack([radius_m * s, radius_m * (1 - c), np.full(n, -height_m)], axis=1)
    v = speed_mps * np.stack([c, s, np.zeros(n)], axis=1)
    a = speed_mps * yaw_rate * np.stack([-s, c, np.zeros(n)], axis=1)
    g0 = gravity_ned(np.zeros(3), ORIGIN)[2]
    g_mag = g0 + 3.086e-6 * p[:, 2]
    g = np.stack([-g_mag * p[:, 0] / R_EARTH, -g_mag * p[:, 1] / R_EARTH, g_mag], axis=1)  # = gravity_ned(p)
    bank = np.arctan2(speed_mps * yaw_rate, g[:, 2])
    cb, sb = np.cos(bank), np.sin(bank)
    R = np.zeros((n, 3, 3))  # Rz(psi) @ Rx(bank)
    R[:, 0, 0], R[:, 0, 1], R[:, 0, 2] = c, -s * cb, s * sb
    R[:, 1, 0], R[:, 1, 1], R[:, 1, 2] = s, c * cb, -c * sb
    R[:, 2, 1], R[:, 2, 2] = sb, cb
    f_b = np.einsum("nji,nj->ni", R, a - g)
    w_b = np.stack([np.zeros(n), yaw_rate * sb, yaw_rate * cb], axis=1)
    truth = np.zeros(n, TRUTH_DTYPE)
    truth["t"], truth["alt_m"], truth["p_ned"], truth["v_ned"] = t, ORIGIN.h_m + height_m, p, v
    ch, sh, cp, sp = np.cos(psi / 2), np.sin(psi / 2), np.cos(bank / 2), np.sin(bank / 2)
    truth["q_nb"] = np.stack([ch * cp, ch * sp, sh * sp, sh * cp], axis=1)  # qz(ψ) ⊗ qx(φ)
    truth["omega_ib_b"], truth["f_b"], truth["h_agl_m"], truth["airspeed_mps"] = w_b, f_b, height_m, speed_mps
    imu = np.zeros(n, IMU_DTYPE)
    imu["t"], imu["f_b"], imu["omega_b"] = t, f_b, w_b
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
    heading["yaw_rad"] = np.arctan2(sel["v_ned"][:, 1], sel["v_ned"][:, 0])  # no sideslip: yaw = course
    heading["sigma_rad"] = 0.02
    odo = np.zeros(len(sel), ODOMETRY_DTYPE)
    odo["t"] = sel["t"]
    odo["v_b"] = np.einsum("nji,nj->ni", R[::step], sel["v_ned"])
    odo["sigma_mps"] = 0.1
    return FlightLog(ORIGIN, truth, imu, baro, heading, np.zeros(0, AIRSPEED_DTYPE), odo, {"scenario_name": "analytic turn"})


@pytest.fixture(scope="session")
def turn_log() -> FlightLog:
    """120 s exact coordinated turn, 200 Hz IMU."""
    return coordinated_turn_log()


@pytest.fixture
def make_turn_log():
    return coordinated_turn_log
