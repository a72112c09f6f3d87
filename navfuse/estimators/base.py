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
:meth:`Estimator.estimate` at "now" reflects it.

State and covariance are reported as :class:`~navfuse.records.NavEstimate` (15×15
covariance, order δp, δv, δθ_ned, δb_a, δb_g).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections import Counter
from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy.stats import chi2

from navfuse.aiding.altitude import LocalVertical
from navfuse.records import AidStatus, Fix, GeoOrigin, ImuSample, NavEstimate


class ImuNoise(BaseModel):
    """Continuous-time IMU noise densities the filter assumes (see REFERENCE.md's table).

    ``gyro_noise``: rad/s/√Hz; ``gyro_bias_rw``: rad/s²/√Hz; ``accel_noise``:
    m/s²/√Hz; ``accel_bias_rw``: m/s³/√Hz. ``*_bias_sigma0``: 1σ of the initial
    (turn-on) bias, rad/s and m/s².
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    gyro_noise: float = Field(8.7e-5, gt=0)
    gyro_bias_rw: float = Field(2.0e-5, gt=0)
    accel_noise: float = Field(3.9e-3, gt=0)
    accel_bias_rw: float = Field(3.0e-3, gt=0)
    gyro_bias_sigma0: float = Field(1e-2, gt=0)
    accel_bias_sigma0: float = Field(0.1, gt=0)


class GateConfig(BaseModel):
    """χ² innovation gate: a measurement of dimension k is fused when
    yᵀS⁻¹y ≤ χ²_k(probability). ``test_ratio`` = yᵀS⁻¹y / χ²_k(probability)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    probability: float = Field(0.99, gt=0.5, lt=1.0)


class ResetConfig(BaseModel):
    """Position reset to the fixes after repeated rejections while uncertainty grows.

    After ``after_rejections`` consecutive rejected fixes spanning at least
    ``min_span_s`` seconds, the estimator resets its horizontal position to the most
    recent fixes (mean of the last ``after_rejections``) when they agree with each
    other within ``consistency_m``, and increments its reset counter.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    after_rejections: int = Field(5, ge=2)
    min_span_s: float = Field(3.0, ge=0)
    consistency_m: float = Field(30.0, gt=0)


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
    #: Factor-graph keyframe rate, Hz, and smoother lag, s (``gtsam`` only).
    keyframe_rate_hz: float = Field(10.0, gt=0)
    #: The 5 s lag measured best for the factor graph without odometry (dev seeds 11–20, RMSE mean 25.4 m;
    #: 2 s: 29.6 m, 10 s: 27.1 m).
    smoother_lag_s: float = Field(5.0, gt=0)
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


def chi2_threshold(dof: int, probability: float) -> float:
    """χ²_dof quantile at ``probability``: the gate on the normalised innovation squared."""
    return float(chi2.ppf(probability, dof))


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


@dataclass(frozen=True)
class EstimatorEvent:
    """Something the estimator did on its own: ``kind`` is ``"reset_to_fixes"``,
    ``"divergence"`` or ``"recovery"``; ``detail`` says why, for people."""

    t: float
    kind: str
    detail: str = ""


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

    @abstractmethod
    def estimate(self) -> NavEstimate:
        """The state at the latest IMU time, with its covariance."""

    @abstractmethod
    def estimate_at(self, t: float) -> NavEstimate:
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
