"""Frames and signs: the logged IMU truth integrates back to JSBSim's trajectory."""

import math

import numpy as np
import pytest

from sim.sensors.odometry import rotation_matrix_nb
from sim.flight.frames import quaternion_from_rotation, rotation_from_euler

EARTH_RATE_RAD_S = 7.292115e-5


def _normal_gravity(lat_rad: float, h_m: float) -> float:
    """WGS-84 normal gravity (Somigliana) with the free-air gradient, m/s²."""
    s2 = math.sin(lat_rad) ** 2
    g0 = 9.7803253359 * (1 + 0.00193185265241 * s2) / math.sqrt(1 - 0.00669437999013 * s2)
    return g0 - 3.086e-6 * h_m


def _skew(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def _strapdown_error_m(truth, i0: int, n: int, lat0_rad: float) -> float:
    """Integrate f_b, ω_ib_b from sample i0 for n samples in the origin NED frame (Earth-fixed,
    rotating); return the horizontal+vertical position error against the logged truth, m."""
    w_ie = EARTH_RATE_RAD_S * np.array([math.cos(lat0_rad), 0.0, -math.sin(lat0_rad)])
    p, v = truth["p_ned"][i0].copy(), truth["v_ned"][i0].copy()
    c_nb = rotation_matrix_nb(truth["q_nb"][i0])
    dt = truth["t"][i0 + 1] - truth["t"][i0]
    for k in range(i0, i0 + n):
        angle = 0.5 * (truth["omega_ib_b"][k] + truth["omega_ib_b"][k + 1]) * dt
        theta = np.linalg.norm(angle)
        k_mat = _skew(angle)
        d_c = np.eye(3) + math.sin(theta) / theta * k_mat + (1 - math.cos(theta)) / theta**2 * k_mat @ k_mat
        c_next = (np.eye(3) - _skew(w_ie * dt)) @ c_nb @ d_c
        f_n = 0.5 * (c_nb @ truth["f_b"][k] + c_next @ truth["f_b"][k + 1])
        g_n = np.array([0.0, 0.0, _normal_gravity(math.radians(truth["lat_deg"][k]), truth["alt_m"][k])])
        acc = f_n + g_n - 2.0 * np.cross(w_ie, v)
        p = p + v * dt + 0.5 * acc * dt * dt
        v = v + acc * dt
        c_nb = c_next
    return float(np.linalg.norm(p - truth["p_ned"][i0 + n]))


@pytest.mark.parametrize("start_s", [2.0, 25.0, 50.0, 65.0], ids=["straight", "straight-2", "turn", "after-turn"])
def test_strapdown_of_noiseless_imu_truth_stays_within_1m_of_jsbsim_over_10s(turbulent_ideal_c172x_80s, start_s):
    log = turbulent_ideal_c172x_80s
    rate = 1.0 / log.metadata["dt_s"]
    error_m = _strapdown_error_m(log.truth, int(start_s * rate), int(10.0 * rate), math.radians(log.origin.lat_deg))
    assert error_m < 1.0


def test_turn_segment_really_turns(turbulent_ideal_c172x_80s):
    tr = turbulent_ideal_c172x_80s.truth
    rate = 1.0 / turbulent_ideal_c172x_80s.metadata["dt_s"]
    yaw_rate = tr["omega_ib_b"][int(50 * rate) : int(60 * rate), 2]
    assert np.max(np.abs(yaw_rate)) > math.radians(5.0)  # the "turn" window above is a real turn


def test_straight_level_leg_reads_minus_g_along_the_vertical(calm_ideal_c172x_80s):
    """Over the 28 s of the first straight leg (phugoid averages out) f_n = (0, 0, −g)."""
    log = calm_ideal_c172x_80s
    rate = 1.0 / log.metadata["dt_s"]
    tr = log.truth[int(2 * rate) : int(30 * rate)]
    mean_accel = (tr["v_ned"][-1] - tr["v_ned"][0]) / (tr["t"][-1] - tr["t"][0])
    assert np.all(np.abs(mean_accel) < 0.1)  # unaccelerated on average (the phugoid averages out)
    f_n = np.einsum("nij,nj->ni", rotation_matrix_nb(tr["q_nb"]), tr["f_b"]).mean(axis=0)
    g = _normal_gravity(math.radians(log.origin.lat_deg), 200.0)
    np.testing.assert_allclose(f_n, [0.0, 0.0, -g], atol=0.1)
    np.testing.assert_allclose(f_n, mean_accel - [0.0, 0.0, g], atol=0.01)  # f = a − g, to 1 cm/s²


def test_hovering_multirotor_reads_minus_g_on_the_body_z_axis():
    from sim.flight import simulate

    from sim_flight.helpers import F450_SQUARE, edited_scenario

    sc = edited_scenario(
        F450_SQUARE,
        duration_s=20.0,
        route__waypoints_ne_m=[[0.0, 0.0]],
        route__loop=False,
        sensors__imu__grade="ideal",
        wind__north_mps=0.0,
        wind__east_mps=0.0,
        wind__turbulence__severity=0,
    )
    tr = simulate(sc).truth[-2000:]  # the last 10 s, settled in hover
    assert np.max(np.abs(tr["v_ned"])) < 0.05
    g = _normal_gravity(math.radians(sc.origin.lat_deg), 100.0)
    np.testing.assert_allclose(tr["f_b"].mean(axis=0), [0.0, 0.0, -g], atol=0.02)


def test_velocity_is_the_derivative_of_position(turbulent_ideal_c172x_80s):
    tr = turbulent_ideal_c172x_80s.truth
    dt = turbulent_ideal_c172x_80s.metadata["dt_s"]
    v_fd = (tr["p_ned"][2:] - tr["p_ned"][:-2]) / (2 * dt)
    assert np.max(np.abs(v_fd - tr["v_ned"][1:-1])) < 0.05


def test_quaternions_are_unit_and_continuous(turbulent_ideal_c172x_80s):
    q = turbulent_ideal_c172x_80s.truth["q_nb"]
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    assert np.min(np.einsum("ni,ni->n", q[1:], q[:-1])) > 0.99


def test_quaternion_from_euler_roundtrip_covers_all_branches():
    rng = np.random.default_rng(2)
    angles = rng.uniform([-np.pi, -1.5, -np.pi], [np.pi, 1.5, np.pi], size=(2000, 3))
    r = rotation_from_euler(angles[:, 0], angles[:, 1], angles[:, 2])
    np.testing.assert_allclose(rotation_matrix_nb(quaternion_from_rotation(r)), r, atol=1e-12)


def test_quaternion_path_matches_the_rotation_matrix_path():
    from sim.flight.frames import (
        quaternion_from_euler,
        quaternion_multiply,
        quaternion_ned_to_ecef,
        rotation_ned_to_ecef,
    )

    rng = np.random.default_rng(8)
    n = 500
    lat, lon = rng.uniform(-1.4, 1.4, n), rng.uniform(-3.1, 3.1, n)
    euler = rng.uniform([-np.pi, -1.5, -np.pi], [np.pi, 1.5, np.pi], size=(n, 3))
    r_en = rotation_ned_to_ecef(lat, lon)
    np.testing.assert_allclose(rotation_matrix_nb(quaternion_ned_to_ecef(lat, lon)), r_en, atol=1e-12)
    np.testing.assert_allclose(
        rotation_matrix_nb(quaternion_from_euler(*euler.T)), rotation_from_euler(*euler.T), atol=1e-12
    )
    a, b = quaternion_from_euler(*euler.T), quaternion_from_euler(*euler[::-1].T)
    np.testing.assert_allclose(
        rotation_matrix_nb(quaternion_multiply(a, b)), rotation_matrix_nb(a) @ rotation_matrix_nb(b), atol=1e-12
    )
