"""Factor-graph backend (``gtsam``): IMU preintegration between keyframes, solved
incrementally with iSAM2 inside a fixed lag.

Graph
-----
* Keyframes ``k`` at ``EstimatorConfig.keyframe_rate_hz`` (10 Hz default), each with
  pose ``X(k)`` (``gtsam.Pose3``: ``R_nb``, ``p_ned``), velocity ``V(k)`` (NED, m/s) and
  IMU bias ``B(k)`` (``imuBias.ConstantBias``: accelerometer m/s², gyro rad/s).
* ``CombinedImuFactor`` between consecutive keyframes from
  ``PreintegratedCombinedMeasurements`` with ``PreintegrationCombinedParams.MakeSharedD``
  (NED, gravity ``+g`` down; GTSAM 4.3 default ``Logmap`` error mode). The bias random
  walk lives inside the combined factor.
* Fixes: a horizontal-only factor on ``(X, V)`` (:mod:`.factor_graph_factors`), noise
  = the fix covariance inflated by its confidence
  (:func:`~navfuse.estimators.base.fix_covariance_from_confidence`), wrapped in a Huber
  robust model (``HUBER_K``) — after a χ² pre-gate on the innovation against the
  smoother's marginal covariance (gate on the *reported* covariance, as the ESKF). A partial (2-D) factor rather than a 3-D ``GPSFactor``
  with a huge vertical σ: no artificial information, and the fix's NE cross-covariance
  is kept exactly. A GNSS-like fix that carries an altitude becomes one 3-D factor
  (``fix_altitude``: the geodetic height of :mod:`navfuse.aiding.altitude`), as in the
  ESKF — without it the baro bias kept its 2 m prior and the vertical σ was 1.9 m for
  0.5 m of error (3-D NEES below the band 11 % of the time on dev seed 11).
* Camera fixes with a ground point (``Fix.ground_point``): a 2-D ``ground_point`` factor on
  ``(X, V)`` through the camera model (:mod:`navfuse.aiding.ground_point`; Jacobians on the
  Pose3 tangent in :func:`.factor_graph_factors.ground_point_error`) in place of the fix
  factor, same gate, Huber model and confidence inflation; a fix's heading
  (``Fix.yaw_rad``) a 1-D ``fix_heading`` yaw factor without the magnetometer's bias key
  (σ floored at ``heading_sigma_floor_rad``, inflated by the confidence).
* Baro: altitude factor (1-D), odometry: body-frame velocity factor (3-D), heading:
  yaw factor (1-D); each χ²-gated at ``aid_gate`` (checks and linearised measurement
  models from :mod:`navfuse.aiding`, shared with the ESKF). Baro and heading carry an
  additive sensor bias (``z = h(x) + b``): one scalar key per sensor per
  ``SENSOR_BIAS_SEGMENT_S`` (1 s), chained by random-walk ``BetweenFactorDouble``s with
  the ESKF's ``baro_bias_*``/``heading_bias_*`` σ; without them a 1° magnetometer bias
  turns odometry into ~0.5 m/s of cross-track drift (measured: 7.9 m → 3.1 m horizontal
  RMSE on the acceptance study).
* A measurement valid at ``t`` is attached to the keyframe nearest ``t`` (past keyframes
  up to the lag for late fixes, or the next keyframe) and predicted there with the
  keyframe's velocity, ``p(t) ≈ p_k + v_k (t − t_k)``; so a fix 1 s late lands where it
  belongs. With ``EstimatorConfig.fix_update_at_once`` a fused fix is added at once
  (:meth:`FactorGraphEstimator._update_now`: a keyframe at
  the latest IMU sample, or a smoother update with the new factor alone), so
  :meth:`~FactorGraphEstimator.estimate` reflects it right after ``feed_fix``; the other aids
  wait for the next keyframe.
* ``gtsam.IncrementalFixedLagSmoother`` with ``smoother_lag_s`` marginalises old
  keyframes, so cost and memory stay flat; single keys are read after each update.
  Keys expire in 1 s batches (``MARGINALIZE_BATCH_S``; the window is 5–6 s): marginalising
  at every update made the smoother re-order the tree so that, with the sensor-bias
  keys, updates degraded from 0.4 ms to ~9 ms in stretches (see ``_expiry_stamp``).

Lag
---
``smoother_lag_s`` (5 s) while odometry is fused; with ``smoother_lag_without_odometry_s`` set
(e.g. 20 s; off by default: it helps seed 1 and hurts seed 2, below), that lag
once none has been fused for ``smoother_lag_s`` (``IncrementalFixedLagSmoother.setSmootherLag``
at the next keyframe; back to 5 s with the next odometry — a one-off larger marginalisation).
The cause of the factor graph's inconsistency without odometry, traced on the acceptance
study's seed 1 (1 Hz fixes, two 60 s dropouts, baro and heading, no odometry): through the
first dropout the ESKF's tilt σ grows 0.38 → 0.76° (north) and 0.39 → 0.73° (east) — what the
gyro-bias random walk gives, √(q² T³/3) = 0.6° in 60 s for q = 3.9e-5 rad/s²/√Hz — while the
5 s fixed-lag smoother's stays at 0.37 → 0.40° and 0.37 → 0.37°: information the data do not
hold, which every marginalisation freezes into the prior on the oldest keyframe at the
linearisation point of its time (the known inconsistency of fixed-lag smoothers; first-estimate
Jacobians would be the full cure, and the Python ``IncrementalFixedLagSmoother`` has none). It
ended the dropout 179 m off at a claimed σ_h of 108 m with 6.7 m/s of velocity error (ESKF
78 / 133 m, 3.4 m/s) and made 26.4 m RMSE against the ESKF's 15.9 m. With a 20 s lag the east
tilt σ grows as the ESKF's (0.36 → 0.72°), the dropout ends 69 m off at σ_h 112 m, and the RMSE
is 15.7 m, NEES in band 0.939 (ESKF 0.943), at 2.7× the CPU (112 vs 42 s for the 600 s
flight). But on seed 2 the 20 s lag makes 37.2 m (NEES in band 0.952) where the 5 s lag makes
11.4 m and the ESKF 25.3 m: a longer lag is not the cure, and what else differs on seed 2 is
not traced. With odometry the velocity aid observes what the marginal prior would otherwise
over-state, the two backends agree within centimetres at 5 s, and from the first odometry
sample the lag is 5 s, before any key is old enough to leave the window, so the estimates are
those of the plain 5 s smoother bit for bit (``lag_changes`` counts the switches).

Covariance
----------
iSAM2's joint marginal of a keyframe's ``X`` (tangent ``[δθ_b, δt_b]`` at the key's
linearisation point θ), ``V`` and ``B`` (cross terms included) is mapped into NavEstimate's
15×15 order: ``δp_ned = R_θ δt_b``, ``δθ_ned = R J_r(δθ) δθ_b`` (``R`` the estimate's
attitude, ``R_θ`` the linearisation point's; see ``_key_covariance``).

Re-anchoring
------------
iSAM2 holds the keys tied to the fixed lag's linear marginal at their linearisation points.
When an update moves such a key beyond :data:`REANCHOR_DELTA` (0.02 rad, 10 m, 10 m/s) — a
fix after a gap, or, without a height source, any horizontal fix moving the km-wide
vertical — the smoother restarts on its newest keyframe from its estimate and joint
marginal (:meth:`FactorGraphEstimator._reanchor`; not while a baro is fused), because the IMU factor beside the held key is
otherwise linearised where it is violated by hundreds of metres and couples attitude to
position through that residual. Every restart's prior is one joint Gaussian on
``(X, V, B)`` whose position error is in NED (:func:`.factor_graph_factors.ned_prior_error`).
The same mechanism, smaller, is what the smoother does without odometry while a baro is fused
(traced on seed 1 of the fusion study: through the first dropout the held keys drift 7–31 m and
up to 0.015 rad from their linearisation points, the tilt σ stays at 0.37–0.55° where the ESKF's
grows to 0.76°, and the tilt estimate misses the correction the ESKF makes in the 26° turn at
211–217 s); ``EstimatorConfig.reanchor_with_height_source`` (off by default, see its comment and
``docs/reacquisition.md``) re-anchors then too, at :data:`REANCHOR_DELTA_WITH_HEIGHT`, with the
sensor biases inside the joint prior. :meth:`FactorGraphEstimator.estimate` adds the
pending preintegration's covariance and the ``δp += δv·Δt`` coupling since the keyframe.

Failures
--------
Bad inputs are counted in :attr:`~navfuse.estimators.base.Estimator.counters` and
skipped (the counter names of :mod:`navfuse.aiding`'s checks, as the ESKF). A GTSAM
``IndeterminantLinearSystem`` (or any solver error) or a non-finite state is a
divergence: counted (``"divergence"``), logged in ``events``, the smoother restarted
from the last good estimate propagated to now with a wide prior (:data:`WIDE_PRIOR_SIGMA`),
``reset_counter`` incremented. A horizontal σ beyond ``max_position_sigma_m`` is a
divergence too; the position is then recovered once several fixes agree
(:mod:`navfuse.aiding.reset`, ``reason="recovery"``), never from the next fix alone. A run
of gate rejections whose innovations agree with one another (an offset, a linear or a
quadratic drift), judged in time, triggers a reset to the fixes (``ResetConfig``,
``"reset_to_fixes"``), which also reopens velocity, attitude and bias covariances to the
wide floors and the reset floors.

Not modelled: IMU scale-factor and misalignment errors (the simulator's consumer grade
has 5e-3 and 2 mrad).

(The dev-seed measurements quoted in this module were taken on flights flown before the
simulator's steady-wind fix — turbulence only; the README's acceptance numbers are
re-measured with the wind.)

Without odometry (IMU, baro and heading through a 60 s fix dropout) the smoother used to
gain tilt information from the baro in wings-level flight (dev seed 11, 234–260 s: tilt σ
6.2 → 4.8 mrad while the ESKF's grew 8.3 → 11.5 mrad on the same data; without the baro
the two agreed to 2 %): the known inconsistency of fixed-lag smoothers that relinearise
variables tied to a marginal prior frozen at older linearisation points. Per-type
relinearisation thresholds (:data:`ISAM2_RELINEARIZE_THRESHOLDS`) keep position and
velocity linearised where they were unless a large correction comes; the no-odometry
error is now close to the ESKF's (dev seeds 11–20: 25.4 vs 23.5 m RMSE mean) instead of
36.9 m with one divergence. First-estimate Jacobians would be the full cure; the Python
``IncrementalFixedLagSmoother`` does not offer them. On seeds 16–35 the smoother still ends
some no-odometry dropouts overconfident (27, 34: error ≈ 3σ) and refuses the returning
fixes; it used to reset with its drifted velocity and lose the track (8–11 km), until the
reset rule learned to correct the velocity from the drift of the rejected innovations
(:mod:`navfuse.aiding.reset`): 50 and 55 m now, mean 36.2 m over 16–35 (ESKF 29.9 m).
With odometry both backends agree within a few cm.

Tried for the no-odometry weakness (flights with the wind, 120 s dropouts; the
ESKF makes 117 / 102 / 81 m RMSE on seeds 1–3, this backend 326 / 264 / 289 m, and 113 against
214 m mean on dev seeds 11–15). Without the baro the two backends agree (seed 1: 314 vs
325 m): the smoother's extra, false tilt information comes with the altitude factors (tilt
error 38 mrad at σ 1.9 mrad late in the first dropout of seed 1). Not kept, each measured:
a Kalman "re-anchor" of the first fix after a dropout at "now" with a fresh smoother under
one joint (X, V, B) prior — it fixed the slow recovery after the dropout on seed 1 (326 →
228 m) but nothing on seeds 2–3 and cost +9 % on the 60 s acceptance dropouts; attitude
relinearisation 0.05 rad instead of 0.01 (seed 1: 175 m, but seed 2's 60 s study 11 → 33 m);
smoother lag 1.5 / 2.5 / 5 s (seeds 11–15: catastrophic / 460 / 214 m mean); 0.1 s
sensor-bias segments instead of 1 s (169 vs 214 m mean over 11–15, 3 of 5 seeds better,
updates slower). The cure is consistent marginalisation (first-estimate Jacobians on the
keys tied to the marginal factor), which the Python ``IncrementalFixedLagSmoother`` lacks.
"""

from __future__ import annotations

import bisect
import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np

from navfuse.aiding import baro as baro_aid
from navfuse.aiding import fix as fix_aid
from navfuse.aiding import ground_point as gp_aid
from navfuse.aiding import heading as heading_aid
from navfuse.aiding import odometry as odo_aid
from navfuse.aiding.reset import FixResetRule, consensus_hold_due, reacquisition_due, reopened_covariance, reset_covariance
from navfuse.aiding.gate import Measurement, gate_measurement, nominal_status, rejected_input
from navfuse.estimators import factor_graph_factors as ff
from navfuse.estimators.base import Estimator, EstimatorConfig, EstimatorEvent, chi2_threshold, fix_covariance_from_confidence
from navfuse.estimators.eskf import normal_gravity
from navfuse.estimators.factor_graph_factors import wrap_angle
from navfuse.records import AidStatus, Fix, GeoOrigin, ImuSample, NavEstimate

#: WGS-84 Earth rotation rate, rad/s; mean Earth radius, m (gravity tilt in the tangent frame).
OMEGA_IE = 7.292115e-5
EARTH_RADIUS_M = 6_371_000.0
#: Huber threshold on the whitened fix residual. Not the customary 1.345: the χ² pre-gate
#: already removes gross outliers, and the residual is whitened by the fix σ alone, so a
#: low k would down-weight the good fixes that pull the state back after a dropout
#: (measured on the acceptance study: 3.15 m RMSE at 1.345, 3.05 m at 3.0).
HUBER_K = 3.0
#: iSAM2 relinearisation thresholds on the tangent-space delta, per key type, and every how
#: many updates. Attitude relinearises at 0.01 rad: the IMU factor's Jacobians depend on it.
#: Position and velocity only at 5 m and 5 m/s: the factors are (nearly) linear in them, and
#: relinearising them at every 0.5 m moves their linearisation points away from the
#: marginal prior's, which the fixed lag keeps frozen — the inconsistency that let the
#: smoother gain tilt information from the baro in wings-level flight without odometry.
#: Measured on the acceptance study without odometry, dev seeds 11–20 (the ESKF: 23.5 m):
#: one threshold 0.5 for all gave RMSE mean 36.9 m on 11–15 and diverged to 10.8 km on
#: seed 19; these thresholds 25.4 m over 11–20, no divergence; with odometry unchanged
#: (2.47 → 2.43 m mean on 11–15).
ISAM2_RELINEARIZE_THRESHOLDS = {
    "x": (0.01, 0.01, 0.01, 5.0, 5.0, 5.0),  # Pose3 tangent [δθ (rad), δt (m)]
    "v": (5.0, 5.0, 5.0),  # m/s
    "b": (0.1, 0.1, 0.1, 0.1, 0.1, 0.1),  # accelerometer m/s², gyro rad/s
    "z": (0.5,),  # baro bias, m
    "h": (0.05,),  # heading bias, rad
}
ISAM2_RELINEARIZE_SKIP = 1
#: QR, not GTSAM's default Cholesky: with consumer-IMU gyro-bias random walks (σ ~ 1e-5 rad/s
#: per keyframe) Cholesky throws IndeterminantLinearSystem at the first keyframe (measured).
ISAM2_FACTORIZATION = "QR"
#: Baro (m) and heading (rad) sensor biases: one scalar per segment of this length, s,
#: chained by random-walk factors (``EstimatorConfig.*_bias_rw_*``).
SENSOR_BIAS_SEGMENT_S = 1.0
#: Keys leave the smoother window in batches of this many seconds (see ``_expiry_stamp``).
MARGINALIZE_BATCH_S = 1.0
SENSOR_BIAS_SYMBOL = {
    "baro": lambda segment: (ord("z") << 56) | segment,  # gtsam.Symbol("z", segment)
    "heading": lambda segment: (ord("h") << 56) | segment,
}
#: Re-anchor the smoother (:meth:`FactorGraphEstimator._reanchor`) when a key held at its
#: linearisation point by the fixed lag's marginal has moved beyond this from it: twice the
#: relinearisation thresholds of :data:`ISAM2_RELINEARIZE_THRESHOLDS` (attitude rad, position m,
#: velocity m/s).
REANCHOR_DELTA = {"theta_rad": 0.02, "p_m": 10.0, "v_mps": 10.0}
#: With ``EstimatorConfig.reanchor_with_height_source``: while a baro is fused and no odometry, the
#: held keys are re-anchored beyond these instead (the prior then keeps the sensor biases' cross terms;
#: see :meth:`FactorGraphEstimator._reanchor_if_due`). Without odometry the held keys of the fusion
#: study drift 7–30 m from their linearisation points in a dropout, below :data:`REANCHOR_DELTA`'s 10 m for
#: much of it; these are half the attitude relinearisation threshold and a fifth of the 10 m.
REANCHOR_DELTA_WITH_HEIGHT = {"theta_rad": 0.005, "p_m": 2.0, "v_mps": 1.0}
#: No re-anchoring while the baro bias is correlated with the state beyond this (a height source
#: is in use): the restart's prior would drop that correlation (see :meth:`FactorGraphEstimator._reanchor`).
REANCHOR_BIAS_CORRELATION = 0.01
#: Floors of the "wide prior" used when restarting after a divergence (1σ).
WIDE_PRIOR_SIGMA = {"p_h": 100.0, "p_d": 20.0, "v": 5.0, "theta": 0.05, "b_a": 0.1, "b_g": 0.01}


@dataclass
class _Pending:
    """A measurement waiting for the smoother update that adds its factor."""

    key_index: int
    kind: str
    t: float
    measurement: object
    noise_model: object


def ned_covariance_from_keys(R_nb: np.ndarray, cov_pose: np.ndarray, cov_v: np.ndarray, cov_b: np.ndarray) -> np.ndarray:
    """15×15 NavEstimate covariance [δp, δv, δθ_ned, δb_a, δb_g] from per-key marginals.

    ``cov_pose`` is 6×6 in Pose3's tangent ``[δθ_b, δt_b]``; ``δp = R δt_b``, ``δθ_n = R δθ_b``.
    """
    T = np.zeros((6, 6))  # [δp, δθ_n] = T [δθ_b, δt_b]
    T[0:3, 3:6] = R_nb
    T[3:6, 0:3] = R_nb
    pose_ned = T @ cov_pose @ T.T
    cov = np.zeros((15, 15))
    cov[0:3, 0:3] = pose_ned[0:3, 0:3]
    cov[0:3, 6:9] = pose_ned[0:3, 3:6]
    cov[6:9, 0:3] = pose_ned[3:6, 0:3]
    cov[6:9, 6:9] = pose_ned[3:6, 3:6]
    cov[3:6, 3:6] = cov_v
    cov[9:15, 9:15] = cov_b
    return 0.5 * (cov + cov.T)


def ned_covariance_from_joint(R_nb: np.ndarray, cov_tangent: np.ndarray) -> np.ndarray:
    """15×15 NavEstimate covariance from the joint marginal of (X, V, B) in GTSAM's
    tangent order ``[δθ_b, δt_b, δv, δb_a, δb_g]``: ``δp = R δt_b``, ``δθ_n = R δθ_b``."""
    M = _ned_map(R_nb)
    cov = M @ cov_tangent @ M.T
    return 0.5 * (cov + cov.T)


def _ned_map(R_nb: np.ndarray) -> np.ndarray:
    """The linear map of :func:`ned_covariance_from_joint`: GTSAM tangent ``[δθ_b, δt_b, δv, δb]`` → NED order."""
    M = np.zeros((15, 15))
    M[0:3, 3:6] = R_nb
    M[3:6, 6:9] = np.eye(3)
    M[6:9, 0:3] = R_nb
    M[9:15, 9:15] = np.eye(6)
    return M


def pose_covariance_from_ned(R_nb: np.ndarray, cov_ned: np.ndarray) -> np.ndarray:
    """Inverse of :func:`ned_covariance_from_keys` for the pose block: 6×6 in ``[δθ_b, δt_b]``."""
    idx = np.r_[6:9, 0:3]  # [δθ_n, δp]
    block = cov_ned[np.ix_(idx, idx)]
    T = np.zeros((6, 6))
    T[0:3, 0:3] = R_nb.T
    T[3:6, 3:6] = R_nb.T
    out = T @ block @ T.T
    return 0.5 * (out + out.T)


class FactorGraphEstimator(Estimator):
    """GTSAM fixed-lag smoother over IMU-preintegrated keyframes (see module doc).

    ``gravity_mps2``: gravity magnitude for preintegration, m/s² (default: normal gravity
    at the origin's latitude and the height given to :meth:`initialize`). Preintegration
    takes one constant gravity vector; the position dependence (tilt toward the Earth's
    centre, free-air change) is fed in as a specific-force correction per keyframe
    (:meth:`_gravity_correction`) unless ``gravity_mps2`` is given (flat-Earth tests).
    With ``config.earth_rotation`` the gyro is taken to read inertial rates and GTSAM's
    Coriolis terms use the Earth rate in NED at the origin.
    ``update_times_s`` records the wall time of every keyframe update (smoother update +
    reading the newest keys and their marginals), s, and ``update_cpu_s`` the calling
    thread's CPU time of the same (what the update costs, whatever else the machine runs).
    """

    def __init__(
        self,
        origin: GeoOrigin,
        config: EstimatorConfig | None = None,
        *,
        gravity_mps2: float | None = None,
    ) -> None:
        import gtsam

        super().__init__(origin, config or EstimatorConfig(backend="gtsam"))
        self._gtsam = gtsam
        lat0 = np.radians(origin.lat_deg)
        self._gravity_given = gravity_mps2 is not None
        self.gravity_mps2 = float(gravity_mps2) if gravity_mps2 is not None else normal_gravity(lat0, origin.h_m)
        self._omega_ie_n = OMEGA_IE * np.array([np.cos(lat0), 0.0, -np.sin(lat0)])
        self.update_times_s: list[float] = []
        self.update_cpu_s: list[float] = []
        self._kept_estimate = None  # (key, the state's objects, NavEstimate): see _committed_estimate
        self._keyframe_dt = 1.0 / self.config.keyframe_rate_hz
        self._pim_params = self._make_pim_params()
        self._initialized = False
        self._diverged = False
        self._reset_rule = FixResetRule(self.config.reset)
        self._t_last_fix_fused = -np.inf
        self._fix_fused_since_init = True
        self._t_last_odometry = -np.inf
        self._lag_s = self._wanted_lag_s(-np.inf)
        #: How often the smoother lag switched (module doc, "Lag").
        self.lag_changes = 0
        #: How often the smoother was re-anchored on its newest keyframe (:meth:`_reanchor`).
        self.reanchors = 0

    # ----------------------------------------------------------------------------------
    # setup
    # ----------------------------------------------------------------------------------

    def _make_pim_params(self):
        gtsam = self._gtsam
        imu = self.config.imu
        params = gtsam.PreintegrationCombinedParams.MakeSharedD(self.gravity_mps2)
        params.setAccelerometerCovariance(np.eye(3) * imu.accel_noise**2)
        params.setGyroscopeCovariance(np.eye(3) * imu.gyro_noise**2)
        params.setIntegrationCovariance(np.eye(3) * 1e-8)
        params.setBiasAccCovariance(np.eye(3) * imu.accel_bias_rw**2)
        params.setBiasOmegaCovariance(np.eye(3) * imu.gyro_bias_rw**2)
        if self.config.earth_rotation:
            params.setOmegaCoriolis(self._omega_ie_n)
        return params

    def _new_smoother(self):
        gtsam = self._gtsam
        isam_params = gtsam.ISAM2Params()
        thresholds = gtsam.ISAM2ThresholdMap()
        for key_type, values in ISAM2_RELINEARIZE_THRESHOLDS.items():
            thresholds.insert((key_type, np.asarray(values, dtype=float)))
        isam_params.setRelinearizeThreshold(thresholds)
        isam_params.relinearizeSkip = ISAM2_RELINEARIZE_SKIP
        isam_params.setFactorization(ISAM2_FACTORIZATION)
        isam_params.findUnusedFactorSlots = True  # reuse removed factors' slots: flat memory
        return gtsam.IncrementalFixedLagSmoother(self._lag_s, isam_params)

    def _wanted_lag_s(self, t: float) -> float:
        """The smoother lag at ``t``: ``smoother_lag_s`` while odometry was fused within the last
        ``smoother_lag_s``, else ``smoother_lag_without_odometry_s`` (module doc, "Lag")."""
        long_lag = self.config.smoother_lag_without_odometry_s
        if long_lag is None or t - self._t_last_odometry <= self.config.smoother_lag_s:
            return self.config.smoother_lag_s
        return long_lag

    def _adapt_lag(self) -> None:
        lag = self._wanted_lag_s(self._t_imu)
        if lag != self._lag_s:
            self._smoother.setSmootherLag(lag)
            self._lag_s = lag
            self.lag_changes += 1

    @property
    def smoother_lag_s(self) -> float:
        """The smoother lag in force, s."""
        return self._lag_s

    @property
    def initialized(self) -> bool:
        return self._initialized

    def initialize(self, t: float, p_ned: np.ndarray, v_ned: np.ndarray, q_nb: np.ndarray, cov: np.ndarray) -> None:
        """Start at ``t`` from ``p_ned`` (m), ``v_ned`` (m/s), ``q_nb`` (w, x, y, z) and a 15×15 ``cov``."""
        gtsam = self._gtsam
        cov = np.asarray(cov, dtype=float)
        if not fix_aid.is_valid_covariance(cov, 15):
            raise ValueError("FactorGraphEstimator.initialize: cov must be a finite, symmetric, positive-definite 15x15 matrix")
        if not self._gravity_given:  # free-air gravity at the starting height (6e-4 m/s² per 200 m)
            self.gravity_mps2 = normal_gravity(np.radians(self.origin.lat_deg), self.origin.h_m - float(p_ned[2]))
            self._pim_params = self._make_pim_params()
        q = np.asarray(q_nb, dtype=float)
        q = q / np.linalg.norm(q)
        rot = gtsam.Rot3.Quaternion(q[0], q[1], q[2], q[3])
        state = gtsam.NavState(rot, np.asarray(p_ned, float), np.asarray(v_ned, float))
        self._key_index = -1
        self._restart(float(t), state, gtsam.imuBias.ConstantBias(), cov)
        self._t_last_fix_fused = float(t)
        self._fix_fused_since_init = True  # a caller's start is trusted; self-initialisation clears it
        self._tentative = None
        self._initialized = True

    def _restart(self, t: float, state, bias, cov_ned: np.ndarray, sensor_bias=None, *, reanchor: bool = False,
                 joint_cov: np.ndarray | None = None) -> None:
        """Fresh smoother with a prior on a new keyframe at ``t`` (used by init, reset, recovery, re-anchoring).

        The prior is one joint Gaussian on ``(X, V, B)`` with the 15×15 ``cov_ned`` (cross terms
        kept) in the NED error of :func:`.factor_graph_factors.ned_prior_error` — position error in
        NED, not in the body frame of a Pose3 prior (see :meth:`_reanchor`). ``sensor_bias``:
        {"baro"|"heading": (mean, variance)} to carry over, each its own prior (cross terms with
        the state dropped); None → zero mean with the configured turn-on σ. ``reanchor``: keep the fix-reset rule's state and the measurements queued for later keyframes.
        ``joint_cov``: the (15 + sensor biases)² covariance of one joint prior on (X, V, B) and the
        sensor biases (in ``SENSOR_BIAS_SYMBOL``'s order, cross terms kept) instead of separate priors.
        """
        gtsam = self._gtsam
        from gtsam.symbol_shorthand import B, V, X

        k = self._key_index + 1
        R = state.attitude().matrix()
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        _insert_keyframe(values, k, state.pose(), state.velocity(), bias)
        timestamps = {X(k): t, V(k): t, B(k): t}
        self._segment = self._segment + 1 if hasattr(self, "_segment") else 0
        if sensor_bias is None:
            sensor_bias = {kind: (0.0, sigma0**2) for kind, (sigma0, _) in self._sensor_bias_model().items()}
        extra_keys = []
        for kind, (mean, variance) in sensor_bias.items():
            key = SENSOR_BIAS_SYMBOL[kind](self._segment)
            if joint_cov is None:
                graph.add(gtsam.PriorFactorDouble(key, float(mean), gtsam.noiseModel.Isotropic.Sigma(1, float(np.sqrt(variance)))))
            extra_keys.append(key)
            values.insert(key, c=float(mean))  # the double overload by name (see _insert_keyframe)
            timestamps[key] = t
        if joint_cov is None:
            graph.add(ff.make_ned_prior([X(k), V(k), B(k)], R, np.asarray(state.position(), float),
                                        np.asarray(state.velocity(), float), np.asarray(bias.vector(), float),
                                        np.zeros(0), 0.5 * (cov_ned + cov_ned.T)))
        else:  # one joint prior on (X, V, B) and the sensor biases, in SENSOR_BIAS_SYMBOL's order
            assert list(sensor_bias) == list(SENSOR_BIAS_SYMBOL)
            means = np.array([float(sensor_bias[kind][0]) for kind in SENSOR_BIAS_SYMBOL])
            graph.add(ff.make_ned_prior([X(k), V(k), B(k), *extra_keys], R, np.asarray(state.position(), float),
                                        np.asarray(state.velocity(), float), np.asarray(bias.vector(), float),
                                        means, 0.5 * (joint_cov + joint_cov.T)))
        self._smoother = self._new_smoother()
        try:
            self._smoother.update(graph, values, timestamps)
        except RuntimeError:  # a prior GTSAM cannot factor: retry once from the wide floors
            self.counters["restart_prior_rejected"] += 1
            floors = widen_covariance(np.full((15, 15), np.nan))
            if np.allclose(cov_ned, floors):
                raise
            self._segment -= 1
            self._restart(t, state, bias, floors, sensor_bias, reanchor=reanchor)  # the floors: no joint prior
            return
        self._sensor_bias = dict(sensor_bias)
        self._key_segment = {k: self._segment}
        self._t_next_segment = t + SENSOR_BIAS_SEGMENT_S
        self._key_index = k
        self._key_times = {k: t}
        # queued for the next keyframe (index k before the restart, whose index the new one took)
        pending = [dataclasses.replace(i, key_index=i.key_index + 1) for i in getattr(self, "_pending", []) if i.key_index >= k]
        self._pending: list[_Pending] = pending if reanchor else []
        self._t_imu = t
        self._t_next_keyframe = t + self._keyframe_dt
        self._omega_b = np.zeros(3)
        self._state_k, self._bias_k, self._cov_k = state, bias, 0.5 * (cov_ned + cov_ned.T)
        self._baro_correlation = 0.0  # the restart's priors are uncorrelated
        self._joint_k = joint_cov if joint_cov is not None else np.block(
            [[self._cov_k, np.zeros((15, len(sensor_bias)))],
             [np.zeros((len(sensor_bias), 15)), np.diag([float(v) for _, v in sensor_bias.values()])]])
        self._pim = gtsam.PreintegratedCombinedMeasurements(self._pim_params, bias)
        self._gravity_correction_b = self._gravity_correction(state)
        self._gravity_correction_f = tuple(self._gravity_correction_b.tolist())
        self._previous_window = None
        if not reanchor:
            self._reset_rule.clear()

    # ----------------------------------------------------------------------------------
    # IMU and keyframes
    # ----------------------------------------------------------------------------------

    def feed_imu(self, sample: ImuSample) -> None:
        """Integrate one sample over ``(t_prev, t]`` (specific force m/s², rate rad/s, body FRD)."""
        if self._tentative is not None:
            self._tentative.feed_imu(sample)
        f_b = np.asarray(sample.f_b, dtype=float)
        omega_b = np.asarray(sample.omega_b, dtype=float)
        if not (np.isfinite(sample.t) and np.all(np.isfinite(f_b)) and np.all(np.isfinite(omega_b))):
            self.counters["imu_nonfinite"] += 1
            return
        if not self._initialized:
            self._buffer_imu_before_init(sample)
            return
        self._integrate(float(sample.t), f_b, omega_b)

    def _integrate(self, t: float, f_b: np.ndarray, omega_b: np.ndarray) -> None:
        """Preintegrate one finite sample of an initialised filter; a keyframe when it is due."""
        dt = t - self._t_imu
        if dt <= 0.0:
            self.counters["imu_time_duplicate" if dt == 0.0 else "imu_time_backwards"] += 1
            return
        self._pim.integrateMeasurement(f_b + self._gravity_correction_b, omega_b, dt)
        self._t_imu = t
        self._omega_b = omega_b
        if t >= self._t_next_keyframe - 0.25 * dt:
            self._add_keyframe()

    def feed_imu_rows(self, rows, start: int = 0, stop: int | None = None) -> None:
        """:meth:`feed_imu` of each ``rows[k] = (t, f0, f1, f2, w0, w1, w2)`` (Python floats), ``start ≤ k < stop``:
        the same checks, counters and preintegration per sample, without a sample object and numpy's
        checks per sample (the runners' hot loop). While fixes are held for a consensus, or before
        initialisation, each sample goes through :meth:`feed_imu`."""
        stop = len(rows) if stop is None else stop
        isfinite, array = math.isfinite, np.array
        k = start
        while k < stop:
            if self._tentative is not None or not self._initialized:
                return super().feed_imu_rows(rows, k, stop)
            # _integrate(t, f, ω) of each sample up to the next keyframe, with what a keyframe changes
            # (the preintegration, the gravity correction, the grid) held in locals meanwhile; the gravity
            # correction is added in Python floats (the same doubles as numpy's sum)
            integrate, t_next = self._pim.integrateMeasurement, self._t_next_keyframe
            g0, g1, g2 = self._gravity_correction_f
            t_imu, omega_b = self._t_imu, None
            keyframe = False
            while k < stop:
                t, f0, f1, f2, w0, w1, w2 = rows[k]
                k += 1
                if not (isfinite(t) and isfinite(f0) and isfinite(f1) and isfinite(f2) and isfinite(w0)
                        and isfinite(w1) and isfinite(w2)):
                    self.counters["imu_nonfinite"] += 1
                    continue
                dt = t - t_imu
                if dt <= 0.0:
                    self.counters["imu_time_duplicate" if dt == 0.0 else "imu_time_backwards"] += 1
                    continue
                omega_b = array((w0, w1, w2))
                integrate(array((f0 + g0, f1 + g1, f2 + g2)), omega_b, dt)
                t_imu = t
                if t >= t_next - 0.25 * dt:
                    keyframe = True
                    break
            if omega_b is not None:
                self._t_imu, self._omega_b = t_imu, omega_b
            if keyframe:
                self._add_keyframe()

    def _add_keyframe(self) -> None:
        gtsam = self._gtsam
        from gtsam.symbol_shorthand import B, V, X

        start, start_cpu = time.perf_counter(), time.thread_time()
        i, j, t = self._key_index, self._key_index + 1, self._t_imu
        predicted = self._pim.predict(self._state_k, self._bias_k)
        graph = gtsam.NonlinearFactorGraph()
        graph.add(gtsam.CombinedImuFactor(X(i), V(i), X(j), V(j), B(i), B(j), self._pim))
        values = gtsam.Values()
        _insert_keyframe(values, j, predicted.pose(), predicted.velocity(), self._bias_k)
        self._key_times[j] = t
        t_expiry = self._expiry_stamp(t)
        timestamps = {X(j): t_expiry, V(j): t_expiry, B(j): t_expiry}
        self._extend_sensor_bias(j, t, graph, values, timestamps)
        self._add_pending_factors(graph, upto=j)
        last_good = (self._state_k, self._bias_k, self._cov_k, predicted)
        self._adapt_lag()
        try:
            self._smoother.update(graph, values, timestamps)
            self._key_index = j
            self._read_newest()
        except RuntimeError:  # IndeterminantLinearSystemException and kin
            self._recover_from_divergence(last_good, "GTSAM solver error in the smoother update")
            return
        self._prune_key_times()
        self._t_next_keyframe += self._keyframe_dt
        if self._t_next_keyframe <= t:  # after an IMU gap, re-anchor the grid
            self._t_next_keyframe = t + self._keyframe_dt
        self._check_bounds(last_good)
        self._reanchor_if_due()
        self.update_times_s.append(time.perf_counter() - start)
        self.update_cpu_s.append(time.thread_time() - start_cpu)

    @staticmethod
    def _expiry_stamp(t: float) -> float:
        """Smoother timestamp of a key made at ``t``: rounded up to ``MARGINALIZE_BATCH_S``.

        Keys then leave the window in batches, so most updates marginalise nothing and
        iSAM2 keeps its own "new keys last" ordering; ``IncrementalFixedLagSmoother``
        replaces that ordering whenever it marginalises, which with the sensor-bias keys
        let the newest keyframe sink into the Bayes tree (measured on the analytic flight:
        updates and marginals 0.4 → ~9 ms per update in stretches, constant factor count).
        """
        return float(math.ceil(t / MARGINALIZE_BATCH_S) * MARGINALIZE_BATCH_S)  # np.ceil's value, as an int

    def _sensor_bias_model(self) -> dict[str, tuple[float, float]]:
        """(1σ at start, random walk per √s) of the baro (m) and heading (rad) biases."""
        c = self.config
        return {"baro": (c.baro_bias_sigma0_m, c.baro_bias_rw_m), "heading": (c.heading_bias_sigma0_rad, c.heading_bias_rw_rad)}

    def _extend_sensor_bias(self, j: int, t: float, graph, values, timestamps) -> None:
        """Keyframe ``j`` uses the current bias segment; a new segment every
        ``SENSOR_BIAS_SEGMENT_S`` joins the last by a random-walk ``BetweenFactorDouble``.
        The segment in use has its timestamp refreshed so the lag never drops it."""
        gtsam = self._gtsam
        if t >= self._t_next_segment:
            previous, self._segment = self._segment, self._segment + 1
            segment_s = t - (self._t_next_segment - SENSOR_BIAS_SEGMENT_S)
            self._t_next_segment = t + SENSOR_BIAS_SEGMENT_S
            for kind, (_, rw) in self._sensor_bias_model().items():
                symbol = SENSOR_BIAS_SYMBOL[kind]
                sigma = max(rw * np.sqrt(segment_s), 1e-9)
                graph.add(gtsam.BetweenFactorDouble(symbol(previous), symbol(self._segment), 0.0, gtsam.noiseModel.Isotropic.Sigma(1, sigma)))
                values.insert(symbol(self._segment), c=float(self._sensor_bias[kind][0]))  # see _insert_keyframe
        for kind in SENSOR_BIAS_SYMBOL:
            timestamps[SENSOR_BIAS_SYMBOL[kind](self._segment)] = self._expiry_stamp(t)
        self._key_segment[j] = self._segment

    def _add_pending_factors(self, graph, upto: int) -> None:
        """Factors for the queued measurements on keyframes ≤ ``upto``.

        Baro samples on one keyframe (25 Hz baro, 10 Hz keyframes) become one factor at
        their inverse-variance mean of ``z`` and ``dt`` — the same least-squares term up to
        a constant and a negligible ``(dt_i − dt̄)²`` curvature in ``v_d`` — which keeps
        the number of Python factors per keyframe small.
        """
        keep: list[_Pending] = []
        baro_groups: dict[int, list[_Pending]] = {}
        for item in self._pending:
            if item.key_index > upto:
                keep.append(item)
            elif item.key_index not in self._key_times:
                self.counters[f"{item.kind}_missed_window"] += 1
            elif item.kind == "baro":
                baro_groups.setdefault(item.key_index, []).append(item)
            else:
                self._add_factor(graph, item.kind, item.key_index, item.t, item.measurement, item.noise_model)
        for key_index, items in baro_groups.items():
            weights = np.array([1.0 / float(i.noise_model.sigmas()[0]) ** 2 for i in items])
            z = float(np.dot(weights, [i.measurement for i in items]) / weights.sum())
            t = float(np.dot(weights, [i.t for i in items]) / weights.sum())
            noise = items[0].noise_model if len(items) == 1 else self._gtsam.noiseModel.Isotropic.Sigma(1, float(1.0 / np.sqrt(weights.sum())))
            self._add_factor(graph, "baro", key_index, t, z, noise)
        self._pending = keep

    def _add_factor(self, graph, kind: str, key_index: int, t: float, measurement, noise_model) -> None:
        from gtsam.symbol_shorthand import V, X

        keys = [X(key_index), V(key_index)]
        if kind in SENSOR_BIAS_SYMBOL:
            keys.append(SENSOR_BIAS_SYMBOL[kind](self._key_segment[key_index]))
        graph.add(ff.make_factor(kind, keys, t - self._key_times[key_index], measurement, noise_model, self.vertical.radius_m))

    def _read_newest(self) -> None:
        from gtsam.symbol_shorthand import B, V, X

        k = self._key_index
        pose = self._smoother.calculateEstimatePose3(X(k))
        velocity = self._smoother.calculateEstimateVector(V(k))
        self._bias_k = self._smoother.calculateEstimateConstantBias(B(k))
        self._state_k = self._gtsam.NavState(pose, velocity)
        extra = tuple(symbol(self._segment) for symbol in SENSOR_BIAS_SYMBOL.values())
        # one joint marginal of (X, V, B) and the sensor biases (the baro bias's correlation decides a re-anchoring)
        joint = self._key_covariance(k, pose.rotation().matrix(), extra_keys=extra)
        self._cov_k = joint[0:15, 0:15]
        self._joint_k = joint  # with the sensor biases (re-anchoring's joint prior)
        self._pim.resetIntegrationAndSetBias(self._bias_k)
        self._gravity_correction_b = self._gravity_correction(self._state_k)
        self._gravity_correction_f = tuple(self._gravity_correction_b.tolist())
        for i, (kind, key) in enumerate(zip(SENSOR_BIAS_SYMBOL, extra)):
            self._sensor_bias[kind] = (self._smoother.calculateEstimateDouble(key), float(joint[15 + i, 15 + i]))
        sd = np.sqrt(np.diag(joint))
        baro = 15 + list(SENSOR_BIAS_SYMBOL).index("baro")
        self._baro_correlation = float(np.max(np.abs(joint[baro, 0:15]) / (sd[baro] * sd[0:15])))

    def _gravity_correction(self, state) -> np.ndarray:
        """Specific-force correction (body, m/s²) that turns preintegration's constant
        ``[0, 0, g0]`` into the gravity at the keyframe's position: ``Rᵀ (g(p) − g0)``.

        In the origin's tangent NED frame gravity points to the Earth's centre, tilted by
        ``−p_ne / R_earth`` (≈ 1.5e-3 m/s² per km), and weakens with height (free-air).
        Held constant over one keyframe interval (attitude change ≤ a few degrees there).
        """
        if self._gravity_given:
            return np.zeros(3)
        p = np.asarray(state.position(), dtype=float)
        g = normal_gravity(np.radians(self.origin.lat_deg), self.origin.h_m - p[2])
        g_ned = g * np.array([-p[0] / EARTH_RADIUS_M, -p[1] / EARTH_RADIUS_M, 1.0])
        delta = g_ned - np.array([0.0, 0.0, self.gravity_mps2])
        return state.attitude().matrix().T @ delta

    def _key_covariance(self, k: int, R_nb: np.ndarray, smoother=None, extra_keys: tuple[int, ...] = ()) -> np.ndarray:
        """15×15 NED covariance of keyframe ``k`` (``extra_keys``: scalar keys appended after it, the
        sensor biases): iSAM2's joint marginal of X, V, B (cross terms included), mapped by
        :func:`ned_covariance_from_joint`.

        iSAM2's marginal lives on the tangent at the *linearisation point* θ of ``X(k)``, while
        the estimate is ``θ·Exp(δ)``: the linear system's position is ``p_θ + R_θ·δt_b``, so the
        translation block is mapped by ``R_θ = R_nb·Exp(δθ)ᵀ``, the attitude block by
        ``R_nb·J_r(δθ)`` (``R_nb``: the estimate's attitude). Mapped by ``R_nb`` alone, a δ of
        0.01 rad turned a 3.6 km vertical σ into 25 m of horizontal σ.
        """
        from gtsam.symbol_shorthand import B, V, X

        keys = [X(k), V(k), B(k), *extra_keys]
        isam = (smoother or self._smoother).getISAM2()
        joint = isam.jointMarginalCovariance(keys)
        tangent = _joint_matrix(joint, keys)
        d_theta = np.asarray(isam.getDelta().at(X(k)), dtype=float)[:3]
        Rot3 = self._gtsam.Rot3
        M = np.zeros((len(tangent), len(tangent)))  # _ned_map(R_nb) with R_θ and R·J_r(δθ), ones beyond 15
        M[_NED_MAP_ONES[len(tangent)]] = 1.0
        M[0:3, 3:6] = R_nb @ Rot3.Expmap(d_theta).matrix().T
        M[6:9, 0:3] = R_nb @ np.asarray(Rot3.ExpmapDerivative(d_theta))
        cov = M @ tangent @ M.T
        return 0.5 * (cov + cov.T)

    def _prune_key_times(self) -> None:
        oldest = self._t_imu - self._lag_s + self._keyframe_dt
        for k in [k for k, t in self._key_times.items() if t < oldest]:
            del self._key_times[k]
            self._key_segment.pop(k, None)

    # ----------------------------------------------------------------------------------
    # divergence, resets
    # ----------------------------------------------------------------------------------

    def _check_bounds(self, last_good) -> None:
        """Divergence on a non-finite state/covariance (restart now) or a position σ beyond
        ``max_position_sigma_m`` (flagged; the next usable fix resets the position)."""
        finite = bool(np.all(np.isfinite(self._cov_k)) and np.all(np.isfinite(self._state_k.position())))
        if not finite:
            self._recover_from_divergence(last_good, "non-finite state or covariance after update")
            return
        sigma_h = float(np.sqrt(self._cov_k[0, 0] + self._cov_k[1, 1]))
        self._check_vertical(self._t_imu, float(self._cov_k[2, 2]))
        if sigma_h > self.config.max_position_sigma_m and not self._diverged:
            self._diverged = True
            self._reset_rule.clear()
            self.counters["divergence"] += 1
            self.events.append(EstimatorEvent(self._t_imu, "divergence", f"horizontal σ {sigma_h:.0f} m beyond bound"))

    def _recover_from_divergence(self, last_good, detail: str) -> None:
        """Restart from the last good estimate (propagated to now) with a wide prior."""
        state_k, bias_k, cov_k, predicted = last_good
        self.counters["divergence"] += 1
        self.reset_counter += 1
        self.events.append(EstimatorEvent(self._t_imu, "divergence", detail + "; restarted from the last good estimate"))
        state = predicted if np.all(np.isfinite(predicted.position())) else state_k
        sensor_bias = self._sensor_bias if np.all(np.isfinite(list(self._sensor_bias.values()))) else None
        self._restart(self._t_imu, state, bias_k, widen_covariance(cov_k), sensor_bias)

    def _reset_position(self, delta_ne: np.ndarray, cov_ne: np.ndarray, kind: str, detail: str,
                        delta_v_ne: np.ndarray | None = None, cov_v_ne: np.ndarray | None = None,
                        fix_times: tuple[float, ...] = ()) -> None:
        """Shift the horizontal position at "now" by ``delta_ne`` (m), give it ``cov_ne``
        (m², no cross terms) and restart the smoother there; ``kind`` is the event logged
        (``fix_times``: the agreeing fixes it used, :class:`~navfuse.estimators.base.EstimatorEvent`).
        Otherwise the covariance is the ESKF's after a reset (:func:`reset_covariance`); after a
        divergence the other blocks restart from the wide-prior floors
        (:func:`reset_covariance_after_divergence`), as the ESKF's recovery prior."""
        nav = self._committed_estimate()
        p = nav.p_ned.copy()
        p[:2] += delta_ne
        v = nav.v_ned.copy()
        if self._diverged:
            r = self.config.reset
            cov = reset_covariance_after_divergence(nav.cov, cov_ne, cov_v_ne, r.reopen_tilt_sigma_rad, r.reopen_yaw_sigma_rad)
        else:
            # as the ESKF's reset; before, every block was reopened to the divergence floors of
            # WIDE_PRIOR_SIGMA (velocity 5 m/s, gyro bias 0.01 rad/s) with all cross terms dropped, so the
            # smoother re-learnt a gyro bias the state already knew (re-acquisition benchmark, seed 8)
            cov = reset_covariance(nav.cov, cov_ne, cov_v_ne, self._reopen_floors())
            cov = 0.5 * (cov + cov.T)
        if cov_v_ne is not None:  # the rejected fixes drifted: the velocity was off too (see aiding.reset)
            v[:2] += delta_v_ne
        state = self._gtsam.NavState(self._gtsam.Rot3.Quaternion(*nav.q_nb), p, v)
        bias = self._gtsam.imuBias.ConstantBias(nav.b_a, nav.b_g)
        self.reset_counter += 1
        self._diverged = False
        self.events.append(EstimatorEvent(self._t_imu, kind, detail, tuple(fix_times)))
        self._restart(self._t_imu, state, bias, cov, self._sensor_bias)

    # ----------------------------------------------------------------------------------
    # prediction at a measurement time
    # ----------------------------------------------------------------------------------

    def _attach_index(self, t: float) -> int | None:
        """Keyframe index nearest ``t``: an existing one in the window, or the next one."""
        k = self._key_index
        if t > self._key_times[k] + 0.5 * self._keyframe_dt:
            return k + 1 if t <= self._t_next_keyframe + 0.5 * self._keyframe_dt else None
        # the keys' times increase with their index (a dict in insertion order): the nearest is one of
        # the two around ``t``, the earlier on a tie (as min() over all of them would pick)
        times = list(self._key_times.values())
        p = bisect.bisect_left(times, t)
        if p == len(times) or (p > 0 and abs(times[p - 1] - t) <= abs(times[p] - t)):
            p -= 1
        best = list(self._key_times)[p]
        return best if abs(self._key_times[best] - t) <= self._keyframe_dt else None

    def _state_for(self, key_index: int, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
        """(R_nb, p_ned, v_ned, 15×15 NED covariance, dt) of the state a measurement at ``t``
        on ``key_index`` is predicted from; ``dt = t − t_state`` (the aiding modules' convention)."""
        from gtsam.symbol_shorthand import V, X

        if key_index > self._key_index:  # the next keyframe: extrapolate from "now"
            nav = self._committed_estimate()
            R = self._gtsam.Rot3.Quaternion(*nav.q_nb).matrix()
            return R, nav.p_ned, nav.v_ned, nav.cov, t - nav.t
        if key_index == self._key_index:
            pose, v, cov = self._state_k.pose(), self._state_k.velocity(), self._cov_k
        else:
            pose = self._smoother.calculateEstimatePose3(X(key_index))
            v = self._smoother.calculateEstimateVector(V(key_index))
            cov = self._key_covariance(key_index, pose.rotation().matrix())
        R = pose.rotation().matrix()
        return R, np.asarray(pose.translation()), np.asarray(v), cov, t - self._key_times[key_index]

    # ----------------------------------------------------------------------------------
    # aiding (checks and linearised measurements from navfuse.aiding, shared with the ESKF)
    # ----------------------------------------------------------------------------------

    def _admit(self, kind: str, reason: str | None, t: float, observation) -> tuple[int | None, AidStatus | None]:
        """Common checks; returns (keyframe index, None) or (None, logged rejection)."""
        if reason is not None:
            self.counters[reason] += 1
            return None, self._log(rejected_input(t, kind, observation, "bad_input:" + reason))
        if not self._initialized:
            self.counters[f"{kind}_before_init"] += 1
            return None, self._log(rejected_input(t, kind, observation, "not_initialized"))
        if t < self._t_imu - self.config.delay_window_s:
            self.counters[f"{kind}_stale"] += 1
            return None, self._log(rejected_input(t, kind, observation, "stale"))
        index = self._attach_index(t)
        if index is None:
            self.counters[f"{kind}_outside_window"] += 1
            return None, self._log(rejected_input(t, kind, observation, "outside_window"))
        return index, None

    def _gate_and_queue(self, m: Measurement, P: np.ndarray, index: int, probability: float, factor_measurement, noise_model,
                        kind: str | None = None):
        """χ² gate ``m`` against ``P``; queue its factor (``kind``, default ``m.source``) for the next update when it passes."""
        test_ratio, S, _ = gate_measurement(m, P, probability)
        fused = bool(test_ratio <= 1.0)
        if fused:  # a gate rejection is an aiding decision (aid_log), not a bad input (counters)
            self._pending.append(_Pending(index, kind or m.source, m.t, factor_measurement, noise_model))
        return self._log(nominal_status(m, S, test_ratio, fused, "" if fused else "gate"))

    def feed_fix(self, fix: Fix) -> AidStatus:
        """Gate and attach a horizontal fix at its time of validity (see module doc).

        The gate tests against the *reported* ``cov_ne`` (a low confidence cannot widen the
        gate); the factor uses the confidence-inflated covariance under a Huber model.
        """
        gtsam = self._gtsam
        reason = fix_aid.check_fix(fix, self.origin, self.config.max_fix_distance_m)
        z_ne = fix_aid.fix_position_ne(fix, self.origin) if reason is None else [fix.lat_deg, fix.lon_deg]
        if reason is None and not self._initialized:
            return self._fix_before_init(fix, z_ne)
        index, rejection = self._admit("fix", reason, fix.t, z_ne)
        if rejection is not None:
            return rejection
        if self._tentative is not None:
            self._tentative_fix(fix)  # held fixes reach the tentative estimate first (see _hold_for_consensus)
        cov_reported = np.asarray(fix.cov_ne, dtype=float)
        R_fix = fix_covariance_from_confidence(cov_reported, fix.confidence, self.config.fix_low_confidence_inflation)
        R_nb, p_ned, v_ned, P, dt = self._state_for(index, fix.t)
        self._feed_fix_heading(fix, index, R_nb, P)
        if fix.ground_point is not None:
            result = self._feed_ground_point(fix, index, R_nb, p_ned, v_ned, P, dt)
            if isinstance(result, AidStatus):
                return result
            z_ne = result  # diverged: the recovery below takes the position the point implies
        alt = None if fix.alt_m is None else (float(fix.alt_m), float(fix.alt_var_m2), self.vertical)
        m = fix_aid.fix_measurement(fix.t, z_ne, R_fix, cov_reported, p_ned, v_ned, dt, alt=alt)
        if self._diverged:  # recovery once several fixes agree (navfuse.aiding.reset), never from one fix alone
            m2 = fix_aid.fix_measurement(fix.t, z_ne, R_fix, cov_reported, p_ned, v_ned, dt)
            reset = self._reset_rule.observe_diverged(fix.t, m2.y, cov_reported, t_now=self._t_imu)
            if reset is None:
                return self._log(nominal_status(m2, P[0:2, 0:2] + R_fix, float("nan"), False, "diverged"))
            self._apply_reset(reset, "recovery", "after divergence: " + reset.detail)
            return self._log(nominal_status(m2, P[0:2, 0:2] + R_fix, 0.0, True, "recovery"))
        S_ne = P[0:2, 0:2] + cov_reported
        if fix.ground_point is None and consensus_hold_due(self.config.reset, fix.t - self._t_last_fix_fused,
                                                           self._fix_fused_since_init, S_ne,
                                                           chi2_threshold(2, self.config.fix_gate.probability)):
            return self._hold_for_consensus(fix, index, m, S_ne)
        # a GNSS-like fix with altitude is one 3-D factor (its altitude calibrates the baro bias, as in the ESKF)
        z = np.asarray(z_ne, float) if alt is None else np.append(np.asarray(z_ne, float), alt[0] - self.vertical.h0_m)
        noise = gtsam.noiseModel.Robust.Create(
            gtsam.noiseModel.mEstimator.Huber.Create(HUBER_K), gtsam.noiseModel.Gaussian.Covariance(m.R)
        )
        status = self._gate_and_queue(m, P, index, self.config.fix_gate.probability, z, noise,
                                      kind="fix" if alt is None else "fix_altitude")
        status = self._track_rejections(status, m)
        return self._after_fix_decision(fix, status, m, R_fix)

    def _hold_for_consensus(self, fix: Fix, index: int, m: Measurement, S_ne: np.ndarray) -> AidStatus:
        """As the ESKF (:func:`navfuse.aiding.reset.consensus_hold_due`): a fix after a gap, while
        the gate is too wide to judge it alone, is held until several agree; their consensus
        position at this fix is then one Gaussian fix factor on its keyframe (the fit's covariance;
        the factor graph has no NED-velocity factor, so a drift's velocity is left to the next
        fixes) when the state's covariance explains it at the fix gate, else a reset to it."""
        probability = self.config.fix_gate.probability
        y = np.asarray(m.y[:2], float)
        held_ratio = float(y @ np.linalg.solve(S_ne, y)) / chi2_threshold(2, probability)
        found = self._reset_rule.observe_held(fix.t, y, np.asarray(fix.cov_ne, float), t_now=self._t_imu)
        if found is None:
            status = self._log(nominal_status(m, S_ne, held_ratio, False, "consensus_hold"))
            if self._tentative is None:
                self._tentative_fix(fix)
            return status
        shift = found.position_shift_at(fix.t)
        tent = self._tentative_agrees(found)
        if tent is not None:  # it fused exactly these fixes one by one: the smoother restarts from it
            gap = fix.t - self._t_last_fix_fused
            self._t_last_fix_fused = max(self._t_last_fix_fused, fix.t)
            self._fix_fused_since_init = True
            e = tent.estimate()
            state = self._gtsam.NavState(self._gtsam.Rot3.Quaternion(*e.q_nb), e.p_ned, e.v_ned)
            bias = self._gtsam.imuBias.ConstantBias(e.b_a, e.b_g)
            self.events.append(EstimatorEvent(float(fix.t), "consensus", found.detail + "; the tentative estimate that "
                                              "fused exactly these fixes adopted", found.fix_times))
            self._restart(self._t_imu, state, bias, e.cov, self._sensor_bias)
            self._reopen_attitude_if_due(fix.t, gap, shift, "consensus shift")
            return self._log(nominal_status(m, S_ne, held_ratio, True, "consensus"))
        S_c = S_ne - np.asarray(fix.cov_ne, float) + found.R_ne
        ratio = float(shift @ np.linalg.solve(S_c, shift)) / chi2_threshold(2, probability)
        gap = fix.t - self._t_last_fix_fused
        self._t_last_fix_fused = max(self._t_last_fix_fused, fix.t)
        self._fix_fused_since_init = True
        if ratio <= 1.0:
            z = np.asarray(m.h[:2], float) + shift
            noise = self._gtsam.noiseModel.Gaussian.Covariance(np.asarray(found.R_ne, float))
            self._pending.append(_Pending(index, "fix", fix.t, z, noise))
            self.events.append(EstimatorEvent(float(fix.t), "consensus", found.detail + f"; fused (test ratio {ratio:.2f})",
                                              found.fix_times))
            if self.config.fix_update_at_once:
                self._update_now()
            self._reopen_attitude_if_due(fix.t, gap, shift, "consensus shift")
        else:
            self._apply_reset(found, "reset_to_fixes", found.detail + f"; beyond the state's covariance (test ratio {ratio:.2f})")
        return self._log(nominal_status(m, S_ne, held_ratio, True, "consensus"))

    def _after_fix_decision(self, fix: Fix, status: AidStatus, m: Measurement, R_fused: np.ndarray) -> AidStatus:
        """A fused fix (or ground point) is fused at once (:meth:`_update_now`); with
        ``ResetConfig.reopen_after_gap``, the first after a gap with a large innovation then reopens
        attitude and accelerometer bias (:func:`navfuse.aiding.reset.reacquisition_due`), as the ESKF."""
        if not status.fused:
            return status
        gap = fix.t - self._t_last_fix_fused
        self._t_last_fix_fused = max(self._t_last_fix_fused, fix.t)
        self._fix_fused_since_init = True
        if status.reason != "":
            return status
        if self.config.fix_update_at_once:
            self._update_now()
        self._reopen_attitude_if_due(fix.t, gap, m.y, "innovation")
        return status

    def _reopen_attitude_if_due(self, t: float, gap: float, shift_ne, what: str) -> None:
        """:meth:`_reopen_attitude` when ``gap`` s without a fused fix ended with a horizontal
        ``shift_ne`` (an innovation, a consensus shift) that :func:`reacquisition_due` calls large."""
        if self.config.reset.reopen_after_gap and reacquisition_due(gap, shift_ne, self.config.reset):
            self._reopen_attitude(t, f"{float(np.hypot(*np.asarray(shift_ne)[:2])):.0f} m {what} after {gap:.0f} s "
                                     "without fixes: attitude and accelerometer bias reopened")

    def _reopen_floors(self) -> np.ndarray:
        """1σ floors (attitude δθ_ned rad, accelerometer bias m/s²) a reset reopens to (``ResetConfig``, as the ESKF)."""
        r, n = self.config.reset, self.config.imu
        return np.r_[r.reopen_tilt_sigma_rad, r.reopen_tilt_sigma_rad, r.reopen_yaw_sigma_rad, [n.accel_bias_sigma0] * 3]

    def _reopen_attitude(self, t: float, detail: str) -> None:
        """Re-acquisition: the smoother restarted at "now" from its estimate, attitude and
        accelerometer-bias covariance raised to the reset floors (cross terms dropped)."""
        nav = self._committed_estimate()
        cov = reopened_covariance(nav.cov, self._reopen_floors())
        state = self._gtsam.NavState(self._gtsam.Rot3.Quaternion(*nav.q_nb), nav.p_ned, nav.v_ned)
        bias = self._gtsam.imuBias.ConstantBias(nav.b_a, nav.b_g)
        self.events.append(EstimatorEvent(float(t), "reacquisition", detail))
        self._restart(self._t_imu, state, bias, cov, self._sensor_bias)

    def _feed_ground_point(self, fix: Fix, index: int, R_nb, p_ned, v_ned, P, dt: float) -> AidStatus | np.ndarray:
        """The fix's ground point through the camera model (:mod:`navfuse.aiding.ground_point`), in
        place of its lat/lon: gated on its reported covariance, a Huber ``ground_point`` factor on
        ``(X, V)`` at the confidence-inflated one. While diverged, returns the drone position (NE, m)
        the point implies with the current attitude, for the fix path's recovery."""
        gtsam = self._gtsam
        obs = fix.ground_point
        reason = gp_aid.check_ground_point(obs)
        geometry = gp_aid.geometry_of(obs, self.origin) if reason is None else None
        if reason is None:
            reason = gp_aid.geometry_problem(geometry, p_ned, v_ned, R_nb, dt)
        if reason is not None:
            self.counters[reason] += 1
            where = [obs.lat_deg, obs.lon_deg] if geometry is None else geometry.point_ned[:2]
            return self._log(rejected_input(fix.t, gp_aid.SOURCE, where, "bad_input:" + reason))
        R_fused = fix_covariance_from_confidence(geometry.cov_ne, fix.confidence, self.config.fix_low_confidence_inflation)
        m = gp_aid.ground_point_measurement(fix.t, geometry, R_fused, p_ned, v_ned, R_nb, dt)
        if self._diverged:
            return np.asarray(p_ned[:2] + v_ned[:2] * dt + m.y, dtype=float)
        noise = gtsam.noiseModel.Robust.Create(
            gtsam.noiseModel.mEstimator.Huber.Create(HUBER_K), gtsam.noiseModel.Gaussian.Covariance(m.R)
        )
        status = self._gate_and_queue(m, P, index, self.config.fix_gate.probability, geometry, noise)
        status = self._track_rejections(status, m)
        return self._after_fix_decision(fix, status, m, m.R)

    def _feed_fix_heading(self, fix: Fix, index: int, R_nb, P) -> AidStatus | None:
        """The fix's heading (``Fix.yaw_rad``): σ floored as the magnetometer's, inflated by the
        fix's confidence, no magnetometer bias; a Huber ``fix_heading`` factor on ``X``."""
        if fix.yaw_rad is None:
            return None
        gtsam = self._gtsam
        sigma = fix.yaw_sigma_rad if fix.yaw_sigma_rad is not None else float("nan")
        reason = heading_aid.check_heading(fix.t, fix.yaw_rad, sigma)
        if reason is not None:
            self.counters[reason] += 1
            return self._log(rejected_input(fix.t, heading_aid.FIX_HEADING_SOURCE, [fix.yaw_rad], "bad_input:" + reason))
        sigma = max(float(sigma), self.config.heading_sigma_floor_rad)
        k = fix_covariance_from_confidence(np.eye(1), fix.confidence, self.config.fix_low_confidence_inflation)[0, 0]
        m = heading_aid.fix_heading_measurement(fix.t, float(fix.yaw_rad), sigma, k, R_nb)
        noise = gtsam.noiseModel.Robust.Create(
            gtsam.noiseModel.mEstimator.Huber.Create(HUBER_K), gtsam.noiseModel.Isotropic.Sigma(1, sigma * float(np.sqrt(k)))
        )
        return self._gate_and_queue(m, P, index, self.config.fix_gate.probability, float(fix.yaw_rad), noise)

    def _update_now(self) -> None:
        """Fuse the queued factors at once, so :meth:`estimate` reflects a fix right after it
        arrives: a keyframe at the latest IMU sample when IMU samples are pending (the fix is
        attached to it or to a past keyframe in the lag), else a smoother update with the new
        factors alone. The keyframe grid restarts from there."""
        if self._pim.deltaTij() > 0.0:
            self._add_keyframe()
            self._t_next_keyframe = self._t_imu + self._keyframe_dt
            return
        if not any(item.key_index <= self._key_index for item in self._pending):
            return
        graph = self._gtsam.NonlinearFactorGraph()
        self._add_pending_factors(graph, upto=self._key_index)
        last_good = (self._state_k, self._bias_k, self._cov_k, self._pim.predict(self._state_k, self._bias_k))
        try:
            self._smoother.update(graph, self._gtsam.Values(), {})
            self._read_newest()
        except RuntimeError:
            self._recover_from_divergence(last_good, "GTSAM solver error in the smoother update")
            return
        self._check_bounds(last_good)
        self._reanchor_if_due()

    def _reanchor_if_due(self) -> None:
        """Re-anchor (:meth:`_reanchor`) when a key that the fixed lag's marginal holds at its
        linearisation point has an estimate beyond :data:`REANCHOR_DELTA` of it — unless a height
        source is in use (the baro bias correlated with the state beyond
        :data:`REANCHOR_BIAS_CORRELATION`). Then only with ``EstimatorConfig.reanchor_with_height_source``
        and no odometry fused for ``smoother_lag_s``, beyond :data:`REANCHOR_DELTA_WITH_HEIGHT`, with the
        sensor biases inside the restart's joint prior (a prior that drops the baro bias–height
        correlation made seed 5 of the fusion study 3σ overconfident in height)."""
        from gtsam.symbol_shorthand import V, X

        isam = self._smoother.getISAM2()
        fixed = list(isam.getFixedVariables())
        if not fixed:
            return
        with_height = self._baro_correlation > REANCHOR_BIAS_CORRELATION
        limits = REANCHOR_DELTA
        if with_height:
            if not self.config.reanchor_with_height_source or self._t_imu - self._t_last_odometry <= self.config.smoother_lag_s:
                return
            limits = REANCHOR_DELTA_WITH_HEIGHT
        delta = isam.getDelta()
        for key in fixed:
            kind = chr(key >> 56)  # gtsam.Symbol(key).chr(): the symbol's character is the key's top byte
            if kind not in ("x", "v"):
                continue
            d = np.asarray(delta.at(key), dtype=float)
            if kind == "x":
                far = np.linalg.norm(d[:3]) > limits["theta_rad"] or np.linalg.norm(d[3:]) > limits["p_m"]
            else:
                far = np.linalg.norm(d) > limits["v_mps"]
            if far:
                self._reanchor(joint=with_height)
                return

    def _reanchor(self, joint: bool = False) -> None:
        """A fresh smoother on the newest keyframe, its prior the joint marginal of that
        keyframe's (X, V, B) (cross terms kept) in the NED error of
        :func:`.factor_graph_factors.ned_prior_error`, the sensor biases on their own priors.

        Why: the fixed lag's marginal is a linear factor, and iSAM2 holds the keys it ties at
        their linearisation points (first-estimate Jacobians). When a fix moves those keys far
        — without a height source a horizontal fix moves the km-wide vertical by hundreds of
        metres — their neighbours relinearise and the IMU factor between them is linearised at a
        point that violates it by as much; its rotation Jacobian carries that residual as a
        lever arm (``[R_iᵀ(p_j − p_i − …)]×``), so a 0.06 rad attitude delta stood for 50 m of
        horizontal position and the next fixes "explained" themselves with vertical velocity
        (traced on the re-acquisition benchmark's seed 4: the fixed key 274 → 823 m and
        0.058 rad from its linearisation point, the IMU factor beside it 508–810 m from
        consistency; the fixes at 360–375 s moved the down position by +4.7 km, the ESKF's by
        +0.64 km). Restarting from the joint marginal keeps the estimate and its
        covariance; what is lost is the smoothing of the window behind it (a late measurement
        valid before the restart time is refused as ``outside_window``); :meth:`estimate_at`
        still reads the window before the restart. ``reanchors`` counts them.

        The sensor biases get their own priors (cross terms with the state dropped), so it is not
        done while a baro is fused (:meth:`_reanchor_if_due`). Measured on the fusion study without
        odometry (baro and heading on, seeds 1–5): re-anchoring there with the biases apart gave
        16.9 / 16.7 / 12.0 / 11.0 / 19.8 m (mean 15.3 m, against 18.8 m without), but seed 5's
        height became 3σ overconfident (NEES in band 0.965 → 0.782: the baro bias–height
        correlation dropped); with the baro bias inside the joint prior seed 5 was consistent
        (0.965, 17.9 m) but seed 1 made 46.2 m (16.9 apart, 26.6 without re-anchoring), and with
        both biases inside 44.0 / 31.8 / 12.1 / – / 28.0 m — not kept at these thresholds. ``joint``: the
        prior is one Gaussian on (X, V, B) and the sensor biases with their cross terms
        (``EstimatorConfig.reanchor_with_height_source``, at :data:`REANCHOR_DELTA_WITH_HEIGHT`)."""
        k = self._key_index
        self.reanchors += 1
        previous = (self._smoother, dict(self._key_times))
        self._restart(self._key_times[k], self._state_k, self._bias_k, self._cov_k, dict(self._sensor_bias), reanchor=True,
                      joint_cov=self._joint_k if joint else None)
        self._previous_window = previous  # estimate_at() inside the lag still reads the old window

    def _track_rejections(self, status: AidStatus, m: Measurement) -> AidStatus:
        """Apply the re-acquisition rule (:mod:`navfuse.aiding.reset`), as the ESKF does; the fix
        that completes a reset is reported fused (``reason="reset_to_fixes"``)."""
        R_gate = m.R if m.R_gate is None else m.R_gate
        reset = self._reset_rule.observe(status, m.t, m.y, R_gate, t_now=self._t_imu)
        if reset is None:
            return status
        self._apply_reset(reset, "reset_to_fixes", reset.detail)
        status = dataclasses.replace(status, fused=True, reason="reset_to_fixes")
        self.aid_log[-1] = status
        self._tentative = None
        return status

    def _apply_reset(self, reset, kind: str, detail: str) -> None:
        R_v = reset.R_v_ne
        self._reset_position(reset.position_shift_at(self._t_imu), reset.R_ne, kind, detail,
                             reset.velocity_shift_at(self._t_imu) if R_v is not None else None, R_v, reset.fix_times)

    def feed_baro(self, t: float, alt_m: float, sigma_m: float) -> AidStatus:
        """Altitude (m, positive up, same datum as ``origin.h_m``) with 1σ ``sigma_m``."""
        if self._tentative is not None:
            self._tentative.feed_baro(t, alt_m, sigma_m)
        index, rejection = self._admit("baro", baro_aid.check_baro(t, alt_m, sigma_m), t, [alt_m])
        if rejection is not None:
            return rejection
        _, p_ned, v_ned, P, dt = self._state_for(index, t)
        bias, bias_var = self._sensor_bias["baro"]
        m = baro_aid.baro_measurement(t, float(alt_m), float(sigma_m), self.vertical.shifted(bias), p_ned, v_ned, dt)
        m = dataclasses.replace(m, R_gate=m.R + bias_var)
        noise = self._gtsam.noiseModel.Isotropic.Sigma(1, float(sigma_m))
        return self._gate_and_queue(m, P, index, self.config.aid_gate.probability, float(alt_m) - self.origin.h_m, noise)

    def feed_heading(self, t: float, yaw_rad: float, sigma_rad: float) -> AidStatus:
        """True yaw (rad) with 1σ ``sigma_rad``."""
        if self._tentative is not None:
            self._tentative.feed_heading(t, yaw_rad, sigma_rad)
        index, rejection = self._admit("heading", heading_aid.check_heading(t, yaw_rad, sigma_rad), t, [yaw_rad])
        if rejection is not None:
            return rejection
        R_nb, _, _, P, _ = self._state_for(index, t)
        bias, bias_var = self._sensor_bias["heading"]
        sigma = max(float(sigma_rad), self.config.heading_sigma_floor_rad)
        m = heading_aid.heading_measurement(t, float(yaw_rad), sigma, R_nb)
        m = dataclasses.replace(m, innovation=np.array([wrap_angle(m.y[0] - bias)]), R_gate=m.R + bias_var)
        noise = self._gtsam.noiseModel.Isotropic.Sigma(1, sigma)
        return self._gate_and_queue(m, P, index, self.config.aid_gate.probability, float(yaw_rad), noise)

    def feed_odometry(self, t: float, v_b: np.ndarray, sigma_mps: np.ndarray) -> AidStatus:
        """Body-frame (FRD) velocity (m/s) with per-axis 1σ (m/s)."""
        if self._tentative is not None:
            self._tentative.feed_odometry(t, v_b, sigma_mps)
        reason = odo_aid.check_odometry(t, v_b, sigma_mps)
        index, rejection = self._admit("odometry", reason, t, np.atleast_1d(np.asarray(v_b, dtype=float)))
        if rejection is not None:
            return rejection
        v_b = np.asarray(v_b, dtype=float).copy()
        sigma = np.asarray(sigma_mps, dtype=float)
        R_nb, _, v_ned, P, _ = self._state_for(index, t)
        m = odo_aid.odometry_measurement(t, v_b, sigma, R_nb, v_ned)
        noise = self._gtsam.noiseModel.Diagonal.Sigmas(sigma)
        status = self._gate_and_queue(m, P, index, self.config.aid_gate.probability, v_b, noise)
        if status.fused:
            self._t_last_odometry = max(self._t_last_odometry, float(t))
        return status

    # ----------------------------------------------------------------------------------
    # output
    # ----------------------------------------------------------------------------------

    def sensor_bias(self) -> dict[str, tuple[float, float]]:
        """Current baro (m) and heading (rad) bias estimates: ``{kind: (mean, 1σ)}``."""
        return {kind: (float(mean), float(np.sqrt(var))) for kind, (mean, var) in self._sensor_bias.items()}

    def _committed_estimate(self) -> NavEstimate:
        """State at the latest IMU time: last keyframe propagated through the pending preintegration.

        Kept until the state it is computed from changes (an IMU sample, a smoother update, a
        restart): the closed loop's guidance asks every navigation period (0.05 s) while the
        estimator catches up with the flight every loop step (0.2 s), so three asks in four find
        the same state. Every caller gets its own copy of the kept estimate (the same doubles; one
        that writes into its arrays changes no other)."""
        if not self._initialized:
            raise RuntimeError("FactorGraphEstimator.estimate() called before initialize()")
        key = (self._t_imu, self._pim.deltaTij(), self.reset_counter)
        refs = (self._pim, self._state_k, self._bias_k, self._cov_k, self._omega_b)
        kept = self._kept_estimate
        if kept is None or kept[0] != key or not all(a is b for a, b in zip(kept[1], refs)):
            kept = self._kept_estimate = (key, refs, self._propagated_estimate())
        e = kept[2]
        return NavEstimate(t=e.t, origin=e.origin, p_ned=e.p_ned.copy(), v_ned=e.v_ned.copy(), q_nb=e.q_nb.copy(),
                           b_a=e.b_a.copy(), b_g=e.b_g.copy(), cov=e.cov.copy(), reset_counter=e.reset_counter,
                           omega_b=e.omega_b.copy())

    def _propagated_estimate(self) -> NavEstimate:
        """:meth:`_committed_estimate` computed."""
        nav = self._pim.predict(self._state_k, self._bias_k)
        dt = self._pim.deltaTij()
        R_k = self._state_k.attitude().matrix()
        Phi = _EYE15.copy()
        Phi[_PHI_DT] = dt  # np.eye(15) with the δp-δv block np.eye(3)·dt
        cov = Phi @ self._cov_k @ Phi.T + self._preintegration_cov_ned(R_k)
        cov = 0.5 * (cov + cov.T)
        q = nav.attitude().toQuaternion()
        return NavEstimate(
            t=self._t_imu,
            origin=self.origin,
            p_ned=np.asarray(nav.position(), dtype=float),
            v_ned=np.asarray(nav.velocity(), dtype=float),
            q_nb=np.array([q.w(), q.x(), q.y(), q.z()]),
            b_a=np.asarray(self._bias_k.accelerometer(), dtype=float),
            b_g=np.asarray(self._bias_k.gyroscope(), dtype=float),
            cov=cov,
            reset_counter=self.reset_counter,
            omega_b=self._omega_b - np.asarray(self._bias_k.gyroscope(), dtype=float),
        )

    def _committed_estimate_at(self, t: float) -> NavEstimate:
        """Smoothed state at ``t`` (see :meth:`Estimator.estimate_at`), from the two states that
        bracket it — keyframes inside the lag, or the newest keyframe and :meth:`estimate` —
        interpolated over the ≤ 0.1 s between them: position cubic Hermite with the
        velocities, velocity linear, attitude along the geodesic (``R₀·Exp(s·Log(R₀ᵀR₁))``),
        covariance linear, biases of the earlier state."""
        t = self._estimate_time(t, getattr(self, "_t_imu", float("nan")))
        if t >= self._t_imu:
            return self._committed_estimate()
        times = sorted(self._key_times.items(), key=lambda kv: kv[1])
        previous = getattr(self, "_previous_window", None)
        if t < times[0][1] and previous is not None and t >= min(previous[1].values()):
            smoother, key_times = previous  # the window before the last re-anchoring (_reanchor)
            old = sorted(key_times.items(), key=lambda kv: kv[1])
            before = max(i for i, (_, tk) in enumerate(old) if tk <= t)
            first = self._key_estimate(old[before][0], old[before][1], smoother)
            second = self._key_estimate(old[before + 1][0], old[before + 1][1], smoother) if before + 1 < len(old) else first
            return _interpolate(first, second, t, self.reset_counter)
        if t < times[0][1]:
            raise ValueError(f"estimate_at: t={t:.6f} s is before the smoother's oldest keyframe ({times[0][1]:.6f} s; "
                             f"smoother lag {self._lag_s:g} s)")
        before = max(i for i, (_, tk) in enumerate(times) if tk <= t)
        first = self._key_estimate(times[before][0], times[before][1])
        second = self._key_estimate(*times[before + 1]) if before + 1 < len(times) else self._committed_estimate()
        return _interpolate(first, second, t, self.reset_counter)

    def _key_estimate(self, k: int, t_k: float, smoother=None) -> NavEstimate:
        from gtsam.symbol_shorthand import B, V, X

        if k == self._key_index and smoother is None:
            R, p, v, bias, cov = self._state_k.attitude(), self._state_k.position(), self._state_k.velocity(), self._bias_k, self._cov_k
        else:
            smoother = smoother or self._smoother
            pose = smoother.calculateEstimatePose3(X(k))
            R, p, v = pose.rotation(), pose.translation(), smoother.calculateEstimateVector(V(k))
            bias = smoother.calculateEstimateConstantBias(B(k))
            cov = self._key_covariance(k, R.matrix(), smoother)
        q = R.toQuaternion()
        return NavEstimate(
            t=float(t_k), origin=self.origin, p_ned=np.asarray(p, dtype=float), v_ned=np.asarray(v, dtype=float),
            q_nb=np.array([q.w(), q.x(), q.y(), q.z()]), b_a=np.asarray(bias.accelerometer(), dtype=float),
            b_g=np.asarray(bias.gyroscope(), dtype=float), cov=np.asarray(cov, dtype=float), reset_counter=self.reset_counter,
        )

    def _preintegration_cov_ned(self, R_k: np.ndarray) -> np.ndarray:
        """Pending preintegration covariance ([δθ, δp, δv, δb_a, δb_g] in keyframe body axes) in NED order."""
        if self._pim.deltaTij() <= 0.0:
            return np.zeros((15, 15))
        Q = np.asarray(self._pim.preintMeasCov())
        Q = Q[_PREINT_ORDER][:, _PREINT_ORDER]  # → [δp, δv, δθ, δb_a, δb_g]
        T = _EYE15.copy()
        for s in (slice(0, 3), slice(3, 6), slice(6, 9)):
            T[s, s] = R_k
        return T @ Q @ T.T


def _insert_keyframe(values, k: int, pose, velocity, bias) -> None:
    """Insert keyframe ``k``'s ``X`` (Pose3), ``V`` (Vector) and ``B`` (ConstantBias) into ``values``.

    By the overload's argument name: ``Values.insert`` has 46 overloads, tried in order, and a
    ``ConstantBias`` (the 44th) or a double (the 46th) passed by position cost ≈ 60–80 µs each to
    dispatch, ≈ 20 µs by name — the same overload, the same value stored."""
    from gtsam.symbol_shorthand import B, V, X

    values.insert(X(k), pose3=pose)
    values.insert(V(k), vector=velocity)
    values.insert(B(k), constant_bias=bias)


#: Read-only templates of the small matrices built per estimate and per keyframe (copies are cheaper
#: than building them: :meth:`FactorGraphEstimator._committed_estimate`, ``_key_covariance``).
_EYE15 = np.eye(15)
_EYE15.flags.writeable = False
#: The δp-δv block's diagonal of the 15×15 transition over ``dt`` (``Phi[0:3, 3:6] = I·dt``).
_PHI_DT = (np.arange(0, 3), np.arange(3, 6))
#: Preintegration's [δθ, δp, δv, δb_a, δb_g] → NavEstimate's [δp, δv, δθ, δb_a, δb_g].
_PREINT_ORDER = np.r_[3:6, 6:9, 0:3, 9:15]
#: Where :func:`_ned_map`, padded with ones for the scalar keys after the 15 (sensor biases), has its
#: ones: ``δv`` and the IMU bias map to themselves (indices per matrix size).
_NED_MAP_ONES = {n: (np.r_[3:6, 9:n], np.r_[6:9, 9:n]) for n in range(15, 15 + 2 * len(SENSOR_BIAS_SYMBOL) + 1)}


def _interpolate(a: NavEstimate, b: NavEstimate, t: float, reset_counter: int) -> NavEstimate:
    """The state at ``t ∈ [a.t, b.t]`` between two nearby estimates (see ``estimate_at``)."""
    import gtsam

    h = b.t - a.t
    if h <= 0.0:
        return dataclasses.replace(a, t=t, reset_counter=reset_counter)
    s = (t - a.t) / h
    h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
    p = h00 * a.p_ned + h10 * h * a.v_ned + h01 * b.p_ned + h11 * h * b.v_ned
    Ra = gtsam.Rot3.Quaternion(*a.q_nb)
    R = Ra.compose(gtsam.Rot3.Expmap(s * gtsam.Rot3.Logmap(Ra.between(gtsam.Rot3.Quaternion(*b.q_nb)))))
    q = R.toQuaternion()
    return NavEstimate(
        t=t, origin=a.origin, p_ned=p, v_ned=(1.0 - s) * a.v_ned + s * b.v_ned, q_nb=np.array([q.w(), q.x(), q.y(), q.z()]),
        b_a=a.b_a, b_g=a.b_g, cov=(1.0 - s) * a.cov + s * b.cov, reset_counter=reset_counter, omega_b=b.omega_b,
    )


def reset_covariance_after_divergence(cov_ned: np.ndarray, cov_ne: np.ndarray, cov_v_ne: np.ndarray | None,
                                      tilt_sigma_rad: float, yaw_sigma_rad: float) -> np.ndarray:
    """The covariance of a recovery after a divergence: the state is not trusted, so every block
    but the horizontal position (``cov_ne``) restarts from at least the floors of
    :data:`WIDE_PRIOR_SIGMA` and the reset's attitude σ, cross terms dropped (``cov_v_ne``: the
    fixes' velocity covariance when they drifted)."""
    cov = widen_covariance(np.full((15, 15), np.nan))
    cov[0:2, 0:2] = cov_ne
    cov[3:15, 3:15] = widen_covariance(cov_ned)[3:15, 3:15]
    floors = np.r_[tilt_sigma_rad, tilt_sigma_rad, yaw_sigma_rad] ** 2
    cov[6:9, 6:9] = np.diag(np.maximum(np.diag(cov)[6:9], floors))
    if cov_v_ne is not None:
        cov[3:5, 3:5] = np.diag(np.maximum(np.diag(cov)[3:5], np.diag(cov_v_ne)))
    return cov


def widen_covariance(cov_ned: np.ndarray) -> np.ndarray:
    """``cov_ned`` with each block's diagonal raised to at least :data:`WIDE_PRIOR_SIGMA`² (cross terms dropped)."""
    floors = np.r_[
        [WIDE_PRIOR_SIGMA["p_h"]] * 2,
        WIDE_PRIOR_SIGMA["p_d"],
        [WIDE_PRIOR_SIGMA["v"]] * 3,
        [WIDE_PRIOR_SIGMA["theta"]] * 3,
        [WIDE_PRIOR_SIGMA["b_a"]] * 3,
        [WIDE_PRIOR_SIGMA["b_g"]] * 3,
    ] ** 2
    diag = np.diag(cov_ned) if np.all(np.isfinite(cov_ned)) else floors
    return np.diag(np.maximum(diag, floors))


def _joint_matrix(joint, keys) -> np.ndarray:
    """The dense matrix of a GTSAM ``JointMarginal`` over ``keys``, its blocks in that order (the order
    of the query that made it): ``JointMarginal.fullMatrix``, the same doubles as ``np.block`` of its
    ``at(a, b)`` blocks (both copy the upper triangle of one symmetric block matrix) in one call
    instead of one per block pair (a keyframe reads one each update)."""
    return np.asarray(joint.fullMatrix(), dtype=float)
