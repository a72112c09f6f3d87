"""Error-state Kalman filter (ESKF) in the origin's NED tangent frame.

Nominal state ``x = (p_ned, v_ned, q_nb, b_a, b_g)`` — position m, velocity m/s, unit
quaternion body(FRD)→NED, accelerometer bias m/s², gyro bias rad/s. Error state (15):
``δx = [δp, δv, δθ, δb_a, δb_g]`` with the attitude error a small rotation in the NED
frame, ``R_true = (I + [δθ]×) R`` — the order and convention of
:class:`~navfuse.records.NavEstimate`, whose 15×15 ``cov`` is the top-left block of
``P``. Two more states pay for themselves on the default flight and are appended:
the barometer bias ``b_baro`` (m; the sim's baro has a 2 m turn-on bias, observable
while GNSS altitude lasts) and the heading-sensor bias ``b_ψ`` (rad; a 1° magnetometer
bias would otherwise turn odometry into a 0.5 m/s cross-track drift during fix
dropouts), both random walks (17 error states in all).

Strapdown (per IMU sample, ``f = f_m − b_a``, ``ω = ω_m − b_g − Rᵀω_ie``)::

    a   = R f + g(p) − 2 ω_ie × v          (g toward the Earth's centre, normal gravity)
    p  += v dt + ½ a dt²,   v += a dt,   q ← q ⊗ Exp(ω dt)

Error dynamics (continuous)::

    δp' = δv
    δv' = −[R f]× δθ − 2[ω_ie]× δv − R δb_a − R n_a
    δθ' = −[ω_ie]× δθ − R δb_g − R n_g
    δb_a' = n_ba,  δb_g' = n_bg

Covariance propagation runs once every ``config.eskf_covariance_decimation`` IMU samples
(default 10 → 20 Hz at a 200 Hz IMU) over the summed interval ``T`` with the mean
nav-frame specific force: ``Φ = I + F T + ½(F T)²``, ``Q = ∫ Φ G Qc Gᵀ Φᵀ`` to its leading
terms (isotropic white noise, so ``R n`` keeps its density: ``Q_vv = σ_a² T``,
``Q_pv = σ_a² T²/2``, ``Q_pp = σ_a² T³/3``, ``Q_θθ = σ_g² T``, bias random walks
``σ_b² T`` with ``Q_v,ba = −R σ_ba² T²/2``, ``Q_θ,bg = −R σ_bg² T²/2``); a test checks
both against filterpy's Van Loan discretisation of the same F. Before any update
the pending interval is propagated first, so updates always see ``P`` at the current
sample. This keeps the per-sample cost to the nominal strapdown, written in plain floats
(the hot loop; numpy on 3-vectors costs more in call overhead than in arithmetic);
:meth:`EskfEstimator.feed_imu_rows` takes a block of samples in one call (the runners feed the
samples between two aiding inputs that way), the same doubles as :meth:`~EskfEstimator.feed_imu`
one at a time. The covariance step, the update and the injection call numpy with as few
temporaries as their operation order allows; ``tests/estimators/test_eskf_bits.py`` holds them
to their plain block formulations, to the bit. On the default 600 s flight (seed 1, open loop
through ``run_study``: this filter fused plus an IMU-only one, 2-core VM, CPU time, 6 alternating
runs against the plain forms) that is 13.5–18.0 ms per simulated second against 19.3–26.5 ms,
−30 % (ratio 0.68–0.72 in the quiet runs), with the same outputs to the bit.

Update (Joseph form, symmetric ``P``)::

    S = H P Hᵀ + R,  K = P Hᵀ S⁻¹,  δx = K y
    P ← (I − K H) P (I − K H)ᵀ + K R Kᵀ,   P ← ½(P + Pᵀ)
    inject δx into the nominal state, P ← G P Gᵀ with G_θθ = I − ½[δθ]×

filterpy's ``KalmanFilter`` is not used for the update: an error-state filter resets
``δx`` to zero after every injection, gates before it updates, and changes ``H``'s
dimension per measurement — its state-holding object fits none of that.

Camera fixes (issue 12): a fix that carries a ground point (``Fix.ground_point``) is fused
through the camera model with the filter's own attitude (:mod:`navfuse.aiding.ground_point`:
2-D ray–ground residual, H over δp, δv and δθ) in place of its lat/lon — same gate (on the
reported covariance), confidence inflation, delay replay, reset rule and divergence
recovery as a fix; a fix's heading (``Fix.yaw_rad``) is a second update at ``fix.t``
(``fix_heading``: true yaw, so without the magnetometer's bias state; σ floored at
``heading_sigma_floor_rad`` and inflated by the fix's confidence, fix gate).

Delayed measurements: the filter keeps a ring buffer (``config.delay_window_s``) of
*epochs* — a snapshot of the nominal state and ``P`` taken at each covariance step,
followed by the IMU samples and aiding updates applied after it. A fix valid at
``t < now`` restores the snapshot just before ``t``, replays the buffer up to ``t``,
fuses the fix there, and replays the rest to now. Replayed aiding updates keep their
original fused/rejected decision and are not logged twice.

What limits the accuracy (measured on the acceptance study, dev seeds 11–15, on flights
flown before the simulator's steady-wind fix — turbulence only; the README's acceptance
numbers are re-measured with the wind: horizontal
RMSE mean 2.43 m; 1.97 m while fixes arrive, 3.59 m in the two 60 s dropouts, which are
22 % of the time and 48 % of the squared error): the odometry's white noise (σ 1 m/s per
axis at 200 m AGL, 10 Hz: a position random walk of 0.1 m²/s that no IMU removes) sets
both; halving it in the simulator gave 2.49 → 1.68 m, an ideal IMU 2.11 m, a zero
gyro-bias random walk 2.47 m (these three with the former 25^(1−c) fix weighting). The
consumer IMU's scale factor and misalignment, not modelled here, make the roll/pitch error
1.3–1.9× its σ; removing them changes the RMSE by < 1 % with odometry (2.43 → 2.42 m) and
by 20 % without it (25.8 → 20.7 m).

How far from the best possible: ``benchmarks/fusion_bound.py`` runs the same sensors
through an *ideal* linear filter (attitude and heading known exactly, no gyro, the model
known): expected horizontal RMSE 2.14 m, run-to-run spread σ 0.32 m. This filter's own
covariance expects 2.55 m on the acceptance seeds (``predicted_horizontal_rms_m``; the
difference is tilt, yaw and gyro-bias uncertainty the ideal filter does not have) and
its errors match it (NEES in band ≥ 0.93); scaling any IMU noise term ×0.5 or ×2 moves the
dev-seed mean by ≤ 0.05 m (a flat optimum). With a per-run spread of ~15 %, a worst of
five seeds ≤ 3.0 m is a coin toss at this sensor set: seed 1 reaches 3.05 m, and the
factor graph's 2.97 m there differs by a single inlier 16 m off (test ratio 1.007 here,
0.998 there) at the 99 % gate. Per seed (``fusion_bound.py --flight-seeds``, flights with the
wind): the same measurements through a linear filter told the true attitude give 2.12 m on
seed 5 where this filter gives 3.05 m, the excess in the fix dropouts — yaw, which without
fixes only the magnetometer observes (σ ≥ 1.9 mrad against the gyro-bias random walk).

Precise heading sources: with a σ 1e-4 rad heading (a dev variant of the simulator) the
unmodelled gyro scale factor (0.5 %) yaws the attitude by several mrad in each turn against a
yaw σ below 1 mrad; 41 % of the heading samples were then gated out and the RMSE grew (seed 5:
4.03 m, NEES in band 0.77; with the scale factor and misalignment removed from the IMU it is
consistent again: 3.07 m, 0.945). Hence ``heading_sigma_floor_rad`` (5 mrad, both backends):
seed 5 2.89 m (NEES 0.956); dev seeds 11–15 2.60 / 2.94 m mean / worst without the floor,
2.34 / 2.63 at 2 mrad, 2.33 / 2.61 at 5 mrad (10 mrad: seed 5 2.88 m) — against 2.47 / 2.80 m
with the scenario's 1° magnetometer, which no floor below 17 mrad changes. (The factor graph
without the floor: 2.37 / 2.73 m; with it 2.32 / 2.62 m.)
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from navfuse.aiding import baro as baro_aid
from navfuse.aiding import fix as fix_aid
from navfuse.aiding import ground_point as gp_aid
from navfuse.aiding import heading as heading_aid
from navfuse.aiding import odometry as odo_aid
from navfuse.aiding.reset import FixResetRule, consensus_hold_due, reacquisition_due, reopened_covariance, reset_covariance
from navfuse.aiding.gate import (BA_IDX, BG_IDX, P_IDX, TH_IDX, V_IDX, Measurement, gate_measurement, nominal_status,
                                 rejected_input, solve)
from navfuse.aiding.gate import N_ERR as N_NAV
from navfuse.estimators.base import (Estimator, EstimatorConfig, EstimatorEvent, InputCounters, chi2_threshold,
                                    fix_covariance_from_confidence)
from navfuse.records import AidStatus, Fix, GeoOrigin, ImuSample, NavEstimate

#: WGS-84 Earth rotation rate, rad/s; semi-major axis, m.
OMEGA_IE = 7.292115e-5
R_EARTH = 6_378_137.0
#: Error-state size with the two appended biases and the gyro scale factors, and their indices.
BARO_IDX, HEAD_IDX = N_NAV, N_NAV + 1
SG_IDX = N_NAV + 2
N_ERR = N_NAV + 5
#: Gyro scale-factor 1σ the filter keeps when ``ImuNoise.gyro_scale_sigma0`` is 0 (not modelled): a
#: state that never moves, with a variance that keeps ``P`` positive.
GYRO_SCALE_SIGMA_FLOOR = 1e-6
#: Aiding kinds that are absolute fixes (fix gate, reset-to-fixes rule, divergence recovery).
FIX_KINDS = fix_aid.FIX_SOURCES
#: Aiding kinds gated at ``config.fix_gate`` (the others at ``aid_gate``).
_FIX_GATE_KINDS = FIX_KINDS + (heading_aid.FIX_HEADING_SOURCE,)
#: Largest IMU gap propagated as one step, s; longer gaps are counted (``imu_gap``).
MAX_IMU_DT = 0.1


def _flat(rows, cols) -> list[int]:
    """Row-major flat indices of ``rows × cols`` in an N_ERR × N_ERR matrix."""
    return [r * N_ERR + c for r in rows for c in cols]


def _flat_t(rows, cols) -> list[int]:
    """Flat indices of the transposed block, in the order of :func:`_flat` (``[c, r]`` for each ``[r, c]``)."""
    return [c * N_ERR + r for r in rows for c in cols]


_R3 = range(3)
_V3, _TH3, _BA3, _BG3, _SG3 = (range(i, i + 3) for i in (V_IDX, TH_IDX, BA_IDX, BG_IDX, SG_IDX))
#: F's entries that vary per covariance step (see ``_dynamics_and_rotation``).
_F_VARYING = np.array(_flat(_V3, _TH3) + _flat(_V3, _BA3) + _flat(_TH3, _BG3) + _flat(_TH3, _SG3))
#: Q's non-zero entries (see ``_transition``).
_Q_ENTRIES = np.array(
    _flat(_V3, _BA3) + _flat_t(_V3, _BA3) + _flat(_TH3, _BG3) + _flat_t(_TH3, _BG3)
    + [(P_IDX + i) * (N_ERR + 1) for i in _R3]
    + [(P_IDX + i) * N_ERR + V_IDX + i for i in _R3] + [(V_IDX + i) * N_ERR + P_IDX + i for i in _R3]
    + [(V_IDX + i) * (N_ERR + 1) for i in _R3] + [(TH_IDX + i) * (N_ERR + 1) for i in _R3]
    + [(BA_IDX + i) * (N_ERR + 1) for i in _R3] + [(BG_IDX + i) * (N_ERR + 1) for i in _R3]
    + [BARO_IDX * (N_ERR + 1), HEAD_IDX * (N_ERR + 1)]
)


def normal_gravity(lat_rad: float, h_m: float) -> float:
    """Somigliana normal gravity at latitude ``lat_rad`` and height ``h_m``, m/s² (free-air corrected)."""
    s2 = math.sin(lat_rad) ** 2
    g0 = 9.7803253359 * (1.0 + 0.00193185265241 * s2) / math.sqrt(1.0 - 0.00669437999013 * s2)
    return g0 - 3.086e-6 * h_m


def gravity_ned(p_ned, origin: GeoOrigin) -> np.ndarray:
    """The gravity vector the filter assumes at ``p_ned`` (m) in the origin's tangent frame, m/s².

    Normal gravity at the origin's latitude and the point's height, pointing toward the
    Earth's centre (first order in ``p/R_EARTH``). Exposed so test trajectories can
    produce specific force consistent with the filter's model.
    """
    g = normal_gravity(math.radians(origin.lat_deg), origin.h_m) + 3.086e-6 * float(p_ned[2])
    return np.array([-g * p_ned[0] / R_EARTH, -g * p_ned[1] / R_EARTH, g])


def quat_to_rot(q) -> np.ndarray:
    """Rotation matrix of a unit quaternion (w, x, y, z)."""
    w, x, y, z = (float(c) for c in q)
    return np.array(_rot_floats(w, x, y, z)).reshape(3, 3)


def _rot_floats(w: float, x: float, y: float, z: float) -> tuple[float, ...]:
    return (
        1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y),
        2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x),
        2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y),
    )


def rot_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w ≥ 0, of a rotation matrix (Shepperd's method)."""
    t = np.trace(R)
    if t > 0:
        s = 2.0 * math.sqrt(1.0 + t)
        q = np.array([0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s])
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(max(1.0 + R[i, i] - R[j, j] - R[k, k], 1e-12))
        q = np.empty(4)
        q[0] = (R[k, j] - R[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + k] = (R[k, i] + R[i, k]) / s
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def _quat_mul(a, b) -> tuple[float, float, float, float]:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def _quat_exp(rx: float, ry: float, rz: float) -> tuple[float, float, float, float]:
    """Quaternion of the rotation vector (rx, ry, rz), rad."""
    a = math.sqrt(rx * rx + ry * ry + rz * rz)
    if a < 1e-12:
        return (1.0, 0.5 * rx, 0.5 * ry, 0.5 * rz)
    s = math.sin(0.5 * a) / a
    return (math.cos(0.5 * a), rx * s, ry * s, rz * s)


def _skew(w) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def _pad(m: Measurement, bias_idx: int | None = None, bias: float = 0.0, wrap: bool = False) -> Measurement:
    """Widen a 15-state measurement to the N_ERR states; ``bias_idx`` adds an additive sensor bias.
    A measurement built with all N_ERR columns (the aiding models' ``n_err``) is this filter's own:
    returned as is without a bias, its ``H`` given the bias column in place with one."""
    H = m.H
    if H.shape[1] != N_ERR:
        H = np.zeros((H.shape[0], N_ERR))
        H[:, :N_NAV] = m.H
    elif bias_idx is None:
        return m
    h, y = m.h, m.innovation
    if bias_idx is not None:
        H[:, bias_idx] = 1.0
        h = h + bias
        y = None if y is None else (np.array([heading_aid.wrap_angle(float(y[0]) - bias)]) if wrap else y - bias)
    # z − h once here rather than at each use of ``y`` (gate, update, status: the same array each time)
    return Measurement(m.source, m.t, m.z, m.R, h, H, innovation=m.z - h if y is None else y, R_gate=m.R_gate)


@dataclass
class _Epoch:
    """Snapshot at a covariance step plus what was applied after it (see module doc)."""

    t: float
    x: list[float]
    P: np.ndarray
    diverged: bool
    events: list[tuple] = field(default_factory=list)
    n_imu: int = 0


class EskfEstimator(Estimator):
    """Error-state Kalman filter; see the module docstring for the equations."""

    def __init__(self, origin: GeoOrigin, config: EstimatorConfig | None = None) -> None:
        super().__init__(origin, config or EstimatorConfig())
        cfg = self.config
        lat0 = math.radians(origin.lat_deg)
        self._omega_ie_n = (
            (OMEGA_IE * math.cos(lat0), 0.0, -OMEGA_IE * math.sin(lat0)) if cfg.earth_rotation else (0.0, 0.0, 0.0)
        )
        self._g_origin = normal_gravity(lat0, origin.h_m)
        self._decimation = cfg.eskf_covariance_decimation
        n = cfg.imu
        self._q_acc, self._q_gyro = n.accel_noise**2, n.gyro_noise**2
        self._q_ba, self._q_bg = n.accel_bias_rw**2, n.gyro_bias_rw**2
        self._q_baro, self._q_head = cfg.baro_bias_rw_m**2, cfg.heading_bias_rw_rad**2
        self._F_const = self._constant_dynamics()
        self._I = np.eye(N_ERR)
        self._ones = np.ones(N_ERR * N_ERR)
        # nominal state, plain floats: p(3) v(3) q(4) b_a(3) b_g(3) b_baro b_ψ
        self._x: list[float] = [0.0] * 21
        self._x[6] = 1.0
        self._P = np.zeros((N_ERR, N_ERR))
        self._t: float | None = None
        self._initialized = False
        self._diverged = False
        self._last_healthy: tuple[list[float], np.ndarray] | None = None
        self._omega_b = (0.0, 0.0, 0.0)
        # pending covariance interval
        self._n_pending = 0
        self._T_pending = 0.0
        self._pending_sums = [0.0] * 6
        self._epochs: deque[_Epoch] = deque()
        self._replaying = False
        self._reset_rule = FixResetRule(self.config.reset)
        self._t_last_fix_fused = -math.inf
        self._fix_fused_since_init = False
        self._adopt_pending = None

    # ------------------------------------------------------------------ interface

    @property
    def initialized(self) -> bool:
        return self._initialized

    def initialize(self, t: float, p_ned, v_ned, q_nb, cov) -> None:
        """Start at ``t`` from ``p_ned`` (m), ``v_ned`` (m/s), ``q_nb`` (w, x, y, z) and a 15×15 ``cov``; zero biases."""
        cov = np.array(cov, dtype=float)
        if cov.shape != (N_NAV, N_NAV) or not np.all(np.isfinite(cov)):
            raise ValueError(f"initial covariance must be a finite 15×15 matrix, got shape {cov.shape}")
        cov = self._augmented(cov)
        q = np.asarray(q_nb, dtype=float)
        q = q / np.linalg.norm(q)
        self._x = [*map(float, p_ned), *map(float, v_ned), *map(float, q)] + [0.0] * 11
        self._P = 0.5 * (cov + cov.T)
        self._t = float(t)
        self._t_last_fix_fused = float(t)
        self._fix_fused_since_init = True  # a caller's start is trusted; self-initialisation clears it
        self._tentative = None
        self._initialized = True
        self._diverged = False
        self._last_healthy = (list(self._x), self._P.copy())
        self._clear_pending()
        self._epochs.clear()
        self._new_epoch()

    def feed_imu(self, sample: ImuSample) -> None:
        f, w = sample.f_b, sample.omega_b
        self.feed_imu_rows([(float(sample.t), float(f[0]), float(f[1]), float(f[2]), float(w[0]), float(w[1]), float(w[2]))])

    def feed_imu_rows(self, rows, start: int = 0, stop: int | None = None) -> None:
        """:meth:`feed_imu` of each ``rows[k] = (t, f0, f1, f2, w0, w1, w2)`` (Python floats), ``start ≤ k < stop``,
        in one call: the same checks and counters per sample, the strapdown in one loop."""
        stop = len(rows) if stop is None else stop
        if self._tentative is not None:
            self._tentative.feed_imu_rows(rows, start, stop)
        if not self._initialized:
            for k in range(start, stop):
                r = rows[k]
                self._buffer_imu_before_init(ImuSample(r[0], tuple(r[1:4]), tuple(r[4:7])))
            return
        checked = []
        isfinite = math.isfinite
        t_prev = self._t
        for k in range(start, stop):
            t, f0, f1, f2, w0, w1, w2 = rows[k]
            if not (isfinite(t) and isfinite(f0 + f1 + f2 + w0 + w1 + w2)):
                self.counters["imu_nonfinite"] += 1
                continue
            dt = t - t_prev
            if dt <= 0.0:
                self.counters["imu_duplicate" if dt == 0.0 else "imu_time_backwards"] += 1
                continue
            if dt > MAX_IMU_DT:
                self.counters["imu_gap"] += 1
            checked.append(("imu", t, f0, f1, f2, w0, w1, w2))
            t_prev = t
        self._strapdown(checked, 0, len(checked))

    def feed_fix(self, fix: Fix) -> AidStatus:
        reason = fix_aid.check_fix(fix, self.origin, self.config.max_fix_distance_m)
        if reason is not None:
            self.counters[reason] += 1
            return self._log(rejected_input(fix.t, fix_aid.SOURCE, [fix.lat_deg, fix.lon_deg], "bad_input:" + reason))
        if not self._initialized:
            return self._fix_before_init(fix, fix_aid.fix_position_ne(fix, self.origin))
        z_ne = fix_aid.fix_position_ne(fix, self.origin)
        if fix.t < self._t - self.config.delay_window_s or (self._epochs and fix.t < self._epochs[0].t):
            self.counters["fix_stale"] += 1
            return self._log(rejected_input(fix.t, fix_aid.SOURCE, z_ne, "stale"))
        if fix.t > self._t + MAX_IMU_DT:
            self.counters["fix_ahead_of_imu"] += 1  # valid after the latest IMU sample: feed IMU first
            return self._log(rejected_input(fix.t, fix_aid.SOURCE, z_ne, "ahead_of_imu"))
        kind, payload = self._fix_payload(fix, z_ne)
        if self._tentative is not None and kind is not None:
            self._tentative_fix(fix)  # held fixes reach the tentative estimate first (see _hold_for_consensus)
        if kind is None:
            status = payload  # the ground point's logged rejection
        elif fix.t >= self._t:
            status = self._apply_aid((kind, fix.t, payload, None))
        else:
            status = self._replay_with((kind, fix.t, payload, None))
        self._feed_fix_heading(fix)
        if self._adopt_pending is not None:
            self._adopt_tentative(*self._adopt_pending)
            self._adopt_pending = None
        elif status.reason == "consensus_hold" and self._tentative is None:
            self._tentative_fix(fix)
        return status

    def _fix_payload(self, fix: Fix, z_ne: np.ndarray) -> tuple[str | None, object]:
        """``("fix", payload)``, ``("ground_point", payload)`` when the fix carries one (fused
        through the camera model, :mod:`navfuse.aiding.ground_point`, in place of its lat/lon),
        or ``(None, logged rejection)`` for an unusable ground point."""
        conf = float(fix.confidence)
        if fix.ground_point is None:
            alt = None if fix.alt_m is None else (float(fix.alt_m), float(fix.alt_var_m2), self.vertical)
            return "fix", (z_ne, np.asarray(fix.cov_ne, dtype=float), conf, alt)
        reason = gp_aid.check_ground_point(fix.ground_point)
        if reason is not None:
            self.counters[reason] += 1
            return None, self._log(rejected_input(fix.t, gp_aid.SOURCE, z_ne, "bad_input:" + reason))
        return "ground_point", (gp_aid.geometry_of(fix.ground_point, self.origin), conf)

    def _feed_fix_heading(self, fix: Fix) -> AidStatus | None:
        """A fix's heading (``Fix.yaw_rad``, σ floored as the magnetometer's), at ``fix.t``, without the
        magnetometer's bias state, fused at the fix's confidence inflation."""
        if fix.yaw_rad is None:
            return None
        sigma = fix.yaw_sigma_rad if fix.yaw_sigma_rad is not None else float("nan")
        reason = heading_aid.check_heading(fix.t, fix.yaw_rad, sigma)
        sigma = max(float(sigma), self.config.heading_sigma_floor_rad)
        payload = (float(fix.yaw_rad), sigma, float(fix.confidence))
        return self._feed_simple(heading_aid.FIX_HEADING_SOURCE, reason, fix.t, payload, [fix.yaw_rad])

    def feed_baro(self, t: float, alt_m: float, sigma_m: float) -> AidStatus:
        if self._tentative is not None:
            self._tentative.feed_baro(t, alt_m, sigma_m)
        return self._feed_simple("baro", baro_aid.check_baro(t, alt_m, sigma_m), t, (float(alt_m), float(sigma_m)), [alt_m])

    def feed_heading(self, t: float, yaw_rad: float, sigma_rad: float) -> AidStatus:
        if self._tentative is not None:
            self._tentative.feed_heading(t, yaw_rad, sigma_rad)
        reason = heading_aid.check_heading(t, yaw_rad, sigma_rad)
        sigma = max(float(sigma_rad), self.config.heading_sigma_floor_rad)  # unused when reason rejects it
        return self._feed_simple("heading", reason, t, (float(yaw_rad), sigma), [yaw_rad])

    def feed_odometry(self, t: float, v_b, sigma_mps) -> AidStatus:
        if self._tentative is not None:
            self._tentative.feed_odometry(t, v_b, sigma_mps)
        reason = odo_aid.check_odometry(t, v_b, sigma_mps)
        payload = (np.asarray(v_b, dtype=float).copy(), np.asarray(sigma_mps, dtype=float).copy())
        return self._feed_simple("odometry", reason, t, payload, np.atleast_1d(np.asarray(v_b, dtype=float)))

    def _committed_estimate(self) -> NavEstimate:
        x = self._x
        return NavEstimate(
            t=float(self._t if self._t is not None else float("nan")),
            origin=self.origin,
            p_ned=np.array(x[0:3]),
            v_ned=np.array(x[3:6]),
            q_nb=np.array(x[6:10]),
            b_a=np.array(x[10:13]),
            b_g=np.array(x[13:16]),
            cov=self._propagated_P()[:N_NAV, :N_NAV],
            reset_counter=self.reset_counter,
            omega_b=np.array(self._omega_b),
        )

    def _committed_estimate_at(self, t: float) -> NavEstimate:
        """Filtered state at ``t`` (see :meth:`Estimator.estimate_at`): the epoch snapshot before
        ``t`` replayed, on a scratch copy, with the buffered IMU samples and aiding updates
        up to ``t`` (decisions kept), then the last fraction of an IMU interval extrapolated."""
        t = self._estimate_time(t, self._t)
        if t >= self._t:
            return self._committed_estimate()
        if t < self._epochs[0].t:
            raise ValueError(f"estimate_at: t={t:.6f} s is before the buffer, which starts at {self._epochs[0].t:.6f} s "
                             f"(delay_window_s={self.config.delay_window_s})")
        idx = max(i for i, ep in enumerate(self._epochs) if ep.t <= t)
        start = self._epochs[idx]
        scratch = copy.copy(self)  # shares config and constants; every mutable part replaced below
        scratch._x, scratch._P, scratch._t, scratch._diverged = list(start.x), start.P.copy(), start.t, start.diverged
        scratch._clear_pending()
        scratch._epochs = deque([_Epoch(start.t, list(start.x), start.P.copy(), start.diverged)])
        scratch.aid_log, scratch.counters, scratch.events = [], InputCounters(), []
        scratch._reset_rule = FixResetRule(self.config.reset)
        scratch._tentative = None
        scratch._last_healthy = (list(start.x), start.P.copy())
        scratch._replaying = True
        for ep in list(self._epochs)[idx:]:
            if scratch._replay_until(ep.events, 0, t) < len(ep.events):
                break
        est = scratch._committed_estimate()
        dt = t - est.t  # < one IMU interval
        return dataclasses.replace(est, t=t, p_ned=est.p_ned + est.v_ned * dt, reset_counter=self.reset_counter)

    @property
    def diverged(self) -> bool:
        """True between a detected divergence and its recovery at the next fix."""
        return self._diverged

    # ------------------------------------------------------------------ propagation

    def _strapdown(self, samples: list, i: int, j: int) -> None:
        """Strapdown ``samples[i:j]``, checked IMU events ``("imu", t, f0, f1, f2, w0, w1, w2)`` (equations
        in the module doc), buffering each in the current epoch; the covariance step every
        ``eskf_covariance_decimation`` samples.

        The hot loop (200 Hz per estimator, plain floats): between covariance steps the state lives
        in local variables, and the rotation matrix, quaternion product and exponential are written
        out in the operation order of :func:`_rot_floats`, :func:`_quat_mul` and :func:`_quat_exp`
        — the same doubles as one call per sample, without the calls."""
        decimation = self._decimation
        wn, we, wd = self._omega_ie_n
        g_origin = self._g_origin
        sqrt, sin, cos = math.sqrt, math.sin, math.cos
        while i < j:
            x = self._x
            px, py, pz, vn, ve, vd, qw, qx, qy, qz, bax, bay, baz, bgx, bgy, bgz = x[0:16]
            sx, sy, sz = 1.0 - x[18], 1.0 - x[19], 1.0 - x[20]
            acc = self._pending_sums  # ω dt (3), then nav-frame Δv (3) of the pending interval
            s0, s1, s2, s3, s4, s5 = acc
            t_prev, T, n_pending = self._t, self._T_pending, self._n_pending
            epoch = self._epochs[-1]
            append, n_imu = epoch.events.append, epoch.n_imu
            due = False
            while i < j:
                ev = samples[i]
                i += 1
                _, t, f0, f1, f2, w0, w1, w2 = ev
                dt = t - t_prev
                # _rot_floats(qw, qx, qy, qz)
                # (float literals: int 2 · x is 2.0 · x, exactly, but skips the interpreter's float fast path)
                r00, r01, r02 = 1.0 - 2.0 * (qy * qy + qz * qz), 2.0 * (qx * qy - qw * qz), 2.0 * (qx * qz + qw * qy)
                r10, r11, r12 = 2.0 * (qx * qy + qw * qz), 1.0 - 2.0 * (qx * qx + qz * qz), 2.0 * (qy * qz - qw * qx)
                r20, r21, r22 = 2.0 * (qx * qz - qw * qy), 2.0 * (qy * qz + qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy)
                fx, fy, fz = f0 - bax, f1 - bay, f2 - baz
                # gyro: bias, then scale factor (ω_m = (1 + s)·ω + b → ω ≈ (1 − s)(ω_m − b))
                gx, gy, gz = (w0 - bgx) * sx, (w1 - bgy) * sy, (w2 - bgz) * sz
                s0 += gx * dt
                s1 += gy * dt
                s2 += gz * dt
                # rotate f by the mid-interval attitude: f + ½(ω dt) × f
                hx, hy, hz = 0.5 * dt * gx, 0.5 * dt * gy, 0.5 * dt * gz
                fx, fy, fz = fx + hy * fz - hz * fy, fy + hz * fx - hx * fz, fz + hx * fy - hy * fx
                an = r00 * fx + r01 * fy + r02 * fz
                ae = r10 * fx + r11 * fy + r12 * fz
                ad = r20 * fx + r21 * fy + r22 * fz
                s3 += an * dt
                s4 += ae * dt
                s5 += ad * dt
                # gravity toward the Earth's centre (tangent-frame curvature), Coriolis
                g = g_origin + 3.086e-6 * pz
                an += -g * px / R_EARTH - 2.0 * (we * vd - wd * ve)
                ae += -g * py / R_EARTH - 2.0 * (wd * vn - wn * vd)
                ad += g - 2.0 * (wn * ve - we * vn)
                px += (vn + 0.5 * an * dt) * dt
                py += (ve + 0.5 * ae * dt) * dt
                pz += (vd + 0.5 * ad * dt) * dt
                vn += an * dt
                ve += ae * dt
                vd += ad * dt
                # body rate relative to the (Earth-fixed) tangent frame
                ox = gx - (r00 * wn + r10 * we + r20 * wd)
                oy = gy - (r01 * wn + r11 * we + r21 * wd)
                oz = gz - (r02 * wn + r12 * we + r22 * wd)
                # q ⊗ _quat_exp(ω dt)
                rx, ry, rz = ox * dt, oy * dt, oz * dt
                a = sqrt(rx * rx + ry * ry + rz * rz)
                if a < 1e-12:
                    bw, bx, by, bz = 1.0, 0.5 * rx, 0.5 * ry, 0.5 * rz
                else:
                    sa = sin(0.5 * a) / a
                    bw, bx, by, bz = cos(0.5 * a), rx * sa, ry * sa, rz * sa
                qw, qx, qy, qz = (
                    qw * bw - qx * bx - qy * by - qz * bz,
                    qw * bx + qx * bw + qy * bz - qz * by,
                    qw * by - qx * bz + qy * bw + qz * bx,
                    qw * bz + qx * by - qy * bx + qz * bw,
                )
                inv = 1.0 / sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
                qw, qx, qy, qz = qw * inv, qx * inv, qy * inv, qz * inv
                t_prev = t
                T += dt
                n_pending += 1
                append(ev)
                n_imu += 1
                if n_imu >= decimation or n_pending >= decimation:
                    due = True
                    break
            x[0:10] = px, py, pz, vn, ve, vd, qw, qx, qy, qz
            acc[:] = s0, s1, s2, s3, s4, s5
            self._omega_b = (ox, oy, oz)
            self._t, self._T_pending, self._n_pending = t_prev, T, n_pending
            epoch.n_imu = n_imu
            if due:
                self._flush_covariance()
                if n_imu >= decimation:
                    self._new_epoch()

    def _constant_dynamics(self) -> np.ndarray:
        F = np.zeros((N_ERR, N_ERR))
        F[P_IDX:P_IDX + 3, V_IDX:V_IDX + 3] = np.eye(3)
        w_ie = _skew(self._omega_ie_n)
        F[V_IDX:V_IDX + 3, V_IDX:V_IDX + 3] = -2.0 * w_ie
        F[TH_IDX:TH_IDX + 3, TH_IDX:TH_IDX + 3] = -w_ie
        return F

    def _dynamics(self) -> np.ndarray:
        """Continuous error dynamics F over the pending interval (mean nav-frame specific force)."""
        return self._dynamics_and_rotation()[0]

    def _dynamics_and_rotation(self) -> tuple[np.ndarray, list[float]]:
        """(F, −R row-major as floats). F's varying entries in one indexed assignment: ``−[f̄]×``
        (signed zeros on its diagonal, as negating the skew matrix gives), ``−R`` twice and
        ``−R·diag(ω̄)`` — each entry the same one IEEE operation as the block expressions
        ``−_skew(f̄)``, ``−R``, ``−R * ω̄`` (negation is exact)."""
        T = self._T_pending
        acc = self._pending_sums
        x = self._x
        nr = [-c for c in _rot_floats(x[6], x[7], x[8], x[9])]
        w0, w1, w2 = acc[0] / T, acc[1] / T, acc[2] / T
        a0, a1, a2 = acc[3] / T, acc[4] / T, acc[5] / T
        F = self._F_const.copy()
        F.reshape(-1)[_F_VARYING] = [
            -0.0, a2, -a1, -a2, -0.0, a0, a1, -a0, -0.0, *nr, *nr,
            nr[0] * w0, nr[1] * w1, nr[2] * w2, nr[3] * w0, nr[4] * w1, nr[5] * w2, nr[6] * w0, nr[7] * w1, nr[8] * w2,
        ]
        return F, nr

    def _transition(self) -> tuple[np.ndarray, np.ndarray]:
        """(Φ, Q) of the pending interval (see module doc)."""
        T = self._T_pending
        F, nr = self._dynamics_and_rotation()
        F *= T  # F T
        Phi = F @ F
        Phi *= 0.5
        F += self._I
        Phi += F  # (I + F T) + ½ (F T)², the sums in that order
        # bias random walks leak into velocity/attitude within the step: Q_v,ba = −R σ_ba² T²/2, Q_θ,bg alike
        c_ba = self._q_ba * T**2 / 2.0
        c_bg = self._q_bg * T**2 / 2.0
        v_ba = [c * c_ba for c in nr]
        th_bg = [c * c_bg for c in nr]
        qa = self._q_acc
        pp, pv, vv = qa * T**3 / 3.0, qa * T**2 / 2.0, qa * T
        tt, ba, bg = self._q_gyro * T, self._q_ba * T, self._q_bg * T
        Q = np.zeros(N_ERR * N_ERR)
        Q[_Q_ENTRIES] = [*v_ba, *v_ba, *th_bg, *th_bg, pp, pp, pp, pv, pv, pv, pv, pv, pv, vv, vv, vv, tt, tt, tt,
                         ba, ba, ba, bg, bg, bg, self._q_baro * T, self._q_head * T]
        return Phi, Q.reshape(N_ERR, N_ERR)

    def _propagated_P(self) -> np.ndarray:
        if self._T_pending <= 0.0:
            return self._P.copy()
        Phi, Q = self._transition()
        P = Phi @ self._P @ Phi.T
        P += Q
        P2 = P + P.T
        P2 *= 0.5
        return P2

    def _flush_covariance(self) -> None:
        if self._T_pending > 0.0:
            self._P = self._propagated_P()
            self._check_health("propagation")
        self._clear_pending()

    def _clear_pending(self) -> None:
        self._n_pending = 0
        self._T_pending = 0.0
        self._pending_sums = [0.0] * 6

    def _rot(self) -> np.ndarray:
        return quat_to_rot(self._x[6:10])

    # ------------------------------------------------------------------ delayed buffer

    def _new_epoch(self) -> None:
        self._epochs.append(_Epoch(self._t, list(self._x), self._P.copy(), self._diverged))
        horizon = self._t - self.config.delay_window_s
        while len(self._epochs) > 2 and self._epochs[1].t <= horizon:
            self._epochs.popleft()

    def _replay_with(self, event: tuple) -> AidStatus:
        """Restore the snapshot before ``event``'s time, replay the buffer with ``event`` inserted."""
        t_event = event[1]
        idx = max(i for i, ep in enumerate(self._epochs) if ep.t <= t_event)
        tail = [self._epochs[i] for i in range(idx, len(self._epochs))]
        for _ in range(len(tail)):
            self._epochs.pop()
        start = tail[0]
        self._x, self._P, self._t, self._diverged = list(start.x), start.P.copy(), start.t, start.diverged
        self._clear_pending()
        self._epochs.append(_Epoch(start.t, list(start.x), start.P.copy(), start.diverged))
        events = [ev for ep in tail for ev in ep.events]
        self._replaying = True
        try:
            i = self._replay_until(events, 0, t_event)  # up to the first event after t_event
            status = self._live(event)
            self._replay_until(events, i, math.inf)
        finally:
            self._replaying = False
        return status

    def _replay_until(self, events: list, i: int, t_stop: float) -> int:
        """Replay ``events[i:]`` up to the first one later than ``t_stop`` (not replayed); its index
        (``len(events)`` when none). Runs of IMU samples go through the strapdown in one call."""
        n = len(events)
        while i < n:
            ev = events[i]
            if ev[1] > t_stop:
                return i
            if ev[0] == "imu":
                j = i + 1
                while j < n and events[j][0] == "imu" and events[j][1] <= t_stop:
                    j += 1
                self._strapdown(events, i, j)
                i = j
            else:
                self._replay_event(ev)
                i += 1
        return n

    def _live(self, event: tuple) -> AidStatus:
        self._replaying = False
        try:
            return self._apply_aid(event)
        finally:
            self._replaying = True

    def _replay_event(self, ev: tuple) -> None:
        kind = ev[0]
        if kind == "imu":
            self._strapdown([ev], 0, 1)
        elif kind == "reset":
            self._flush_covariance()
            self._shift_position(*ev[2])
            self._epochs[-1].events.append(ev)
        elif kind == "reopen":
            self._flush_covariance()
            self._reopen(ev[2])
            self._epochs[-1].events.append(ev)
        elif kind == "consensus":
            self._flush_covariance()
            self._update(ev[2])
            self._epochs[-1].events.append(ev)
        elif kind == "recovery":
            self._flush_covariance()
            self._x[0:6] = list(ev[2][0])
            self._P = ev[2][1].copy()
            self._diverged = False
            self._epochs[-1].events.append(ev)
        else:
            self._apply_aid(ev)

    # ------------------------------------------------------------------ aiding

    def _feed_simple(self, kind: str, reason: str | None, t: float, payload: tuple, observation) -> AidStatus:
        if reason is not None:
            self.counters[reason] += 1
            return self._log(rejected_input(t, kind, observation, "bad_input:" + reason))
        if not self._initialized:
            self.counters[f"{kind}_before_init"] += 1
            return self._log(rejected_input(t, kind, observation, "not_initialized"))
        if t < self._t - self.config.delay_window_s:
            self.counters[f"{kind}_stale"] += 1
            return self._log(rejected_input(t, kind, observation, "stale"))
        if t < self._t and self._epochs and t >= self._epochs[0].t:
            return self._replay_with((kind, float(t), payload, None))
        return self._apply_aid((kind, float(t), payload, None))

    def _measurement(self, kind: str, t: float, payload: tuple) -> Measurement:
        x = self._x
        dt = t - self._t
        if kind == "baro":
            m = baro_aid.baro_measurement(t, payload[0], payload[1], self.vertical, x[0:3], x[3:6], dt, N_ERR)
            return _pad(m, BARO_IDX, x[16])
        if kind == "heading":
            m = heading_aid.heading_measurement(t, payload[0], payload[1], self._rot(), N_ERR)
            return _pad(m, HEAD_IDX, x[17], wrap=True)
        p, v = np.array(x[0:3]), np.array(x[3:6])
        if kind == "odometry":
            return odo_aid.odometry_measurement(t, payload[0], payload[1], self._rot(), v, N_ERR)
        if kind == "fix":
            z_ne, cov_ne, confidence, alt = payload
            R_fused = fix_covariance_from_confidence(cov_ne, confidence, self.config.fix_low_confidence_inflation)
            return _pad(fix_aid.fix_measurement(t, z_ne, R_fused, cov_ne, p, v, dt, alt))
        if kind == "ground_point":
            geometry, confidence = payload
            R_fused = fix_covariance_from_confidence(geometry.cov_ne, confidence, self.config.fix_low_confidence_inflation)
            return _pad(gp_aid.ground_point_measurement(t, geometry, R_fused, p, v, self._rot(), dt))
        if kind == heading_aid.FIX_HEADING_SOURCE:
            k = fix_covariance_from_confidence(np.eye(1), payload[2], self.config.fix_low_confidence_inflation)[0, 0]
            return heading_aid.fix_heading_measurement(t, payload[0], payload[1], k, self._rot(), N_ERR)
        raise ValueError(f"unknown aiding kind {kind!r}")

    def _apply_aid(self, event: tuple) -> AidStatus | None:
        """Gate and fuse one aiding event; a replayed event (decision set) keeps its decision."""
        kind, t, payload, decision = event
        self._flush_covariance()
        if kind == "ground_point" and (problem := self._ground_point_problem(t, payload)) is not None:
            if self._replaying:  # decided before against another state: dropped from the buffer, logged once
                return None
            self.counters[problem] += 1
            return self._log(rejected_input(t, kind, payload[0].point_ned[:2], "bad_input:" + problem))
        m = self._measurement(kind, t, payload)
        if self._diverged and not self._replaying:
            if kind in FIX_KINDS:
                return self._recover_from_fix(event, self._position_equivalent(m, t) if kind == "ground_point" else m)
            self._epochs[-1].events.append((kind, t, payload, False))
            return self._log(nominal_status(m, m.R, float("nan"), False, "diverged"))
        if decision is not None:
            if decision:
                self._update(m)
            self._epochs[-1].events.append(event)
            return None
        probability = (self.config.fix_gate if kind in _FIX_GATE_KINDS else self.config.aid_gate).probability
        if kind in FIX_KINDS and not self._replaying:
            m_pos = self._position_equivalent(m, t) if kind == "ground_point" else m
            R_gate = m_pos.R if m_pos.R_gate is None else m_pos.R_gate
            S_ne = m_pos.H[:2] @ self._P @ m_pos.H[:2].T + R_gate[:2, :2]
            if consensus_hold_due(self.config.reset, t - self._t_last_fix_fused, self._fix_fused_since_init, S_ne,
                                  chi2_threshold(2, probability)):
                return self._hold_for_consensus(event, m_pos, S_ne, probability)
        test_ratio, S, _ = gate_measurement(m, self._P, probability)
        fused = test_ratio <= 1.0
        if fused:
            fused = self._update(m, S)
        self._epochs[-1].events.append((kind, t, payload, fused))
        status = nominal_status(m, S, test_ratio, fused, "" if fused else ("gate" if test_ratio > 1.0 else "numerical"))
        if kind in FIX_KINDS:
            status = self._track_rejections(status, m)
            if status.fused and not self._replaying:
                self._reacquire(t, self._position_equivalent(m, t) if kind == "ground_point" else m)
        return self._log(status)

    def _hold_for_consensus(self, event: tuple, m: Measurement, S_ne: np.ndarray, probability: float) -> AidStatus:
        """A fix after a gap, while the gate is too wide to judge it alone
        (:func:`navfuse.aiding.reset.consensus_hold_due`): held until several agree. Their
        consensus (:meth:`FixResetRule.observe_held`: position and, for a drift, velocity at "now",
        with the fit's covariance) is then one Kalman update — the cross-covariances carry it to
        attitude and biases — when the state's covariance explains it at the fix gate, else a
        reset to it (the state was overconfident; attitude and accelerometer bias reopened)."""
        kind, t, payload, _ = event
        R_gate = m.R if m.R_gate is None else m.R_gate
        nis = float(m.y[:2] @ np.linalg.solve(S_ne, m.y[:2]))
        held_ratio = nis / chi2_threshold(2, probability)
        found = self._reset_rule.observe_held(t, m.y[:2], R_gate[:2, :2], t_now=self._t)
        if found is None:
            self._epochs[-1].events.append((kind, t, payload, False))
            return self._log(nominal_status(m, S_ne, held_ratio, False, "consensus_hold"))
        dp, dv = found.position_shift_at(self._t), found.velocity_shift_at(self._t)
        gap = t - self._t_last_fix_fused
        tent = self._tentative_agrees(found)
        if tent is not None:  # adopted once the fix's replay is over (feed_fix), at the latest IMU time
            self._adopt_pending = (tent, gap, dp)
            self._t_last_fix_fused = max(self._t_last_fix_fused, t)
            self._fix_fused_since_init = True
            self.events.append(EstimatorEvent(float(t), "consensus", found.detail + "; the tentative estimate that "
                                              "fused exactly these fixes adopted", found.fix_times))
            return self._log(nominal_status(m, S_ne, held_ratio, True, "consensus"))
        H = np.zeros((4, N_ERR))
        H[0:2, 0:2] = np.eye(2)
        H[2:4, 3:5] = np.eye(2)
        R = np.zeros((4, 4))
        R[0:2, 0:2] = found.R_ne
        y = np.r_[dp, dv]
        if found.R_v_ne is None:  # an offset: the velocity is not observed by it
            H, R, y = H[0:2], R[0:2, 0:2], y[0:2]
        else:
            R[2:4, 2:4] = found.R_v_ne
        p, v = np.array(self._x[0:3]), np.array(self._x[3:6])
        h = np.r_[p[:2], v[:2]][: len(y)]
        mc = Measurement("fix_consensus", float(t), h + y, R, h, H)
        ratio, S, _ = gate_measurement(mc, self._P, probability)
        if ratio <= 1.0 and self._update(mc, S):
            self._epochs[-1].events.append(("consensus", t, mc, True))
            self.events.append(EstimatorEvent(float(t), "consensus", found.detail + f"; fused (test ratio {ratio:.2f})",
                                              found.fix_times))
        else:
            payload_r = (dp, found.R_ne, dv if found.R_v_ne is not None else None, found.R_v_ne, self._reopen_floors())
            self._shift_position(*payload_r)
            self._epochs[-1].events.append(("reset", t, payload_r, True))
            self.reset_counter += 1
            self.events.append(EstimatorEvent(float(t), "reset_to_fixes",
                                              found.detail + f"; beyond the state's covariance (test ratio {ratio:.2f})",
                                              found.fix_times))
        self._t_last_fix_fused = max(self._t_last_fix_fused, t)
        self._fix_fused_since_init = True
        self._reopen_if_due(t, gap, dp, "consensus shift")
        return self._log(nominal_status(m, S_ne, held_ratio, True, "consensus"))

    def _adopt_tentative(self, tent: "EskfEstimator", gap: float, shift_ne: np.ndarray) -> None:
        """Take the tentative estimate's navigation state, gyro scale factors and their covariance
        (both at the latest IMU time; the baro and heading biases keep theirs, cross terms
        dropped); the delay buffer restarts from it."""
        self._flush_covariance()
        x = tent._x
        self._x[0:16] = list(x[0:16])
        self._x[18:21] = list(x[18:21])
        idx = np.r_[0:N_NAV, SG_IDX:SG_IDX + 3]
        P_t = tent._propagated_P()
        P = self._P.copy()
        P[idx, :] = 0.0
        P[:, idx] = 0.0
        P[np.ix_(idx, idx)] = P_t[np.ix_(idx, idx)]
        self._P = 0.5 * (P + P.T)
        self._epochs.clear()
        self._new_epoch()
        self._last_healthy = (list(self._x), self._P.copy())
        self._reopen_if_due(self._t, gap, shift_ne, "consensus shift")

    def _reacquire(self, t: float, m: Measurement) -> None:
        """Re-acquisition (``ResetConfig.reopen_after_gap``, :func:`navfuse.aiding.reset.reacquisition_due`):
        after a fix gap, a fused fix that moved the position by more than ``attitude_reopen_shift_m``
        reopens attitude and accelerometer bias for the next fixes to re-observe them."""
        gap = t - self._t_last_fix_fused
        self._t_last_fix_fused = max(self._t_last_fix_fused, t)
        self._fix_fused_since_init = True
        self._reopen_if_due(t, gap, m.y, "innovation")

    def _reopen_if_due(self, t: float, gap: float, shift_ne, what: str) -> None:
        """Reopen attitude and accelerometer bias when ``gap`` s without a fused fix ended with a
        horizontal ``shift_ne`` (an innovation, a consensus shift) that :func:`reacquisition_due` calls large."""
        if not (self.config.reset.reopen_after_gap and reacquisition_due(gap, shift_ne, self.config.reset)):
            return
        floors = self._reopen_floors()
        self._reopen(floors)
        self._epochs[-1].events.append(("reopen", t, floors, True))
        self.events.append(EstimatorEvent(float(t), "reacquisition",
                                          f"{float(np.hypot(*np.asarray(shift_ne)[:2])):.0f} m {what} after {gap:.0f} s "
                                          "without fixes: attitude and accelerometer bias reopened"))

    def _reopen(self, floors: np.ndarray) -> None:
        self._P = reopened_covariance(self._P, floors)

    def _ground_point_problem(self, t: float, payload: tuple) -> str | None:
        """The ground point's geometry against the current state (behind / above the camera …), or None."""
        x = self._x
        return gp_aid.geometry_problem(payload[0], np.array(x[0:3]), np.array(x[3:6]), self._rot(), t - self._t)

    def _position_equivalent(self, m: Measurement, t: float) -> Measurement:
        """A ground point as the drone position it implies with the current attitude (divergence recovery)."""
        x, dt = self._x, t - self._t
        p, v = np.array(x[0:3]), np.array(x[3:6])
        z_ne = p[:2] + v[:2] * dt + m.y
        return _pad(fix_aid.fix_measurement(t, z_ne, m.R, m.R_gate, p, v, dt))

    def _update(self, m: Measurement, S: np.ndarray | None = None) -> bool:
        """Joseph-form update and injection; False (and divergence) when it is not finite."""
        P = self._P
        H = m.H
        if S is None:
            S = H @ P @ H.T + m.R
        PHt = P @ H.T
        try:
            K = solve(S, PHt.T).T
        except np.linalg.LinAlgError:
            self._declare_divergence(m.t, f"singular innovation covariance in {m.source} update")
            return False
        dx = K @ m.y
        d = dx.tolist()
        # a finite sum means every term is finite; a non-finite one (or an overflow) asks numpy
        if not (math.isfinite(sum(d)) or np.all(np.isfinite(dx))):
            self._declare_divergence(m.t, f"non-finite correction in {m.source} update")
            return False
        IKH = self._I - K @ H
        P = IKH @ P @ IKH.T
        P += K @ m.R @ K.T
        P2 = P + P.T
        P2 *= 0.5
        self._P = P2
        self._inject(d)
        return self._check_health(m.source + " update")

    def _inject(self, dx) -> None:
        """Add the error state ``dx`` (20 floats, or an array) to the nominal state; ``P ← G P Gᵀ``."""
        d = dx.tolist() if isinstance(dx, np.ndarray) else dx
        x = self._x
        for i in range(6):
            x[i] += d[i]
        d6, d7, d8 = d[6], d[7], d[8]
        # q ← δq ⊗ q (global, NED-frame error), δq = _quat_exp(δθ), written out as in _quat_exp / _quat_mul
        a = math.sqrt(d6 * d6 + d7 * d7 + d8 * d8)
        if a < 1e-12:
            aw, ax, ay, az = 1.0, 0.5 * d6, 0.5 * d7, 0.5 * d8
        else:
            sa = math.sin(0.5 * a) / a
            aw, ax, ay, az = math.cos(0.5 * a), d6 * sa, d7 * sa, d8 * sa
        bw, bx, by, bz = x[6], x[7], x[8], x[9]
        q0 = aw * bw - ax * bx - ay * by - az * bz
        q1 = aw * bx + ax * bw + ay * bz - az * by
        q2 = aw * by - ax * bz + ay * bw + az * bx
        q3 = aw * bz + ax * by - ay * bx + az * bw
        n = math.sqrt(sum((q0 * q0, q1 * q1, q2 * q2, q3 * q3)))
        x[6], x[7], x[8], x[9] = q0 / n, q1 / n, q2 / n, q3 / n
        for i in range(9, N_ERR):
            x[i + 1] += d[i]
        # G = I with G_θθ = I − ½[δθ]× (each entry 0 − ½·s, as the block subtraction gives)
        G = self._I.copy()
        G[6, 7] = 0.0 - 0.5 * -d8
        G[6, 8] = 0.0 - 0.5 * d7
        G[7, 6] = 0.0 - 0.5 * d8
        G[7, 8] = 0.0 - 0.5 * -d6
        G[8, 6] = 0.0 - 0.5 * -d7
        G[8, 7] = 0.0 - 0.5 * d6
        P = G @ self._P @ G.T
        P2 = P + P.T
        P2 *= 0.5
        self._P = P2

    # ------------------------------------------------------------------ health, resets

    def _check_health(self, where: str) -> bool:
        # the states' sum is finite exactly when every state is (they are far below the ~1e308 where
        # a finite sum could overflow); likewise P's sum (a dot product with ones): finite → all
        # entries finite; non-finite → numpy's exact test decides (an overflow of finite entries)
        P = self._P
        if not (math.isfinite(P.ravel().dot(self._ones)) or np.isfinite(P).all()) or not math.isfinite(sum(self._x)):
            return self._declare_divergence(self._t, f"non-finite state or covariance after {where}")
        d = P.diagonal().tolist()
        if min(d) <= 0.0:
            return self._declare_divergence(self._t, f"non-positive covariance diagonal after {where}")
        sigma_h = math.sqrt(d[0] + d[1])
        if not self._replaying:
            self._check_vertical(self._t, d[2])
        if sigma_h > self.config.max_position_sigma_m:
            return self._declare_divergence(self._t, f"horizontal σ {sigma_h:.0f} m beyond bound after {where}")
        if not self._diverged and not self._replaying:
            self._last_healthy = (list(self._x), P.copy())
        return True

    def _declare_divergence(self, t: float, detail: str) -> bool:
        if not self._diverged:
            self._diverged = True
            if not self._replaying:
                self._reset_rule.clear()
                self.counters["divergence"] += 1
                self.events.append(EstimatorEvent(float(t), "divergence", detail))
        if not all(math.isfinite(c) for c in self._x) or not np.all(np.isfinite(self._P)):
            x_good, P_good = self._last_healthy
            self._x, self._P = list(x_good), P_good.copy()
        return False

    def _recover_from_fix(self, event: tuple, m: Measurement) -> AidStatus:
        """Divergence recovery (:mod:`navfuse.aiding.reset`): never from one fix — once several
        fixes agree on one motion relative to the (diverged) prediction, position and velocity
        are reset to it, the rest of the covariance to the initial-style prior."""
        kind, t, payload, _ = event
        R_gate = m.R if m.R_gate is None else m.R_gate
        reset = self._reset_rule.observe_diverged(t, m.y[:2], R_gate[:2, :2], t_now=self._t)
        if reset is None:
            self._epochs[-1].events.append((kind, t, payload, False))
            return self._log(nominal_status(m, m.R, float("nan"), False, "diverged"))
        dp, dv = reset.position_shift_at(self._t), reset.velocity_shift_at(self._t)
        self._x[0] += float(dp[0])
        self._x[1] += float(dp[1])
        if reset.R_v_ne is not None:
            self._x[3] += float(dv[0])
            self._x[4] += float(dv[1])
        self._P = self._recovery_prior(reset.R_ne)
        if reset.R_v_ne is not None:
            self._P[3:5, 3:5] = np.diag(np.maximum(np.diag(reset.R_v_ne), 1.0))
        self._diverged = False
        self.reset_counter += 1
        self.events.append(EstimatorEvent(float(t), "recovery", "after divergence: " + reset.detail, reset.fix_times))
        self._epochs[-1].events.append(("recovery", t, (list(self._x[0:6]), self._P.copy()), True))
        self._last_healthy = (list(self._x), self._P.copy())
        return self._log(nominal_status(m, m.R, 0.0, True, "recovery"))

    def _augmented(self, cov15: np.ndarray) -> np.ndarray:
        P = np.zeros((N_ERR, N_ERR))
        P[:N_NAV, :N_NAV] = cov15
        P[BARO_IDX, BARO_IDX] = self.config.baro_bias_sigma0_m**2
        P[HEAD_IDX, HEAD_IDX] = self.config.heading_bias_sigma0_rad**2
        sg = max(self.config.imu.gyro_scale_sigma0, GYRO_SCALE_SIGMA_FLOOR)
        P[SG_IDX:SG_IDX + 3, SG_IDX:SG_IDX + 3] = np.eye(3) * sg**2
        return P

    def _recovery_prior(self, R_ne: np.ndarray) -> np.ndarray:
        n = self.config.imu
        P = self._augmented(np.zeros((N_NAV, N_NAV)))
        P[0:2, 0:2] = R_ne
        P[2, 2] = 100.0
        P[3:6, 3:6] = np.eye(3) * 25.0
        P[6:9, 6:9] = np.eye(3) * math.radians(10.0) ** 2
        P[9:12, 9:12] = np.eye(3) * n.accel_bias_sigma0**2
        P[12:15, 12:15] = np.eye(3) * n.gyro_bias_sigma0**2
        return P

    def _track_rejections(self, status: AidStatus, m: Measurement) -> AidStatus:
        """Apply the re-acquisition rule (:mod:`navfuse.aiding.reset`) after a fix's gate decision;
        the fix that completes a reset is reported fused (``reason="reset_to_fixes"``)."""
        if self._replaying:
            return status
        R_gate = m.R if m.R_gate is None else m.R_gate
        reset = self._reset_rule.observe(status, m.t, m.y, R_gate, t_now=self._t)
        if reset is None:
            return status
        R_v = reset.R_v_ne
        payload = (reset.position_shift_at(self._t), reset.R_ne, reset.velocity_shift_at(self._t) if R_v is not None else None,
                   R_v, self._reopen_floors() if reset.reopen_attitude else None)
        self._shift_position(*payload)
        self._epochs[-1].events.append(("reset", m.t, payload, True))
        self.reset_counter += 1
        self.events.append(EstimatorEvent(float(m.t), "reset_to_fixes", reset.detail, reset.fix_times))
        return dataclasses.replace(status, fused=True, reason="reset_to_fixes")

    def _reopen_floors(self) -> np.ndarray:
        """1σ floors (attitude δθ_ned, accelerometer bias) a reset reopens to (ResetConfig)."""
        r, n = self.config.reset, self.config.imu
        return np.r_[r.reopen_tilt_sigma_rad, r.reopen_tilt_sigma_rad, r.reopen_yaw_sigma_rad, [n.accel_bias_sigma0] * 3]

    def _shift_position(self, shift_ne: np.ndarray, R_ne: np.ndarray, shift_v_ne=None, R_v_ne=None, floors=None) -> None:
        """Reset-to-fixes: position (and, when the fixes drifted, horizontal velocity) shifted,
        their rows and columns of ``P`` replaced by the reset's covariance; ``floors`` (σ of
        δθ_ned and δb_a) reopens attitude and accelerometer bias to at least those, cross terms dropped."""
        self._x[0] += float(shift_ne[0])
        self._x[1] += float(shift_ne[1])
        if R_v_ne is not None:
            self._x[3] += float(shift_v_ne[0])
            self._x[4] += float(shift_v_ne[1])
        self._P = reset_covariance(self._P, R_ne, R_v_ne, floors)
