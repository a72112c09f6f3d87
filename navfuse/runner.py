"""The study runner: fly (or load) a flight, deny GNSS, feed an estimator, record what it did.

:func:`run_study` merges every stream in *arrival* order (IMU at its sample time,
baro/heading/odometry at theirs, fixes at ``t_arrival``), initialises from GNSS truth at
the start (or from the first fix with a large prior), and records the fused estimate at
``estimate_rate_hz`` beside an IMU-only dead-reckoning run from the same start (the
same ESKF, fed the same GNSS fixes before the denial and nothing after it).

The fix source after the denial is any :class:`~navfuse.fixsources.FixSource`
(parametric by default; a CVGL adapter plugs in the same way). For closed-loop studies
:class:`FusedNavigation` exposes an estimator as the simulator's ``NavigationSource``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from navfuse.estimators.base import Estimator, EstimatorConfig, EstimatorEvent, ImuNoise
from navfuse.fixsources import FixSource
from navfuse.fixsources.parametric import ParametricFixConfig, ParametricFixSource
from navfuse.records import AidStatus, Fix, FlightLog


def acceptance_fixes() -> ParametricFixConfig:
    """The acceptance benchmark's post-denial fixes: 1 Hz, σ 5 m, 10 % outliers at 50–300 m,
    0.3 s latency, two 60 s dropouts."""
    return ParametricFixConfig(
        name="parametric", rate_hz=1.0, sigma_m=5.0, outlier_probability=0.1, outlier_distance_m=(50.0, 300.0),
        latency_s=0.3, dropouts=[(200.0, 260.0), (400.0, 460.0)], seed=11,
    )


def default_gnss() -> ParametricFixConfig:
    """GNSS-like fixes before the denial: 5 Hz, σ 1.5 m horizontal, 3 m vertical, confidence 1."""
    return ParametricFixConfig(
        name="gnss", rate_hz=5.0, sigma_m=1.5, altitude_sigma_m=3.0, fixed_confidence=1.0, seed=12,
    )


class InitSigma(BaseModel):
    """1σ of the initial state when initialising from GNSS truth (m, m/s, rad)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    position_m: float = Field(2.0, gt=0)
    velocity_mps: float = Field(0.3, gt=0)
    roll_pitch_rad: float = Field(math.radians(1.0), gt=0)
    yaw_rad: float = Field(math.radians(3.0), gt=0)


class StudyConfig(BaseModel):
    """One GNSS-denied study: which flight, which estimator, which fixes and aids."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    #: Scenario YAML; None → the default scenario shipped with ``sim``.
    scenario: str | None = None
    #: Overrides the scenario seed and derives the fix sources' seeds from it; None → as configured.
    seed: int | None = Field(None, ge=0)
    estimator: EstimatorConfig = EstimatorConfig()
    #: Set the estimator's IMU noise densities and turn-on bias σ from the scenario's IMU grade.
    imu_noise_from_scenario: bool = True
    gnss: ParametricFixConfig = Field(default_factory=default_gnss)
    gnss_denied_from_s: float = Field(60.0, ge=0)
    fixes: ParametricFixConfig = Field(default_factory=acceptance_fixes)
    use_baro: bool = True
    use_heading: bool = True
    use_odometry: bool = True
    estimate_rate_hz: float = Field(10.0, gt=0, le=200)
    init: Literal["truth", "first_fix"] = "truth"
    init_sigma: InitSigma = InitSigma()


@dataclass
class Trajectory:
    """Estimates recorded at the study's estimate rate: ``t`` (N,), ``p_ned``/``v_ned`` (N, 3),
    ``q_nb`` (N, 4), ``cov`` (N, 15, 15) in NavEstimate's order."""

    t: np.ndarray
    p_ned: np.ndarray
    v_ned: np.ndarray
    q_nb: np.ndarray
    cov: np.ndarray


@dataclass
class StudyResult:
    """Everything a study produced (computation only; :mod:`navfuse.report` writes it)."""

    config: StudyConfig
    flight: FlightLog
    truth: Trajectory  # truth at the estimate times (cov zeros)
    fused: Trajectory
    imu_only: Trajectory
    fixes: list[Fix]  # post-denial fixes fed to the estimator
    gnss_fixes: list[Fix]
    aid_log: list[AidStatus]
    counters: dict[str, int]
    events: list[EstimatorEvent]
    reset_counter: int
    timing: dict[str, float] = field(default_factory=dict)

    @property
    def denied_from_s(self) -> float:
        return self.config.gnss_denied_from_s


def imu_noise_for_grade(grade: str, base: ImuNoise) -> ImuNoise:
    """Filter noise for a simulator IMU grade (:meth:`ImuNoise.preset`): its densities and turn-on
    σ, floored at tiny values for the ``ideal`` grade (a filter needs some process noise)."""
    return ImuNoise.preset(grade)


def load_flight(config: StudyConfig, progress: bool = False) -> FlightLog:
    """Fly the study's scenario (with its seed override)."""
    from sim.flight.simulator import simulate
    from sim.scenario import load_scenario

    scenario = load_scenario(config.scenario)
    if config.seed is not None:
        scenario = scenario.with_seed(config.seed)
    return simulate(scenario, progress=progress)


def _seeded(cfg: ParametricFixConfig, seed: int | None, salt: int) -> ParametricFixConfig:
    if seed is None:
        return cfg
    return cfg.model_copy(update={"seed": int(np.random.SeedSequence([seed, salt]).generate_state(1)[0])})


def _estimator_config(config: StudyConfig, flight: FlightLog) -> EstimatorConfig:
    est = config.estimator
    scenario = flight.metadata.get("scenario")
    grade = scenario.get("sensors", {}).get("imu", {}).get("grade") if isinstance(scenario, dict) else None
    if config.imu_noise_from_scenario and grade:
        est = est.model_copy(update={"imu": imu_noise_for_grade(grade, est.imu)})
    return est


def initial_covariance(sigma: InitSigma, imu: ImuNoise) -> np.ndarray:
    """15×15 initial covariance (NavEstimate order) from :class:`InitSigma` and the IMU turn-on σ."""
    d = np.r_[
        [sigma.position_m**2] * 3, [sigma.velocity_mps**2] * 3,
        [sigma.roll_pitch_rad**2] * 2, [sigma.yaw_rad**2],
        [imu.accel_bias_sigma0**2] * 3, [imu.gyro_bias_sigma0**2] * 3,
    ]
    return np.diag(d)


def _aid_events(flight: FlightLog, config: StudyConfig, fixes: list[Fix], gnss: list[Fix], t0: float) -> list[tuple]:
    """(t_arrival, order, kind, payload) for every aiding input after ``t0``, sorted."""
    ev: list[tuple] = []
    for f in gnss:
        ev.append((f.t_arrival, 0, "fix", f))
    for f in fixes:
        ev.append((f.t_arrival, 0, "fix", f))
    if config.use_baro:
        ev += [(float(r["t"]), 1, "baro", (float(r["t"]), float(r["alt_m"]), float(r["sigma_m"]))) for r in flight.baro]
    if config.use_heading:
        ev += [(float(r["t"]), 2, "heading", (float(r["t"]), float(r["yaw_rad"]), float(r["sigma_rad"]))) for r in flight.heading]
    if config.use_odometry:
        ev += [(float(r["t"]), 3, "odometry", (float(r["t"]), r["v_b"].copy(), r["sigma_mps"].copy())) for r in flight.odometry]
    ev = [e for e in ev if e[0] > t0]
    ev.sort(key=lambda e: (e[0], e[1]))
    return ev


def _feed(est: Estimator, kind: str, payload) -> None:
    if kind == "fix":
        est.feed_fix(payload)
    elif kind == "baro":
        est.feed_baro(*payload)
    elif kind == "heading":
        est.feed_heading(*payload)
    else:
        est.feed_odometry(*payload)


def imu_float_rows(imu: np.ndarray) -> list[list[float]]:
    """IMU_DTYPE rows as the ``(t, fx, fy, fz, wx, wy, wz)`` float lists :meth:`Estimator.feed_imu_rows` takes."""
    return np.column_stack([imu["t"], imu["f_b"], imu["omega_b"]]).tolist()


def imu_block_end(t_list: list[float], i: int, t_stop: float, t_record: float) -> int:
    """End (exclusive) of the block of IMU samples from ``i`` that the runners feed in one call:
    up to the last sample at or before ``t_stop`` (the next aiding input), or to the first one at or
    after ``t_record`` (an estimate is recorded after it), whichever comes first."""
    j, n = i, len(t_list)
    while j < n and t_list[j] <= t_stop:
        j += 1
        if t_list[j - 1] >= t_record:
            break
    return j


def feed_log_row(est: Estimator, kind: str, item) -> None:
    """Feed one aiding sample to ``est``: a :class:`~navfuse.records.Fix` (``kind="fix"``) or a
    row of a FlightLog stream (``"baro"``, ``"heading"``, ``"odometry"``; dtypes in records.py)."""
    if kind == "fix":
        est.feed_fix(item)
    elif kind == "baro":
        est.feed_baro(float(item["t"]), float(item["alt_m"]), float(item["sigma_m"]))
    elif kind == "heading":
        est.feed_heading(float(item["t"]), float(item["yaw_rad"]), float(item["sigma_rad"]))
    elif kind == "odometry":
        est.feed_odometry(float(item["t"]), item["v_b"], item["sigma_mps"])
    else:
        raise ValueError(f"unknown aiding stream {kind!r} (expected fix, baro, heading or odometry)")


class _Recorder:
    def __init__(self, n_max: int) -> None:
        self.t = np.full(n_max, np.nan)
        self.p = np.zeros((n_max, 3))
        self.v = np.zeros((n_max, 3))
        self.q = np.zeros((n_max, 4))
        self.cov = np.zeros((n_max, 15, 15))
        self.n = 0

    def add(self, est: Estimator) -> None:
        e = est.estimate()
        k = self.n
        self.t[k], self.p[k], self.v[k], self.q[k], self.cov[k] = e.t, e.p_ned, e.v_ned, e.q_nb, e.cov
        self.n += 1

    def trajectory(self) -> Trajectory:
        n = self.n
        return Trajectory(self.t[:n], self.p[:n], self.v[:n], self.q[:n], self.cov[:n])


def _truth_at(flight: FlightLog, t: np.ndarray) -> Trajectory:
    tt = flight.truth["t"]
    idx = np.clip(np.searchsorted(tt, t), 0, len(tt) - 1)
    tr = flight.truth[idx]
    return Trajectory(t.copy(), tr["p_ned"].copy(), tr["v_ned"].copy(), tr["q_nb"].copy(), np.zeros((len(t), 15, 15)))


def _initialize(est: Estimator, flight: FlightLog, config: StudyConfig, est_cfg: EstimatorConfig, first_fix: Fix | None) -> float:
    t0_row = flight.truth[0]
    P0 = initial_covariance(config.init_sigma, est_cfg.imu)
    if config.init == "truth" or first_fix is None:
        est.initialize(float(t0_row["t"]), t0_row["p_ned"], t0_row["v_ned"], t0_row["q_nb"], P0)
        return float(t0_row["t"])
    # first fix with a large prior: horizontal position from the fix, height from the baro, attitude
    # level with the first heading, velocity from the first odometry sample — no truth
    from navfuse.aiding.altitude import LocalVertical
    from navfuse.aiding.fix import fix_position_ne
    from navfuse.estimators.eskf import quat_to_rot

    t = float(first_fix.t_arrival)
    yaw = _first_after(flight.heading, t, "yaw_rad", 0.0)
    q = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
    alt = _first_after(flight.baro, t, "alt_m", flight.origin.h_m)
    v_b = _first_after(flight.odometry, t, "v_b", np.zeros(3))
    p_ne = fix_position_ne(first_fix, flight.origin)
    vertical = LocalVertical.of(flight.origin)  # p_d whose geodetic height is the baro's
    p = np.r_[p_ne, vertical.height(np.r_[p_ne, 0.0]) - alt]
    wide = InitSigma(position_m=1.0, velocity_mps=5.0, roll_pitch_rad=np.radians(15.0), yaw_rad=np.radians(10.0))
    P0 = initial_covariance(wide, est_cfg.imu)
    P0[0:2, 0:2] = np.asarray(first_fix.cov_ne) * 4.0
    P0[2, 2] = 25.0
    est.initialize(t, p, quat_to_rot(q) @ np.asarray(v_b, dtype=float), q, P0)
    return t


def _first_after(stream: np.ndarray, t: float, name: str, default):
    """``stream[name]`` of the last sample at or before ``t`` (the first sample if none), else ``default``."""
    if len(stream) == 0:
        return default
    k = max(int(np.searchsorted(stream["t"], t, side="right")) - 1, 0)
    return stream[name][k]


def run_study(
    config: StudyConfig, flight_log: FlightLog | None = None, progress: bool = False,
    fix_source: FixSource | None = None,
) -> StudyResult:
    """Run one study (see the module docstring); ``fix_source`` replaces the parametric post-denial fixes."""
    from navfuse.estimators import create

    t_wall = time.perf_counter()
    flight = flight_log if flight_log is not None else load_flight(config, progress=progress)
    t_fly = time.perf_counter() - t_wall
    est_cfg = _estimator_config(config, flight)
    t_start, t_end = float(flight.truth["t"][0]), float(flight.truth["t"][-1])
    denial = config.gnss_denied_from_s
    gnss_src = ParametricFixSource(_seeded(config.gnss, config.seed, 1))
    source = fix_source or ParametricFixSource(_seeded(config.fixes, config.seed, 2))
    gnss = gnss_src.fixes(flight.truth, flight.origin, t_start, min(denial, t_end)) if config.init == "truth" else []
    fixes = source.fixes(flight.truth, flight.origin, max(denial, t_start) if gnss else t_start, t_end + 1e-9)

    fused = create(flight.origin, est_cfg)
    t0 = _initialize(fused, flight, config, est_cfg, fixes[0] if fixes else None)
    imu_only = create(flight.origin, est_cfg.model_copy(update={"backend": "eskf"}))
    _initialize(imu_only, flight, config, est_cfg, fixes[0] if fixes else None)

    events = _aid_events(flight, config, fixes, gnss, t0)
    imu_t = flight.imu["t"]
    t_list = imu_t.tolist()
    imu_rows = imu_float_rows(flight.imu)
    n_rec = int((t_end - t0) * config.estimate_rate_hz) + 2
    rec_fused, rec_dr = _Recorder(n_rec), _Recorder(n_rec)
    rec_dt = 1.0 / config.estimate_rate_hz
    next_rec = t0
    i = int(np.searchsorted(imu_t, t0, side="right"))
    n_imu = len(imu_t)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=round(t_end - t0), unit="sim s", desc=f"fusing ({est_cfg.backend})")
    last_bar = t0
    t_fuse = time.perf_counter()
    ev_i = 0
    while i < n_imu or ev_i < len(events):
        t_next_ev = events[ev_i][0] if ev_i < len(events) else math.inf
        while i < n_imu and t_list[i] <= t_next_ev:
            # the samples up to the next aiding event, in blocks that end at each recorded one
            rec_t, recording = next_rec - 1e-9, rec_fused.n < n_rec
            j = imu_block_end(t_list, i, t_next_ev, rec_t if recording else math.inf)
            fused.feed_imu_rows(imu_rows, i, j)
            imu_only.feed_imu_rows(imu_rows, i, j)
            if recording and t_list[j - 1] >= rec_t:
                rec_fused.add(fused)
                rec_dr.add(imu_only)
                next_rec += rec_dt
            i = j
        if ev_i < len(events):
            _, _, kind, payload = events[ev_i]
            _feed(fused, kind, payload)
            if kind == "fix" and payload.t < denial and payload.provenance.source == config.gnss.name:
                _feed(imu_only, kind, payload)
            ev_i += 1
        if bar is not None and t_list[min(i, n_imu - 1)] - last_bar >= 1.0:
            bar.update(round(t_list[min(i, n_imu - 1)] - last_bar))
            last_bar = t_list[min(i, n_imu - 1)]
    t_fuse = time.perf_counter() - t_fuse
    if bar is not None:
        bar.close()
    fused_tr = rec_fused.trajectory()
    return StudyResult(
        config=config, flight=flight, truth=_truth_at(flight, fused_tr.t), fused=fused_tr,
        imu_only=rec_dr.trajectory(), fixes=fixes, gnss_fixes=gnss, aid_log=list(fused.aid_log),
        counters=dict(fused.counters), events=list(fused.events), reset_counter=fused.reset_counter,
        timing={"fly_s": t_fly, "fuse_s": t_fuse, "imu_samples": float(n_imu), **_update_timing(fused)},
    )


def _update_timing(est: Estimator) -> dict[str, float]:
    """Median per-update wall time of backends that record it (the factor graph's ``update_times_s``)."""
    times = getattr(est, "update_times_s", None)
    if not times:
        return {}
    ms = 1e3 * np.asarray(times, dtype=float)
    return {"update_ms_median": float(np.median(ms)), "update_ms_p95": float(np.percentile(ms, 95)),
            "updates": float(len(ms))}


class FusedNavigation:
    """An estimator seen as the simulator's ``NavigationSource`` (closed-loop guidance)."""

    def __init__(self, estimator: Estimator) -> None:
        self.estimator = estimator

    def position_velocity(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        e = self.estimator.estimate()
        return e.p_ned, e.v_ned


def study_config_from_file(path: str | Path) -> StudyConfig:
    """Read a StudyConfig from YAML/JSON, naming the file in any validation error."""
    import yaml
    from pydantic import ValidationError

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"study config {path} does not exist")
    data: Any = yaml.safe_load(path.read_text()) or {}
    try:
        return StudyConfig.model_validate(data)
    except ValidationError as err:
        raise ValueError(f"invalid study config {path}: {err}") from err
