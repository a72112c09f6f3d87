"""The ESKF's hot paths give the same doubles as their plain formulations.

The strapdown loop, the covariance step, the update and the injection are written for speed
(state in local variables, indexed assignments, numpy's LAPACK gufunc called directly). The
references below are the straightforward forms of the same equations, in the operation order
the filter's accuracy tables were measured with (one helper call per rotation / quaternion
product, block assignments, ``np.linalg.solve``); every comparison is to the bit.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from navfuse.aiding.gate import solve
from navfuse.estimators.base import EstimatorConfig
from navfuse.estimators.eskf import (BARO_IDX, HEAD_IDX, N_ERR, R_EARTH, SG_IDX, EskfEstimator, _quat_exp, _quat_mul,
                                     _rot_floats, _skew, quat_to_rot)
from navfuse.records import ImuSample
from conftest import ORIGIN, coordinated_turn_log

P_IDX, V_IDX, TH_IDX, BA_IDX, BG_IDX = 0, 3, 6, 9, 12


def _bits(a) -> bytes:
    return np.ascontiguousarray(a, dtype=float).tobytes()


@pytest.fixture(scope="module")
def noisy_log():
    # a tight turn at a 50 Hz IMU: the terms are large enough that a reordered sum changes the state
    # (at 200 Hz on the default 800 m circle most reorderings round to the same doubles)
    rng = np.random.default_rng(7)
    return coordinated_turn_log(duration_s=12.0, imu_rate_hz=50.0, radius_m=150.0, rng=rng, imu_noise=(0.02, 0.002),
                                accel_bias=(0.05, -0.03, 0.02))


def _filter(log, **cfg) -> EskfEstimator:
    est = EskfEstimator(ORIGIN, EstimatorConfig(**cfg))  # Earth rotation on: the Coriolis terms are exercised
    r = log.truth[0]
    P = np.diag([4.0] * 3 + [0.25] * 3 + [1e-3] * 3 + [1e-3] * 3 + [1e-6] * 3)
    est.initialize(float(r["t"]), r["p_ned"], r["v_ned"], r["q_nb"], P)
    est._x[10:16] = [0.01, -0.02, 0.03, 1e-3, -2e-3, 5e-4]  # biases and gyro scale factors non-zero
    est._x[18:21] = [2e-3, -1e-3, 4e-3]
    return est


def _rows(log):
    return np.column_stack([log.imu["t"], log.imu["f_b"], log.imu["omega_b"]]).tolist()[1:]


def _reference_strapdown(x: list, t0: float, rows, omega_ie_n, g_origin: float) -> list:
    """The per-sample strapdown with one helper call per rotation matrix and quaternion product."""
    x = list(x)
    t_prev = t0
    for t, f0, f1, f2, w0, w1, w2 in rows:
        dt = t - t_prev
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = _rot_floats(x[6], x[7], x[8], x[9])
        fx, fy, fz = f0 - x[10], f1 - x[11], f2 - x[12]
        gx, gy, gz = (w0 - x[13]) * (1.0 - x[18]), (w1 - x[14]) * (1.0 - x[19]), (w2 - x[15]) * (1.0 - x[20])
        hx, hy, hz = 0.5 * dt * gx, 0.5 * dt * gy, 0.5 * dt * gz
        fx, fy, fz = fx + hy * fz - hz * fy, fy + hz * fx - hx * fz, fz + hx * fy - hy * fx
        an = r00 * fx + r01 * fy + r02 * fz
        ae = r10 * fx + r11 * fy + r12 * fz
        ad = r20 * fx + r21 * fy + r22 * fz
        wn, we, wd = omega_ie_n
        vn, ve, vd = x[3], x[4], x[5]
        g = g_origin + 3.086e-6 * x[2]
        an += -g * x[0] / R_EARTH - 2.0 * (we * vd - wd * ve)
        ae += -g * x[1] / R_EARTH - 2.0 * (wd * vn - wn * vd)
        ad += g - 2.0 * (wn * ve - we * vn)
        x[0] += (vn + 0.5 * an * dt) * dt
        x[1] += (ve + 0.5 * ae * dt) * dt
        x[2] += (vd + 0.5 * ad * dt) * dt
        x[3] += an * dt
        x[4] += ae * dt
        x[5] += ad * dt
        ox = gx - (r00 * wn + r10 * we + r20 * wd)
        oy = gy - (r01 * wn + r11 * we + r21 * wd)
        oz = gz - (r02 * wn + r12 * we + r22 * wd)
        q = _quat_mul((x[6], x[7], x[8], x[9]), _quat_exp(ox * dt, oy * dt, oz * dt))
        inv = 1.0 / math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        x[6:10] = [c * inv for c in q]
        t_prev = t
    return x


def _reference_transition(est: EskfEstimator, wdt: list, dv: list) -> tuple[np.ndarray, np.ndarray]:
    """Φ, Q by block assignments (``wdt``, ``dv``: the pending interval's ∑ω dt and ∑Δv)."""
    T = est._T_pending
    R = quat_to_rot(est._x[6:10])
    F = est._constant_dynamics()
    F[V_IDX:V_IDX + 3, TH_IDX:TH_IDX + 3] = -_skew([d / T for d in dv])
    F[V_IDX:V_IDX + 3, BA_IDX:BA_IDX + 3] = -R
    F[TH_IDX:TH_IDX + 3, BG_IDX:BG_IDX + 3] = -R
    F[TH_IDX:TH_IDX + 3, SG_IDX:SG_IDX + 3] = -R * np.array([d / T for d in wdt])
    FT = F * T
    Phi = np.eye(N_ERR) + FT + 0.5 * (FT @ FT)
    Q = np.zeros((N_ERR, N_ERR))
    Rm = -F[V_IDX:V_IDX + 3, BA_IDX:BA_IDX + 3]
    Q[V_IDX:V_IDX + 3, BA_IDX:BA_IDX + 3] = -Rm * (est._q_ba * T**2 / 2.0)
    Q[TH_IDX:TH_IDX + 3, BG_IDX:BG_IDX + 3] = -Rm * (est._q_bg * T**2 / 2.0)
    Q[BA_IDX:BA_IDX + 3, V_IDX:V_IDX + 3] = Q[V_IDX:V_IDX + 3, BA_IDX:BA_IDX + 3].T
    Q[BG_IDX:BG_IDX + 3, TH_IDX:TH_IDX + 3] = Q[TH_IDX:TH_IDX + 3, BG_IDX:BG_IDX + 3].T
    qa = est._q_acc
    for i in range(3):
        Q[P_IDX + i, P_IDX + i] = qa * T**3 / 3.0
        Q[P_IDX + i, V_IDX + i] = Q[V_IDX + i, P_IDX + i] = qa * T**2 / 2.0
        Q[V_IDX + i, V_IDX + i] = qa * T
        Q[TH_IDX + i, TH_IDX + i] = est._q_gyro * T
        Q[BA_IDX + i, BA_IDX + i] = est._q_ba * T
        Q[BG_IDX + i, BG_IDX + i] = est._q_bg * T
    Q[BARO_IDX, BARO_IDX] = est.config.baro_bias_rw_m**2 * T
    Q[HEAD_IDX, HEAD_IDX] = est.config.heading_bias_rw_rad**2 * T
    return Phi, Q


def _reference_update(x: list, P: np.ndarray, m) -> tuple[list, np.ndarray]:
    """Joseph-form update and injection with np.linalg.solve and the block form of G."""
    x = list(x)
    S = m.H @ P @ m.H.T + m.R
    K = np.linalg.solve(S, (P @ m.H.T).T).T
    dx = K @ m.y
    assert np.all(np.isfinite(dx))
    IKH = np.eye(N_ERR) - K @ m.H
    P = IKH @ P @ IKH.T + K @ m.R @ K.T
    P = 0.5 * (P + P.T)
    for i in range(6):
        x[i] += float(dx[i])
    q = _quat_mul(_quat_exp(float(dx[6]), float(dx[7]), float(dx[8])), (x[6], x[7], x[8], x[9]))
    n = math.sqrt(sum(c * c for c in q))
    x[6:10] = [c / n for c in q]
    for i in range(9, N_ERR):
        x[i + 1] += float(dx[i])
    G = np.eye(N_ERR)
    G[TH_IDX:TH_IDX + 3, TH_IDX:TH_IDX + 3] -= 0.5 * _skew(dx[6:9])
    P = G @ P @ G.T
    return x, 0.5 * (P + P.T)


def _run_aided(est: EskfEstimator, log, n: int) -> None:
    """IMU rows up to ``n`` with the log's baro, heading and odometry fed at their times."""
    rows, k = _rows(log), 0
    streams = [(float(r["t"]), "baro", r) for r in log.baro] + [(float(r["t"]), "heading", r) for r in log.heading]
    streams += [(float(r["t"]), "odometry", r) for r in log.odometry]
    for t, kind, r in sorted(streams, key=lambda e: e[0]):
        j = k
        while j < n and rows[j][0] <= t:
            j += 1
        est.feed_imu_rows(rows, k, j)
        k = j
        if k >= n:
            break
        if kind == "baro":
            est.feed_baro(t, float(r["alt_m"]) + 0.7, 0.5)
        elif kind == "heading":
            est.feed_heading(t, float(r["yaw_rad"]) + 0.01, 0.02)
        else:
            est.feed_odometry(t, r["v_b"] + 0.05, np.full(3, 0.3))
    est.feed_imu_rows(rows, k, n)


def test_strapdown_in_blocks_equals_the_per_sample_formulation_to_the_bit(noisy_log):
    est = _filter(noisy_log)
    x0, t0 = list(est._x), est._t
    rows = _rows(noisy_log)
    k, sizes = 0, [1, 7, 3, 30, 2, 11, 64]
    while k < len(rows):  # irregular blocks, across covariance steps and epochs
        n = sizes[k % len(sizes)]
        est.feed_imu_rows(rows, k, min(k + n, len(rows)))
        k += n
    ref = _reference_strapdown(x0, t0, rows, est._omega_ie_n, est._g_origin)
    assert est._x == ref and est._t == rows[-1][0]
    assert all(type(c) is float for c in est._x)


def test_covariance_step_equals_the_block_formulation_to_the_bit(noisy_log):
    est = _filter(noisy_log)
    rows = _rows(noisy_log)
    est.feed_imu_rows(rows, 0, 57)  # five covariance steps, then 7 samples pending
    assert est._n_pending == 7
    wdt, dv = est._pending_sums[0:3], est._pending_sums[3:6]
    Phi_ref, Q_ref = _reference_transition(est, wdt, dv)
    Phi, Q = est._transition()
    assert _bits(Phi) == _bits(Phi_ref) and _bits(Q) == _bits(Q_ref)
    P_ref = Phi_ref @ est._P @ Phi_ref.T + Q_ref
    assert _bits(est._propagated_P()) == _bits(0.5 * (P_ref + P_ref.T))


@pytest.mark.parametrize("kind", ["baro", "heading", "odometry"])
def test_update_and_injection_equal_the_block_formulation_to_the_bit(noisy_log, kind):
    est = _filter(noisy_log)
    _run_aided(est, noisy_log, 400)  # a dense covariance; the epoch just flushed: no pending interval
    r = noisy_log.truth[400]
    payload = {"baro": (float(r["alt_m"]) + 1.5, 0.5), "heading": (0.3, 0.02),
               "odometry": (np.array([39.0, 0.4, -0.2]), np.array([0.5, 0.5, 0.5]))}[kind]
    m = est._measurement(kind, est._t, payload)
    x_ref, P_ref = _reference_update(est._x, est._P, m)
    assert est._update(m)
    assert est._x == x_ref and _bits(est._P) == _bits(P_ref)


def test_a_block_of_rows_counts_and_skips_bad_samples_as_one_sample_at_a_time(noisy_log):
    rows = _rows(noisy_log)[:120]
    rows[10] = [rows[10][0], math.nan] + rows[10][2:]  # non-finite
    rows[20] = list(rows[19])  # duplicate time
    rows[30] = [rows[29][0] - 0.001] + rows[30][1:]  # backwards
    rows = rows[:60] + [[rows[60][0] + 0.2] + rows[60][1:]] + [[r[0] + 0.2] + r[1:] for r in rows[61:]]  # a 0.2 s gap
    one, block = _filter(noisy_log), _filter(noisy_log)
    for r in rows:
        one.feed_imu(ImuSample(r[0], np.array(r[1:4]), np.array(r[4:7])))
    block.feed_imu_rows(rows, 0, 45)
    block.feed_imu_rows(rows, 45)
    assert block._x == one._x and _bits(block._P) == _bits(one._P) and block._t == one._t
    assert dict(block.counters) == dict(one.counters) == {"imu_nonfinite": 1, "imu_duplicate": 1,
                                                          "imu_time_backwards": 1, "imu_gap": 1}


def test_solve_is_numpy_linalg_solve_to_the_bit_and_raises_on_a_singular_matrix():
    rng = np.random.default_rng(3)
    for k in (1, 2, 3, 4):
        for _ in range(200):
            A = rng.normal(size=(k, k))
            A = A @ A.T + np.eye(k) * rng.random()
            b, B = rng.normal(size=k), rng.normal(size=(20, k)).T  # B: a transposed (strided) view, as the update's
            assert _bits(solve(A, b)) == _bits(np.linalg.solve(A, b))
            assert _bits(solve(A, B)) == _bits(np.linalg.solve(A, B))
    for singular in (np.zeros((1, 1)), np.ones((2, 2))):
        with pytest.raises(np.linalg.LinAlgError, match="Singular matrix"):
            solve(singular, np.ones(len(singular)))
    assert np.isnan(solve(np.array([[np.nan]]), np.ones(1))).all()  # as numpy: NaN in, NaN out, no error
