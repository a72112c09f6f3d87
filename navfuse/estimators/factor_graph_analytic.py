"""An analytic flight with an exact, noise-free IMU — the factor graph's self-check.

A fixed-wing-like loop over a flat, non-rotating Earth (constant gravity ``g`` down, no
Earth rate — run estimators with ``earth_rotation=False`` on it): an ellipse of semi-axes
``a`` (north) × ``b`` (east), flown at angular rate ``w`` (speed between ``w·b`` and
``w·a``), with a slow altitude oscillation. The body x axis follows the velocity (no
angle of attack or sideslip); the bank is that of a coordinated turn.

The IMU sample at ``t_j`` is what a strapdown IMU integrating over ``(t_{j−1}, t_j]``
reports: ``ω_b = Log(R(t_{j−1})ᵀ R(t_j)) / Δt`` (exact for the attitude increment) and
the specific force ``f_b = Rᵀ (a_ned − g_ned)`` at the interval's midpoint. It exists to
check the estimator's frames, gravity, timing and delays against a known truth, before
and beside the JSBSim simulator; it is not a flight model.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from navfuse.records import (
    AIRSPEED_DTYPE,
    BARO_DTYPE,
    HEADING_DTYPE,
    IMU_DTYPE,
    ODOMETRY_DTYPE,
    TRUTH_DTYPE,
    FlightLog,
    GeoOrigin,
)

#: Default anchor (Helsinki) and loop shape: semi-axes m, angular rate rad/s, height m.
DEFAULT_ORIGIN = GeoOrigin(60.17, 24.94, 20.0)
LOOP = {"a_m": 1800.0, "b_m": 1100.0, "w_rad_s": 0.025, "height_m": 200.0, "dh_m": 15.0, "dh_period_s": 97.0}


def _kinematics(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position (m), velocity (m/s) and acceleration (m/s²) in NED at times ``t`` (s)."""
    a, b, w = LOOP["a_m"], LOOP["b_m"], LOOP["w_rad_s"]
    wh = 2.0 * np.pi / LOOP["dh_period_s"]
    dh = LOOP["dh_m"]
    s, c = np.sin(w * t), np.cos(w * t)
    sh, ch = np.sin(wh * t), np.cos(wh * t)
    p = np.stack([a * s, b * (1.0 - c), -(LOOP["height_m"] + dh * sh)], axis=-1)
    v = np.stack([a * w * c, b * w * s, -dh * wh * ch], axis=-1)
    acc = np.stack([-a * w * w * s, b * w * w * c, dh * wh * wh * sh], axis=-1)
    return p, v, acc


def _attitude(v: np.ndarray, acc: np.ndarray, g: float) -> Rotation:
    """Body→NED attitude: x along the velocity, bank of a coordinated turn."""
    yaw = np.arctan2(v[:, 1], v[:, 0])
    v_h = np.hypot(v[:, 0], v[:, 1])
    pitch = np.arctan2(-v[:, 2], v_h)
    turn_rate = (v[:, 0] * acc[:, 1] - v[:, 1] * acc[:, 0]) / np.maximum(v_h**2, 1e-9)
    roll = np.arctan2(v_h * turn_rate, g)
    return Rotation.from_euler("ZYX", np.stack([yaw, pitch, roll], axis=-1))


def analytic_flight(
    duration_s: float,
    *,
    imu_rate_hz: float = 200.0,
    aid_rate_hz: float = 10.0,
    gravity_mps2: float = 9.80665,
    origin: GeoOrigin = DEFAULT_ORIGIN,
) -> FlightLog:
    """Truth, ideal IMU and noise-free baro/heading/odometry/airspeed for ``duration_s`` s.

    Sensor streams carry nominal σ (baro 0.5 m, heading 1°, odometry 0.3 m/s) but no
    noise; add noise in the caller with a seeded ``numpy.random.Generator`` if needed.
    """
    dt = 1.0 / imu_rate_hz
    n = int(round(duration_s * imu_rate_hz)) + 1
    t = np.arange(n) * dt
    p, v, acc = _kinematics(t)
    rot = _attitude(v, acc, gravity_mps2)
    g_ned = np.array([0.0, 0.0, gravity_mps2])

    t_mid = t - 0.5 * dt
    _, v_mid, acc_mid = _kinematics(t_mid)
    rot_mid = _attitude(v_mid, acc_mid, gravity_mps2)
    f_b = rot_mid.inv().apply(acc_mid - g_ned)
    _, v_prev, acc_prev = _kinematics(t - dt)
    rot_prev = _attitude(v_prev, acc_prev, gravity_mps2)
    omega_b = (rot_prev.inv() * rot).as_rotvec() / dt

    lat, lon, alt = origin.to_geodetic(p)
    q_xyzw = rot.as_quat()
    q_nb = np.concatenate([q_xyzw[:, 3:4], q_xyzw[:, 0:3]], axis=1)
    q_nb *= np.where(q_nb[:, :1] < 0, -1.0, 1.0)

    truth = np.zeros(n, TRUTH_DTYPE)
    truth["t"], truth["lat_deg"], truth["lon_deg"], truth["alt_m"] = t, lat, lon, alt
    truth["p_ned"], truth["v_ned"], truth["q_nb"] = p, v, q_nb
    truth["omega_ib_b"], truth["f_b"] = omega_b, f_b
    truth["h_agl_m"] = -p[:, 2]
    truth["airspeed_mps"] = np.linalg.norm(v, axis=1)

    imu = np.zeros(n, IMU_DTYPE)
    imu["t"], imu["f_b"], imu["omega_b"] = t, f_b, omega_b

    step = max(1, int(round(imu_rate_hz / aid_rate_hz)))
    idx = np.arange(0, n, step)
    baro = np.zeros(len(idx), BARO_DTYPE)
    baro["t"], baro["alt_m"], baro["sigma_m"] = t[idx], np.asarray(alt)[idx], 0.5  # geodetic height, as a baro
    heading = np.zeros(len(idx), HEADING_DTYPE)
    heading["t"], heading["yaw_rad"], heading["sigma_rad"] = t[idx], rot[idx].as_euler("ZYX")[:, 0], np.radians(1.0)
    odometry = np.zeros(len(idx), ODOMETRY_DTYPE)
    odometry["t"], odometry["v_b"], odometry["sigma_mps"] = t[idx], rot[idx].inv().apply(v[idx]), 0.3
    airspeed = np.zeros(len(idx), AIRSPEED_DTYPE)
    airspeed["t"], airspeed["airspeed_mps"], airspeed["sigma_mps"] = t[idx], truth["airspeed_mps"][idx], 0.5

    meta = {"source": "navfuse.estimators.factor_graph_analytic", "loop": LOOP, "gravity_mps2": gravity_mps2}
    return FlightLog(origin, truth, imu, baro, heading, airspeed, odometry, metadata=meta)
