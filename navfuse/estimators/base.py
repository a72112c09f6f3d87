"""The estimator interface both backends (``eskf``, ``gtsam``) implement.

Inputs are the records of :mod:`navfuse.records`: IMU samples (specific force and
angular rate, body FRD), absolute fixes (lat/lon + 2×2 NE covariance + confidence),
barometric altitude, magnetometer heading and body-frame odometry velocity. Every
aiding call returns the :class:`~navfuse.records.AidStatus` of that update and appends
it to :attr:`Estimator.aid_log`.

Time. Measurements carry their time of validity ``t``. The caller feeds each one when
it *arrives* (a fix at ``fix.t_arrival``, after the IMU samples up to that time); the
backend fuses it at ``t`` — the ESKF by re-propagating from a short state/IMU buffer,
the factor graph by attaching it to the keyframe at (or interpolated to) ``t`` — and
:meth:`Estimator.estimate` at "now" reflects it (the ESKF at once; the factor graph at its
next keyframe, ≤ 0.1 s later, or a fix at once with ``EstimatorConfig.fix_update_at_once``).

Without :meth:`Estimator.initialize`, fixes are buffered and the backend starts itself once
a few agree (:meth:`Estimator.initialize_from_fixes`, :mod:`navfuse.estimators.self_init`).
Re-acquisition after rejections and divergence: :mod:`navfuse.aiding.reset`; the fixes'
innovation consistency: :mod:`navfuse.aiding.consistency`; ``docs/reacquisition.md``.

State and covariance are reported as :class:`~navfuse.records.NavEstimate` (15×15
covariance, order δp, δv, δθ_ned, δb_a, δb_g).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections import Counter, deque
from functools import lru_cache
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from navfuse.aiding.altitude import LocalVertical
from navfuse.aiding.consistency import NisMonitor
from navfuse.estimators.self_init import FixSample
from navfuse.records import AidStatus, Fix, GeoOrigin, ImuSample, NavEstimate


class ImuNoise(BaseModel):
    """Continuous-time IMU noise densities the filter assumes (see REFERENCE.md's table).

    ``gyro_noise``: rad/s/√Hz; ``gyro_bias_rw``: rad/s²/√Hz; ``accel_noise``:
    m/s²/√Hz; ``accel_bias_rw``: m/s³/√Hz. ``*_bias_sigma0``: 1σ of the initial
    (turn-on) bias, rad/s and m/s²; ``gyro_scale_sigma0``: 1σ of the gyro scale-factor error.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    gyro_noise: float = Field(8.7e-5, gt=0)
    gyro_bias_rw: float = Field(2.0e-5, gt=0)
    accel_noise: float = Field(3.9e-3, gt=0)
    accel_bias_rw: float = Field(3.0e-3, gt=0)
    gyro_bias_sigma0: float = Field(1e-2, gt=0)
    accel_bias_sigma0: float = Field(0.1, gt=0)
    #: 1σ of each gyro axis's scale-factor error (dimensionless, e.g. 5e-3 = 0.5 %), a random
    #: constant the ESKF estimates (``0``: not modelled). Without it the scale error of a turn
    #: (0.5 % of 10 °/s = 0.05 °/s) is learnt as gyro bias, with the bias's confidence, and
    #: yaws the attitude by that bias in the next straight leg (``navfuse.estimators.eskf``).
    gyro_scale_sigma0: float = Field(0.0, ge=0)

    @classmethod
    def preset(cls, grade: str) -> "ImuNoise":
        """The simulator's grade (``"consumer"``, ``"tactical"``, ``"ideal"``) as filter noise."""
        from navfuse.estimators.imu_noise import grade_densities

        return cls(**grade_densities(grade))

    @classmethod
    def from_datasheet(cls, **spec: float) -> "ImuNoise":
        """From a datasheet's figures in its own units (°/√h, °/h, m/s/√h, µg/√Hz …): see
        :func:`navfuse.estimators.imu_noise.datasheet_densities` for the keywords and the
        conversions. Turn-on σ not given keep this class's defaults."""
        from navfuse.estimators.imu_noise import datasheet_densities

        return cls(**datasheet_densities(**spec))

    @classmethod
    def from_allan(cls, gyro_rate, accel_rate, dt_s: float, **overrides: float) -> "ImuNoise":
        """From a static log (gyro rad/s, accelerometer m/s², ``[n, 3]`` every ``dt_s``) by an
        Allan-variance fit (:func:`navfuse.estimators.imu_noise.densities_from_allan`);
        ``overrides`` sets other fields (e.g. the turn-on σ)."""
        from navfuse.estimators.imu_noise import densities_from_allan

        return cls(**{**densities_from_allan(gyro_rate, accel_rate, dt_s), **overrides})


class GateConfig(BaseModel):
    """χ² innovation gate: a measurement of dimension k is fused when
    yᵀS⁻¹y ≤ χ²_k(probability). ``test_ratio`` = yᵀS⁻¹y / χ²_k(probability)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    probability: float = Field(0.99, gt=0.5, lt=1.0)


class ResetConfig(BaseModel):
    """Re-acquisition after a run of fix rejections (:mod:`navfuse.aiding.reset`), judged in time
    and in the innovations' consistency, not in counts.

    A reset is due once the gate-rejected fixes since the last fused one span ``min_span_s``
    seconds and at least ``min_fixes`` of them (the rest are outliers) agree on one
    polynomial in time — an offset, a linear or a quadratic drift of the innovations — to
    within their covariance plus ``consistency_m`` (1σ, m) of model error, at the χ²
    ``consistency_probability``. Rejections older than ``window_s`` before the newest are
    forgotten. After every reset and after a fix that moved the position by more than
    ``attitude_reopen_shift_m`` at the end of a ``reacquisition_gap_s`` gap, the attitude
    and accelerometer-bias covariance are reopened to at least
    ``reopen_tilt_sigma_rad``, ``reopen_yaw_sigma_rad`` and the IMU's turn-on bias σ
    (cross-covariances dropped) so that the following fixes re-observe them. The defaults:
    at 1 Hz a reset comes 4 s into a run (as the former five-rejection rule), at 0.2 Hz with
    the third agreeing fix (10 s) — inside the 10 s of ArduPilot EKF3's ``gpsRetryTime``.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    min_fixes: int = Field(3, ge=3)
    min_span_s: float = Field(4.0, ge=0)
    window_s: float = Field(30.0, gt=0)
    consistency_m: float = Field(5.0, gt=0)
    consistency_probability: float = Field(0.99, gt=0.5, lt=1.0)
    attitude_reopen_shift_m: float = Field(50.0, gt=0)
    reopen_tilt_sigma_rad: float = Field(math.radians(2.0), gt=0)
    reopen_yaw_sigma_rad: float = Field(math.radians(5.0), gt=0)
    #: A fix fused after at least this long without fused fixes, with an innovation beyond
    #: ``attitude_reopen_shift_m``, reopens attitude and accelerometer bias (re-acquisition), s.
    reacquisition_gap_s: float = Field(20.0, gt=0)
    #: Whether that re-acquisition reopening is on. Off by default, measured: on the simulator with
    #: its own IMU noise the filters' covariance after a 60 s dropout is honest and reopening costs
    #: accuracy (IMU + 0.2 Hz fixes, seed 1: ESKF 10.9 → 11.0 m, factor graph 11.5 → 15.1 m RMSE
    #: outside the dropout; a position *reset* at that fix instead: ESKF 75 m); it is what wins the
    #: track back when the configured attitude σ is overconfident (a 2° yaw error believed to 0.05°:
    #: tests/estimators/test_reacquisition.py).
    reopen_after_gap: bool = False
    #: Consensus after a gap (:func:`navfuse.aiding.reset.consensus_hold_due`): after ``reacquisition_gap_s``
    #: without fused fixes (or before the first fused one after a self-initialisation), while the fix gate's radius exceeds
    #: ``consensus_gate_radius_m`` (it would pass wrong matches that far off), fixes are held until
    #: ``min_fixes`` of them over ``min_span_s`` agree; their consensus is then fused as one position
    #: (and velocity) measurement — or, when it contradicts the state's covariance, resets to it.
    consensus_after_gap: bool = True
    consensus_gate_radius_m: float = Field(50.0, gt=0)
    #: Largest drift curvature a quadratic reset accepts, m/s² (a 10° tilt error makes 1.7 m/s²).
    max_drift_accel_mps2: float = Field(3.0, gt=0)


class NisMonitorConfig(BaseModel):
    """Says when the configured noise does not fit the data: the median normalised innovation
    squared (NIS, per degree of freedom) of the last ``window`` gate-tested fixes against the
    χ² median. ``ratio`` above ``too_optimistic_ratio`` → ``"noise_too_optimistic"`` (the filter
    claims more than it knows: an IMU configured too quiet), below ``too_pessimistic_ratio`` →
    ``"noise_too_pessimistic"``. The median, not the mean: a tenth of wrong matches hundreds of
    σ away would carry a mean anywhere."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    window: int = Field(20, ge=5)
    too_optimistic_ratio: float = Field(3.0, gt=1.0)
    too_pessimistic_ratio: float = Field(0.2, gt=0.0, lt=1.0)


class SelfInitConfig(BaseModel):
    """Self-initialisation from the first fixes (:mod:`navfuse.estimators.self_init`).

    Needs ``min_fixes`` fixes over at least ``min_span_s`` s (no older than ``max_span_s``)
    that agree with a constant velocity within ``consistency_m`` (m, per fix; outliers are
    dropped, oldest first); the velocity is their least-squares slope, yaw the course when
    the speed exceeds ``min_speed_mps`` (σ = the slope's direction σ and ``crab_sigma_rad``
    for sideslip and wind), else unknown (σ 180°). Roll and pitch level from the mean specific
    force of the last ``level_window_s`` of IMU when it is steady (‖f‖ within
    ``steady_accel_mps2`` of g and the rate below ``steady_rate_rad_s``; σ ``level_sigma_rad``),
    else from the accelerometer with the fixes' acceleration removed (σ ``unsteady_level_sigma_rad``)
    while ‖f‖ is within ``unsteady_accel_mps2`` of g, else zero with σ ``unlevel_sigma_rad``. Height from the fixes' altitude, else the origin's
    with ``height_sigma_m``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    enabled: bool = True
    min_fixes: int = Field(3, ge=2)
    min_span_s: float = Field(4.0, ge=0)
    max_span_s: float = Field(60.0, gt=0)
    consistency_m: float = Field(30.0, gt=0)
    min_speed_mps: float = Field(3.0, ge=0)
    crab_sigma_rad: float = Field(math.radians(10.0), gt=0)
    level_window_s: float = Field(1.0, gt=0)
    steady_accel_mps2: float = Field(0.5, gt=0)
    steady_rate_rad_s: float = Field(math.radians(1.0), gt=0)
    level_sigma_rad: float = Field(math.radians(2.0), gt=0)
    unlevel_sigma_rad: float = Field(math.radians(20.0), gt=0)
    #: Neither steady nor a steady turn, but ‖f‖ within this of g: levelled with the fixes'
    #: acceleration taken out, σ ``unsteady_level_sigma_rad`` (:mod:`navfuse.estimators.self_init`).
    unsteady_accel_mps2: float = Field(2.0, gt=0)
    unsteady_level_sigma_rad: float = Field(math.radians(6.0), gt=0)
    height_sigma_m: float = Field(300.0, gt=0)
    vertical_velocity_sigma_mps: float = Field(3.0, gt=0)
    velocity_sigma_floor_mps: float = Field(1.0, gt=0)


class EstimatorConfig(BaseModel):
    """Configuration shared by both backends (``backend`` picks one)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    backend: Literal["eskf", "gtsam"] = "eskf"
    imu: ImuNoise = ImuNoise()
    fix_gate: GateConfig = GateConfig()
    aid_gate: GateConfig = GateConfig(probability=0.999)
    reset: ResetConfig = ResetConfig()
    #: Largest fix covariance inflation, reached as confidence → 0 (see :func:`fix_covariance_from_confidence`).
    fix_low_confidence_inflation: float = Field(25.0, ge=1.0)
    #: Divergence bound on the horizontal position 1σ, m.
    max_position_sigma_m: float = Field(1.0e4, gt=0)
    #: Delayed-measurement window, s (fixes older than this at arrival are rejected as stale).
    delay_window_s: float = Field(1.5, gt=0)
    #: Factor graph: add a fused fix to the smoother at once (a keyframe at the latest IMU sample),
    #: so ``estimate()`` reflects it right after ``feed_fix`` instead of at the next keyframe. Off by
    #: default until the fusion benchmark is re-run on its 5 seeds: measured on seed 1 it moves the
    #: acceptance RMSE 2.8565 → 2.8558 m but the no-odometry RMSE 26.4 → 29.2 m (that run also had the
    #: time-judged reset rule; the two were not separated).
    fix_update_at_once: bool = False
    #: Factor-graph keyframe rate, Hz, and smoother lag, s (``gtsam`` only).
    keyframe_rate_hz: float = Field(10.0, gt=0)
    #: The lag while odometry is fused (with odometry the two backends agree within centimetres at 5 s).
    #: A single fixed lag measured without odometry on dev seeds 11–20 (120 s dropouts, before the wind fix):
    #: 5 s 25.4 m RMSE mean, 2 s 29.6 m, 10 s 27.1 m.
    smoother_lag_s: float = Field(5.0, gt=0)
    #: Factor-graph lag while no odometry has been fused for ``smoother_lag_s``, s (``None``: always
    #: ``smoother_lag_s``). Without a velocity aid the fixed lag's marginal prior, frozen at the
    #: linearisation point of its time, is what made the smoother inconsistent (module doc of
    #: ``navfuse.estimators.factor_graph``, "Lag"): 20 s measured on seed 1 of the fusion study without
    #: odometry, 26.4 → 15.7 m RMSE (ESKF 15.9 m), but seed 2 11.4 → 37.2 m (ESKF 25.3 m): off by default,
    #: not a cure.
    smoother_lag_without_odometry_s: float | None = Field(None, gt=0)
    #: Factor graph (``gtsam`` only), while a baro is fused and no odometry has been for ``smoother_lag_s``:
    #: re-anchor the smoother (``FactorGraphEstimator._reanchor``) once a key held by the fixed lag's
    #: marginal is beyond ``REANCHOR_DELTA_WITH_HEIGHT`` (0.005 rad, 2 m, 1 m/s) of its linearisation point,
    #: the restart's prior one joint Gaussian with the baro and heading biases (their cross terms kept).
    #: Without it those keys drift 7–30 m from their linearisation points through a fix dropout, the IMU
    #: factor beside them is linearised that far from consistency, and the smoother gains tilt information
    #: the data do not hold (its tilt σ shrinks where the ESKF's grows). Measured on the fusion study without
    #: odometry, seeds 1–5 (docs/reacquisition.md): consistent (NEES in band ≥ 0.928) and ESKF-like, 18.9 /
    #: 26.8 / 27.0 / 24.3 / 16.1 m against 26.6 / 10.0 / 12.0 / 22.8 / 11.3 m without: mean 22.6 against
    #: 16.5 m (ESKF 21.4 m), so off by default.
    reanchor_with_height_source: bool = False
    #: ESKF: propagate the covariance once every N IMU samples with the summed Φ/Q (``eskf`` only).
    eskf_covariance_decimation: int = Field(10, ge=1, le=100)
    #: Model Earth rotation (gyro Earth-rate compensation and Coriolis); the IMU reports inertial rates.
    earth_rotation: bool = True
    #: ESKF extra states: barometer bias (m) and heading-sensor bias (rad), 1σ at start and random walk /√s.
    baro_bias_sigma0_m: float = Field(5.0, gt=0)
    baro_bias_rw_m: float = Field(0.02, gt=0)
    heading_bias_sigma0_rad: float = Field(0.05, gt=0)
    heading_bias_rw_rad: float = Field(1.0e-5, gt=0)
    #: Heading samples are fused with σ = max(reported σ, this), rad (both backends): attitude errors
    #: neither backend models (the IMU's scale factor and misalignment yaw it by mrad in each turn)
    #: would otherwise make a precise heading source overconfident (see the ESKF module doc).
    heading_sigma_floor_rad: float = Field(0.005, ge=0)
    #: Fixes farther than this from the origin (m, horizontal) are bad input (outside any map).
    max_fix_distance_m: float = Field(100_000.0, gt=0)
    #: Vertical divergence bound on the down-position 1σ, m: beyond it the estimator reports
    #: ``"vertical_divergence"`` (event and counter) and :attr:`Estimator.vertical_diverged` —
    #: without baro or fix altitude nothing observes the height and the INS vertical channel drifts.
    max_vertical_sigma_m: float = Field(100.0, gt=0)
    #: Innovation-consistency monitor of the fixes (:mod:`navfuse.aiding.consistency`).
    nis_monitor: NisMonitorConfig = NisMonitorConfig()
    #: Self-initialisation from fixes when none of ``initialize`` was called (:mod:`navfuse.estimators.self_init`).
    self_init: SelfInitConfig = SelfInitConfig()


@lru_cache(maxsize=256)
def chi2_threshold(dof: int, probability: float) -> float:
    """χ²_dof quantile at ``probability``: the gate on the normalised innovation squared (cached:
    every fix asks it again).

    ``2·gammaincinv(dof/2, p)`` — what ``scipy.stats.chi2.ppf(p, dof)`` computes (its ``_ppf``,
    then ``· scale 1 + loc 0``, both exact; ``p = 0`` → 0, ``p = 1`` → ∞, outside [0, 1] or
    ``dof ≤ 0`` → NaN as there), equal to the bit (tests/estimators/test_aiding.py). Through
    ``scipy.special`` (≈ 0.3 s to import) instead of ``scipy.stats`` (≈ 0.9 s at start-up)."""
    from scipy.special import gammaincinv  # imported here: only the processes that gate pay for it

    df, p = float(dof), float(probability)
    if not (df > 0.0 and 0.0 <= p <= 1.0):
        return math.nan
    if p == 0.0:
        return 0.0
    if p == 1.0:
        return math.inf
    return float(2.0 * gammaincinv(df / 2.0, p))


def fix_covariance_from_confidence(cov_ne: np.ndarray, confidence: float, low_confidence_inflation: float) -> np.ndarray:
    """The covariance a fix is fused with, from its reported covariance and its confidence.

    ``R = cov_ne · k(c)`` with ``k(c) = min(1 / c, low_confidence_inflation)``.

    Why ``1/c``: the confidence says how likely the fix is a *good* one (its error drawn
    from ``cov_ne``) rather than a wrong match — the parametric source draws inliers'
    confidences from ``U(0.5 − o/2, 1)`` and outliers' from ``U(0, 0.5 + o/2)``, and the
    error of a good fix does not depend on its confidence. Reading ``c`` as that
    probability, the expected log-likelihood of the good-fix/wrong-match mixture (the
    EM / iteratively-reweighted least-squares weight, the wrong-match branch carrying no
    position information) gives the fix ``c`` times the information of ``cov_ne``, i.e.
    ``R = cov_ne / c``. The gate (on ``cov_ne``) rejects the far outliers first, so this
    only sets how much a fix that passed counts. ``low_confidence_inflation`` caps the
    factor as ``c → 0`` (25 → ``c`` floored at 0.04). Never below the reported covariance.

    Measured (ESKF, dev seeds 11–20 of the acceptance benchmark, flown before the
    simulator's steady-wind fix — turbulence only — as are the other measurements
    quoted here): the former mapping
    ``25^(1 − c)`` inflated the parametric inliers' variance 3.1× on average (fix NIS
    0.48 per axis instead of 1); ``1/c`` inflates them 1.5× and lowered the horizontal
    RMSE mean from 2.65 m to 2.55 m.

    Tried and not used: weighting a fix that passed the gate by its *posterior*
    good-fix probability (``c`` as the prior, the innovation's likelihood against a
    wrong match spread uniformly over 1 km). That is ≈ 1 for nearly every fused fix, so
    it fuses inliers at ``cov_ne``: −0.3 % horizontal RMSE with odometry (ESKF, dev seeds
    11–20; factor graph −1.4 % on 16–20), but +14 % for the factor graph without odometry (25.4 →
    28.9 m mean) — after a dropout the gate is wide, and a wrong match 50–300 m off
    that passes it is then trusted fully, where ``1/c`` still down-weights it.
    """
    c = float(np.clip(confidence, 0.0, 1.0))
    k = low_confidence_inflation if c * low_confidence_inflation <= 1.0 else 1.0 / c
    return np.asarray(cov_ne, dtype=float) * k


def disputed_covariance(tentative: NavEstimate, committed: NavEstimate) -> np.ndarray:
    """Covariance of the equal mixture of two estimates, moment-matched about the tentative
    one's state: ``½(P_t + P_c) + ¼·d·dᵀ``, ``d`` the difference of their positions and
    velocities (m, m/s; the attitude and bias blocks average, their difference left out)."""
    d = np.zeros(15)
    d[0:3] = np.asarray(committed.p_ned, float) - np.asarray(tentative.p_ned, float)
    d[3:6] = np.asarray(committed.v_ned, float) - np.asarray(tentative.v_ned, float)
    P = 0.5 * (np.asarray(tentative.cov, float) + np.asarray(committed.cov, float)) + 0.25 * np.outer(d, d)
    return 0.5 * (P + P.T)


@dataclass(frozen=True)
class EstimatorEvent:
    """Something the estimator did on its own: ``kind`` is ``"reset_to_fixes"``,
    ``"consensus"``, ``"reacquisition"``, ``"divergence"`` or ``"recovery"``; ``detail`` says
    why, for people. ``fix_times``: for a consensus, reset or recovery, the times of validity
    (s) of the fixes that agreed and were used — fixes that were held for agreement or gated
    out one by one and enter the estimate through this event."""

    t: float
    kind: str
    detail: str = ""
    fix_times: tuple[float, ...] = ()


class InputCounters(Counter):
    """Counts of bad or skipped inputs by kind (``"imu_nonfinite"``, ``"imu_time_backwards"``,
    ``"fix_bad_covariance"``, ``"fix_stale"``, ``"divergence"`` …). Reported, never raised."""


class Estimator(ABC):
    """Navigation estimator: NED position, velocity, attitude, IMU biases and covariance."""

    def __init__(self, origin: GeoOrigin, config: EstimatorConfig) -> None:
        self.origin = origin
        #: Geodetic height of local NED points (baro and GNSS altitudes are heights above the ellipsoid).
        self.vertical = LocalVertical.of(origin)
        self.config = config
        self.aid_log: list[AidStatus] = []
        self.counters = InputCounters()
        self.reset_counter = 0
        self.events: list[EstimatorEvent] = []
        m = config.nis_monitor
        #: Innovation consistency of the fixes (:mod:`navfuse.aiding.consistency`).
        self.fix_consistency = NisMonitor(m.window, m.too_optimistic_ratio, m.too_pessimistic_ratio)
        self._vertical_diverged = False
        self._pre_init_fixes: list[FixSample] = []
        self._pre_init_imu: deque[ImuSample] = deque()
        #: While fixes are held for a consensus (:func:`navfuse.aiding.reset.consensus_hold_due`):
        #: the *tentative* estimate — an ESKF started from this one at the first held fix that fuses
        #: the held fixes by its own gate, what the estimator would have done without the hold.
        #: :meth:`estimate` reports it (the track is not left to drift while the consensus
        #: forms); nothing of it is committed: the first fix this estimator fuses (the consensus,
        #: a reset, a fix the gate passes) drops it.
        self._tentative: "Estimator | None" = None
        #: The tentative estimate's gate rejected the newest held fix (see :meth:`estimate`).
        self._tentative_disputed = False
        self._fix_fused_since_init = True

    # ------------------------------------------------------------------ shared bookkeeping

    def _log(self, status: AidStatus) -> AidStatus:
        """Append ``status`` to :attr:`aid_log`; gate-tested fixes feed the NIS monitor; a fused
        fix drops the tentative estimate of a consensus hold."""
        self.aid_log.append(status)
        if status.fused and status.source in ("fix", "ground_point"):
            self._tentative = None
        if status.source == "fix" and status.reason in ("", "gate") and math.isfinite(status.test_ratio):
            k = len(status.innovation)
            change = self.fix_consistency.add(status.test_ratio * chi2_threshold(k, self.config.fix_gate.probability), k)
            if change is not None:
                self.events.append(EstimatorEvent(float(status.t), f"noise_{change}",
                                                  f"median fix NIS {self.fix_consistency.ratio:.2f}× its χ² median "
                                                  f"over the last {self.fix_consistency.window} fixes"))
        return status

    @property
    def vertical_diverged(self) -> bool:
        """True while the down-position σ exceeds ``config.max_vertical_sigma_m``."""
        return self._vertical_diverged

    def _check_vertical(self, t: float, var_d: float) -> None:
        """Vertical divergence bound (reported, not reset: nothing observes the height)."""
        sigma = math.sqrt(max(var_d, 0.0)) if math.isfinite(var_d) else math.inf
        beyond = sigma > self.config.max_vertical_sigma_m
        if beyond and not self._vertical_diverged:
            self.counters["vertical_divergence"] += 1
            self.events.append(EstimatorEvent(float(t), "vertical_divergence",
                                              f"down σ {sigma:.0f} m beyond {self.config.max_vertical_sigma_m:.0f} m: "
                                              "no height source (baro or fix altitude)"))
        self._vertical_diverged = beyond

    # ------------------------------------------------------------------ self-initialisation

    def _buffer_imu_before_init(self, sample: ImuSample) -> None:
        """Keep the last ``self_init.level_window_s`` of IMU samples for levelling."""
        self.counters["imu_before_init"] += 1
        buf = self._pre_init_imu
        if buf and sample.t <= buf[-1].t:
            return
        buf.append(sample)
        while buf and buf[0].t < sample.t - self.config.self_init.level_window_s:
            buf.popleft()

    def _fix_before_init(self, fix: Fix, z_ne: np.ndarray) -> AidStatus:
        """A usable fix before :meth:`initialize`: buffered, and the filter starts itself once enough agree."""
        from navfuse.aiding.gate import rejected_input

        cfg = self.config.self_init
        if not cfg.enabled:
            self.counters["fix_before_init"] += 1
            return self._log(rejected_input(fix.t, "fix", z_ne, "not_initialized"))
        self._pre_init_fixes.append(FixSample(float(fix.t), np.asarray(z_ne, float), np.asarray(fix.cov_ne, float),
                                              fix.alt_m, fix.alt_var_m2))
        self._pre_init_fixes = [f for f in self._pre_init_fixes if f.t >= fix.t - cfg.max_span_s]
        if self.initialize_from_fixes():
            return self._log(replace(rejected_input(fix.t, "fix", z_ne, "self_init"), fused=True))
        self.counters["fix_before_init"] += 1
        return self._log(rejected_input(fix.t, "fix", z_ne, "buffered_for_self_init"))

    def initialize_from_fixes(self, fixes: list[Fix] | None = None) -> bool:
        """Start from fixes (and the IMU's levelling) instead of a hand-made state.

        ``fixes``: added to those buffered since construction (usable fixes fed before any
        :meth:`initialize` are buffered automatically and this runs at each). Starts at the
        latest buffered IMU time (else the latest fix's arrival) when enough fixes agree
        (:class:`SelfInitConfig`); returns whether it did. See :mod:`navfuse.estimators.self_init`.
        """
        from navfuse.aiding.fix import check_fix, fix_position_ne
        from navfuse.estimators.self_init import initial_state

        for fix in fixes or []:
            if check_fix(fix, self.origin, self.config.max_fix_distance_m) is None:
                self._pre_init_fixes.append(FixSample(float(fix.t), fix_position_ne(fix, self.origin),
                                                      np.asarray(fix.cov_ne, float), fix.alt_m, fix.alt_var_m2))
        if not self._pre_init_fixes:
            return False
        imu = list(self._pre_init_imu)
        t0 = imu[-1].t if imu else max(f.t for f in self._pre_init_fixes)
        f_b = np.array([s.f_b for s in imu], dtype=float).reshape(-1, 3)
        w_b = np.array([s.omega_b for s in imu], dtype=float).reshape(-1, 3)
        state = initial_state(self._pre_init_fixes, f_b, w_b, t0, self.config.self_init, self.config.imu, self.vertical)
        if state is None:
            return False
        self.initialize(state.t, state.p_ned, state.v_ned, state.q_nb, state.cov)
        self._fix_fused_since_init = False  # the next fixes are judged by a consensus while the gate is wide
        self.events.append(EstimatorEvent(state.t, "self_init", f"from {state.n_fixes} fixes, "
                                          + ("levelled from the IMU" if state.levelled else "not levelled (IMU not steady)")))
        self._pre_init_fixes, self._pre_init_imu = [], deque()
        return True

    @abstractmethod
    def initialize(self, t: float, p_ned: np.ndarray, v_ned: np.ndarray, q_nb: np.ndarray, cov: np.ndarray) -> None:
        """Start the filter at time ``t`` from a state and a 15×15 covariance (order as in NavEstimate)."""

    @property
    @abstractmethod
    def initialized(self) -> bool:
        """Whether :meth:`initialize` has been called (or the filter self-initialised from fixes)."""

    @abstractmethod
    def feed_imu(self, sample: ImuSample) -> None:
        """Propagate with one IMU sample (bad samples are counted in :attr:`counters` and skipped)."""

    def feed_imu_rows(self, rows, start: int = 0, stop: int | None = None) -> None:
        """:meth:`feed_imu` of ``ImuSample(t, (f0, f1, f2), (w0, w1, w2))`` for each ``rows[k] = (t, f0,
        f1, f2, w0, w1, w2)`` — s, specific force m/s², rate rad/s (FRD), Python floats — with
        ``start ≤ k < stop`` (``stop`` None: to the end), in order. Backends override it to skip the
        sample objects (the runners' hot loop)."""
        for k in range(start, len(rows) if stop is None else stop):
            r = rows[k]
            self.feed_imu(ImuSample(r[0], tuple(r[1:4]), tuple(r[4:7])))

    @abstractmethod
    def feed_fix(self, fix: Fix) -> AidStatus:
        """Fuse an absolute horizontal fix at its time of validity ``fix.t``."""

    @abstractmethod
    def feed_baro(self, t: float, alt_m: float, sigma_m: float) -> AidStatus:
        """Fuse a barometric altitude (m, positive up, same datum as ``origin.h_m``)."""

    @abstractmethod
    def feed_heading(self, t: float, yaw_rad: float, sigma_rad: float) -> AidStatus:
        """Fuse a magnetometer heading (true yaw, rad)."""

    @abstractmethod
    def feed_odometry(self, t: float, v_b: np.ndarray, sigma_mps: np.ndarray) -> AidStatus:
        """Fuse a body-frame (FRD) velocity, m/s, with per-axis 1σ."""

    def estimate(self) -> NavEstimate:
        """The state at the latest IMU time, with its covariance (while fixes are held for a
        consensus, the tentative estimate that fuses them one by one: :attr:`_tentative`).

        While the newest held fix is one the tentative estimate's gate rejected, the tentative
        estimate and the held fixes disagree: either may be the wrong one (a wrong match fused
        first, measured on seed 4 of ``benchmarks/reacquisition.py``: the tentative estimate
        375 m off at σ 70 m for 25 s), and the committed prediction is as plausible. The reported
        covariance is then the moment-matched equal mixture of the two,
        ``½(P_t + P_c) + ¼·d·dᵀ`` (``d``: their position and velocity difference), the state the
        tentative one's."""
        if self._tentative is not None:
            e = self._tentative.estimate()
            if self._tentative_disputed:
                e = replace(e, cov=disputed_covariance(e, self._committed_estimate()))
            return replace(e, reset_counter=self.reset_counter)
        return self._committed_estimate()

    def estimate_at(self, t: float) -> NavEstimate:
        """See :meth:`_committed_estimate_at` (the tentative estimate's, while there is one, for a
        ``t`` since it started)."""
        tent = self._tentative
        if tent is not None and math.isfinite(float(t)) and float(t) >= tent._t_started:
            return replace(tent.estimate_at(t), reset_counter=self.reset_counter)
        return self._committed_estimate_at(t)

    def _tentative_fix(self, fix: Fix) -> None:
        """A fix held for a consensus: the tentative estimate (started from this one's state and
        covariance at the first held fix) fuses it by its own gate. A fix valid before that start
        is moved to it along this estimator's own predicted motion."""
        from navfuse.aiding.fix import fix_position_ne
        from navfuse.estimators.eskf import EskfEstimator

        if self._tentative is None:
            e = self._committed_estimate()
            cfg = self.config.model_copy(update={"backend": "eskf",
                                                 "reset": self.config.reset.model_copy(update={"consensus_after_gap": False})})
            tent = EskfEstimator(self.origin, cfg)
            tent.initialize(e.t, e.p_ned, e.v_ned, e.q_nb, e.cov)
            tent._x[10:16] = [*map(float, e.b_a), *map(float, e.b_g)]
            tent._t_started = float(e.t)
            self._tentative = tent
            self._tentative_fused_t = []
            self._tentative_disputed = False
        tent = self._tentative
        t_valid = float(fix.t)
        if fix.t < tent._t_started:
            try:
                shift = self._committed_estimate().p_ned[:2] - self._committed_estimate_at(fix.t).p_ned[:2]
            except ValueError:
                return
            z = fix_position_ne(fix, self.origin) + shift
            fix = Fix.from_ned(self.origin, z[0], z[1], fix.cov_ne, t=tent._t_started, t_arrival=tent._t_started,
                               confidence=fix.confidence, provenance=fix.provenance, alt_m=fix.alt_m, alt_var_m2=fix.alt_var_m2)
        status = tent.feed_fix(fix)
        if status.fused:
            self._tentative_fused_t.append(t_valid)
        self._tentative_disputed = not status.fused and status.reason == "gate"

    def _tentative_agrees(self, reset) -> "Estimator | None":
        """The tentative estimate when it fused exactly the fixes of the consensus ``reset``
        (:class:`navfuse.aiding.reset.FixReset`) — then it *is* the sequential fusion of that
        consensus, which keeps what each fix said about velocity and attitude — else None."""
        tent = self._tentative
        if tent is None or tent.diverged:
            return None
        mine = sorted(round(t, 6) for t in self._tentative_fused_t)
        return tent if mine == sorted(round(t, 6) for t in reset.fix_times) else None

    @abstractmethod
    def _committed_estimate(self) -> NavEstimate:
        """The state at the latest IMU time, with its covariance."""

    @abstractmethod
    def _committed_estimate_at(self, t: float) -> NavEstimate:
        """The state at a recent time ``t`` (s) — e.g. a camera frame's exposure, whose
        orthorectification needs the attitude and height *then* — with its covariance.

        ``t`` may lie anywhere in the estimator's buffer: at least the last
        ``delay_window_s`` seconds (the ESKF's replay buffer; the factor graph keeps its
        smoother lag). ``t`` at or after the latest IMU sample gives :meth:`estimate`.
        Raises ``ValueError`` for a ``t`` before the buffer, after the latest IMU sample or
        not finite, ``RuntimeError`` before initialisation. What "the state at ``t``" is
        depends on the backend: the ESKF's *filtered* state (measurements valid up to
        ``t``, delayed ones included), the factor graph's *smoothed* one (measurements up
        to now, within the lag).
        """

    def _estimate_time(self, t: float, latest_s: float) -> float:
        """``t`` as a float after :meth:`estimate_at`'s checks against the latest IMU time."""
        if not self.initialized:
            raise RuntimeError(f"{type(self).__name__}.estimate_at() called before initialize()")
        t = float(t)
        if not math.isfinite(t) or t > latest_s + 1e-9:
            raise ValueError(f"estimate_at: t={t} is not a time up to the latest IMU sample ({latest_s:.6f} s)")
        return t
