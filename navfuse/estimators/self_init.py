"""Self-initialisation: the first state and covariance from a few fixes and the IMU's levelling.

A user with a log of IMU samples and fixes should not have to build a quaternion and a 15×15
covariance by hand. From ``n ≥ min_fixes`` fixes ``(t_i, z_i, R_i)`` spanning a few seconds
(:class:`~navfuse.estimators.base.SelfInitConfig`):

* horizontal position and velocity: the fixes must agree with a straight line
  ``z_i = p₀ + v·(t_i − t₀)`` within ``consistency_m`` (wrong matches are dropped worst first;
  nothing is returned while fewer than ``min_fixes`` agree); the state at the IMU time ``t₀``
  the filter starts from is then the value and slope of the weighted least-squares *parabola*
  through them (a turn bends the track: in a 40 m/s, 800 m-radius turn the chord of 10 s of
  fixes points 14° off the course at its end). Covariances: the fit's, the velocity's raised by
  ``velocity_sigma_floor_mps``;
* yaw: the course ``atan2(v_e, v_n)`` — heading equals course up to sideslip and wind crab,
  hence ``crab_sigma_rad`` added to the direction's own σ ``σ_v/|v|``; below
  ``min_speed_mps`` the course says nothing and yaw starts at 0 with σ π;
* roll and pitch: levelling from the mean specific force of the last ``level_window_s`` of
  IMU samples, ``φ = atan2(−f_y, −f_z)``, ``θ = atan2(f_x, √(f_y² + f_z²))`` (body FRD at
  rest or in steady straight flight reads ``f = Rᵀ(0, 0, −g)``) when ``|‖f‖ − g|`` and the
  rate are small; in a steady turn (rate above ``steady_rate_rad_s``, nearly constant) from
  the direction of the rate vector instead (:func:`level_from_turn_rate`: a coordinated turn
  reads level on the accelerometer); σ ``level_sigma_rad``. Otherwise (gusts, a climb's
  phugoid) from the mean specific force with the fixes' own horizontal acceleration (the
  parabola's curvature) removed, :func:`level_with_acceleration`, σ ``unsteady_level_sigma_rad``
  (measured, seed 9 of ``benchmarks/reacquisition.py`` started without ``initialize()``: level
  at σ 20° in a climb with a 0–10° pitch oscillation, the first fixes then bent by a 2 m/s²
  drift of the tilt the covariance allowed, and the gate so wide that a wrong match passed).
  When ‖f‖ is far from g, level with σ ``unlevel_sigma_rad``;
* height: the fixes' altitude (inverse of :class:`~navfuse.aiding.altitude.LocalVertical`)
  when they carry one, else the origin's height with σ ``height_sigma_m``;
* biases: zero with the IMU's turn-on σ.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from navfuse.aiding.altitude import LocalVertical


@dataclass(frozen=True)
class FixSample:
    """A fix as self-initialisation needs it: time of validity s, NE m, 2×2 covariance m², altitude m or None."""

    t: float
    z_ne: np.ndarray
    cov_ne: np.ndarray
    alt_m: float | None = None
    alt_var_m2: float | None = None


@dataclass(frozen=True)
class InitialState:
    t: float
    p_ned: np.ndarray
    v_ned: np.ndarray
    q_nb: np.ndarray
    cov: np.ndarray
    n_fixes: int
    levelled: bool


def quat_from_euler(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """(w, x, y, z) of ``Rz(yaw)·Ry(pitch)·Rx(roll)`` (body FRD → NED)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array([
        cy * cp * cr + sy * sp * sr,
        cy * cp * sr - sy * sp * cr,
        cy * sp * cr + sy * cp * sr,
        sy * cp * cr - cy * sp * sr,
    ])


def level_from_specific_force(f_b: np.ndarray) -> tuple[float, float]:
    """(roll, pitch), rad, of a body whose mean specific force is ``f_b`` (FRD, m/s²)."""
    fx, fy, fz = (float(c) for c in f_b)
    return math.atan2(-fy, -fz), math.atan2(fx, math.hypot(fy, fz))


def level_from_turn_rate(omega_b: np.ndarray) -> tuple[float, float]:
    """(roll, pitch), rad, in a steady turn: the body rate is then the vertical turn rate
    ``ψ̇·(0, 0, 1)`` seen in the body, ``ω_b = ψ̇·(−sin θ, sin φ cos θ, cos φ cos θ)`` (a
    coordinated turn reads level on the accelerometer, but not on the gyro)."""
    wx, wy, wz = (float(c) for c in omega_b)
    s = 1.0 if wz >= 0.0 else -1.0
    return math.atan2(s * wy, s * wz), math.atan2(-s * wx, math.hypot(wy, wz))


def level_with_acceleration(f_b: np.ndarray, a_ne: np.ndarray, yaw: float, g_mps2: float = 9.81) -> tuple[float, float]:
    """(roll, pitch), rad, of a body with yaw ``yaw`` whose mean specific force is ``f_b`` (FRD,
    m/s²) while it accelerates by ``a_ne`` (m/s², NE; vertical acceleration taken as zero):
    the attitude ``R = Rz(ψ)·Ry(θ)·Rx(φ)`` that turns the direction of ``f_b`` into that of
    ``f_n = (a_n, a_e, −g)`` (least squares on the unit vectors, from the plain levelling)."""
    from scipy.optimize import least_squares

    f_n = np.array([float(a_ne[0]), float(a_ne[1]), -g_mps2])
    c, s_ = math.cos(yaw), math.sin(yaw)
    u = np.array([c * f_n[0] + s_ * f_n[1], -s_ * f_n[0] + c * f_n[1], f_n[2]])  # Rz(ψ)ᵀ f_n
    u /= np.linalg.norm(u)
    fb = np.asarray(f_b, float) / np.linalg.norm(f_b)

    def residual(x):
        cr, sr, cp, sp = math.cos(x[0]), math.sin(x[0]), math.cos(x[1]), math.sin(x[1])
        Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
        Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
        return Ry @ Rx @ fb - u

    x = least_squares(residual, np.array(level_from_specific_force(f_b)), xtol=1e-12, ftol=1e-12).x
    return float(x[0]), float(x[1])


def _fit_line(fixes: list[FixSample], t0: float, order: int = 1):
    """Weighted least squares of the fixes' NE on ``[1, dt, dt²][:order + 1]`` at ``t0``, per axis."""
    dt = np.array([f.t - t0 for f in fixes])
    A = np.vander(dt, order + 1, increasing=True)
    coef = np.zeros((order + 1, 2))
    cov = np.zeros((order + 1, order + 1, 2))
    resid = np.zeros((len(fixes), 2))
    for axis in range(2):
        w = 1.0 / np.array([f.cov_ne[axis, axis] for f in fixes])
        AtWA = A.T @ (A * w[:, None])
        y = np.array([f.z_ne[axis] for f in fixes])
        c = np.linalg.solve(AtWA, A.T @ (w * y))
        coef[:, axis], cov[:, :, axis] = c, np.linalg.inv(AtWA)
        resid[:, axis] = y - A @ c
    return coef, cov, np.linalg.norm(resid, axis=1)


def consistent_fixes(fixes: list[FixSample], t0: float, cfg) -> tuple[list[FixSample], np.ndarray, np.ndarray] | None:
    """The largest set of fixes (≥ ``cfg.min_fixes``, spanning ≥ ``cfg.min_span_s``) on one
    constant-velocity line within ``cfg.consistency_m``, with the line's coefficients and covariance."""
    items = sorted(fixes, key=lambda f: f.t)
    while len(items) >= cfg.min_fixes and items[-1].t - items[0].t >= cfg.min_span_s:
        coef, cov, resid = _fit_line(items, t0)
        if np.max(resid) <= cfg.consistency_m:
            return items, coef, cov
        worst = int(np.argmax(resid))
        items = items[:worst] + items[worst + 1:]
    return None


def initial_state(fixes: list[FixSample], imu_f: np.ndarray, imu_w: np.ndarray, t0: float, cfg, imu_noise,
                  vertical: LocalVertical, g_mps2: float = 9.81) -> InitialState | None:
    """The state at ``t0`` from ``fixes`` and the recent IMU specific force/rate ``[n, 3]`` (see module doc)."""
    found = consistent_fixes(fixes, t0, cfg)
    if found is None:
        return None
    used, coef, cov = found
    if len(used) >= 3:  # the state at t0 from a parabola: a turn bends the track, a chord's slope lags the course
        coef, cov, _ = _fit_line(used, t0, order=2)
    p_ne, v_ne = coef[0], coef[1]
    var_p = np.array([cov[0, 0, 0], cov[0, 0, 1]])
    var_v = np.array([cov[1, 1, 0], cov[1, 1, 1]]) + cfg.velocity_sigma_floor_mps**2
    speed = float(np.hypot(*v_ne))
    if speed > cfg.min_speed_mps:
        yaw = math.atan2(v_ne[1], v_ne[0])
        sigma_yaw = math.sqrt(float(np.max(var_v)) / speed**2 + cfg.crab_sigma_rad**2)
    else:
        yaw, sigma_yaw = 0.0, math.pi
    roll = pitch = 0.0
    sigma_tilt = cfg.unlevel_sigma_rad
    levelled = False
    if len(imu_f):
        f_mean, w_mean = np.mean(imu_f, axis=0), np.mean(imu_w, axis=0)
        rate = float(np.linalg.norm(w_mean))
        w_spread = float(np.max(np.linalg.norm(imu_w - w_mean, axis=1)))
        if abs(float(np.linalg.norm(f_mean)) - g_mps2) < cfg.steady_accel_mps2 and rate < cfg.steady_rate_rad_s:
            roll, pitch = level_from_specific_force(f_mean)
            sigma_tilt, levelled = cfg.level_sigma_rad, True
        elif rate >= cfg.steady_rate_rad_s and w_spread < 0.5 * rate:
            roll, pitch = level_from_turn_rate(w_mean)
            sigma_tilt, levelled = cfg.level_sigma_rad, True
        elif len(used) >= 3 and abs(float(np.linalg.norm(f_mean)) - g_mps2) < cfg.unsteady_accel_mps2:
            # neither steady nor a steady turn: the accelerometer with the fixes' own acceleration
            # (the parabola's curvature) taken out; what that average misses of the acceleration
            # now (gusts, a phugoid) is ``unsteady_level_sigma_rad``
            roll, pitch = level_with_acceleration(f_mean, 2.0 * coef[2], yaw, g_mps2)
            sigma_tilt, levelled = cfg.unsteady_level_sigma_rad, True
    alts = [(f.alt_m, f.alt_var_m2) for f in used if f.alt_m is not None]
    if alts:
        w = np.array([1.0 / a[1] for a in alts])
        alt = float(np.dot(w, [a[0] for a in alts]) / w.sum())
        p_d = vertical.height(np.r_[p_ne, 0.0]) - alt  # height(p_ne, 0) − h = p_d (linear in p_d)
        var_d = float(1.0 / w.sum())
    else:
        p_d, var_d = 0.0, cfg.height_sigma_m**2
    diag = np.r_[var_p, var_d, var_v, cfg.vertical_velocity_sigma_mps**2, sigma_tilt**2, sigma_tilt**2, sigma_yaw**2,
                 [imu_noise.accel_bias_sigma0**2] * 3, [imu_noise.gyro_bias_sigma0**2] * 3]
    return InitialState(float(t0), np.r_[p_ne, p_d], np.r_[v_ne, 0.0], quat_from_euler(roll, pitch, yaw), np.diag(diag),
                        len(used), levelled)
