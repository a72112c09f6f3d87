"""The flight simulator: JSBSim + guidance + sensors, step-wise or in one call.

``FlightSimulator(scenario)`` starts the airframe in the air at the route's start;
``run_until(t)`` advances JSBSim at the IMU rate to time ``t`` and returns a
:class:`SimChunk` with the new truth and sensor samples (a closed-loop runner
interleaves its estimator between calls, and guidance reads the
:class:`~sim.flight.guidance.NavigationSource` it was given). ``simulate(scenario)``
flies the whole scenario and returns a :class:`navfuse.records.FlightLog`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from navfuse.records import LOG_UNITS, FlightLog
from sim.flight.airframes import CONTROLLERS
from sim.flight.guidance import NavigationSource, TruthNavigation, WaypointGuidance
from sim.flight.jsbsim_fdm import (
    FT_M,
    OriginFrame,
    RAW_WIDTH,
    apply_steady_wind,
    load_fdm,
    make_quaternions_continuous,
    property_getters,
    set_atmosphere,
    set_initial_conditions,
)
from sim.sensors.suite import STREAM_DTYPES, SensorSuite, seed_sequence

class FlightError(RuntimeError):
    """The simulated flight left the envelope (hit the ground, NaN state)."""


@dataclass
class SimChunk:
    """New samples of one ``run_until`` call (dtypes of :mod:`navfuse.records`)."""

    truth: np.ndarray
    imu: np.ndarray
    baro: np.ndarray
    heading: np.ndarray
    airspeed: np.ndarray
    odometry: np.ndarray


class FlightSimulator:
    """Flies ``scenario`` step by step. Guidance takes position/velocity from ``navigation_source``."""

    def __init__(self, scenario, *, navigation_source: NavigationSource | None = None) -> None:
        self.scenario = scenario
        self.origin = scenario.origin.geo_origin()
        self.dt_s = 1.0 / scenario.sensors.imu.rate_hz
        self.duration_s = scenario.duration_s
        self._truth_nav = TruthNavigation() if navigation_source is None else None
        self.navigation_source = navigation_source or self._truth_nav
        route = scenario.route
        controller_cls = CONTROLLERS[scenario.airframe]
        self.controller = controller_cls(route.altitude_agl_m, route.speed_mps)
        self.guidance = WaypointGuidance(
            np.array(route.waypoints_ne_m),
            np.array(route.start_ne_m),
            loop=route.loop,
            lookahead_m=route.lookahead_m or controller_cls.default_lookahead_m,
            acceptance_radius_m=route.acceptance_radius_m or controller_cls.default_acceptance_radius_m,
            switch_on_pass=controller_cls.switch_on_pass,
        )
        self.sensors = SensorSuite(scenario.sensors, scenario.seed)
        self._control_every = max(1, round(controller_cls.control_period_s / self.dt_s))
        self._navigation_every = max(1, round(controller_cls.navigation_period_s / self.dt_s))
        self._origin_frame = OriginFrame(self.origin)
        #: navigation-source answers refused (non-finite or wrong shape); guidance kept the last good one
        self.navigation_bad_samples = 0
        self.fdm = self._start_fdm()
        self.step_index = 0
        self._getters = property_getters(self.fdm)
        self._raw_now = [g() for g in self._getters]
        self._t0_s = float(self._raw_now[0])
        # until the navigation source answers, guidance starts from the known initial state
        self._p_nav, self._v_nav = self._origin_frame.position_velocity(self._raw_now)
        self._initial_pending = True
        self._last_q: np.ndarray | None = None

    # ---------------------------------------------------------------- set-up
    def _start_fdm(self):
        sc = self.scenario
        fdm = load_fdm(sc.airframe, self.dt_s)
        start = np.array(sc.route.start_ne_m, dtype=float)
        first = np.array(sc.route.waypoints_ne_m[0], dtype=float)
        if sc.route.start_heading_deg is not None:
            heading = math.radians(sc.route.start_heading_deg)
        elif np.hypot(*(first - start)) > 1e-6:
            heading = math.atan2(first[1] - start[1], first[0] - start[0])
        else:
            heading = 0.0
        speed = sc.route.speed_mps if sc.airframe == "c172x" else 0.0
        set_initial_conditions(fdm, self.origin, tuple(start), sc.route.altitude_agl_m, speed, heading)
        jsbsim_seed, turbulence_seed = (int(s) % 2**31 for s in seed_sequence(sc.seed, "jsbsim").generate_state(2))
        set_atmosphere(fdm, sc.wind, jsbsim_seed, turbulence_seed)
        self.controller.start(fdm)  # run_ic() inside resets the winds from the initial conditions
        apply_steady_wind(fdm, sc.wind)
        return fdm

    # ---------------------------------------------------------------- stepping
    @property
    def t(self) -> float:
        """Current simulation time (s since the scenario start)."""
        return self.step_index * self.dt_s

    @property
    def done(self) -> bool:
        """True once no further whole IMU period fits in the scenario's duration."""
        return self.t + self.dt_s > self.duration_s + 1e-6 * self.dt_s

    def step(self) -> SimChunk:
        """Advance one IMU period."""
        return self.run_until(self.t + self.dt_s)

    def run_until(self, t_end_s: float) -> SimChunk:
        """Advance to ``min(t_end_s, duration)`` and return the samples produced on the way."""
        t_end_s = min(t_end_s, self.duration_s)
        n_steps = max(0, int(math.floor((t_end_s - self.t) / self.dt_s + 1e-6)))
        rows: list[list[float]] = []
        if self._initial_pending:
            rows.append(list(self._raw_now))
            self._initial_pending = False
        run, getters, every, append = self.fdm.run, self._getters, self._control_every, rows.append
        for _ in range(n_steps):  # the hot loop: keep it lean (see benchmarks/flight.py)
            if self.step_index % every == 0:
                self._control()
            run()
            self.step_index += 1
            self._raw_now = row = [g() for g in getters]
            append(row)
        raw = np.array(rows, dtype=float).reshape(-1, RAW_WIDTH)
        self._check_state(raw)
        return self._chunk_from_raw(raw)

    def _control(self) -> None:
        raw = self._raw_now
        h_agl_m = raw[16] * FT_M
        if self.step_index % self._navigation_every == 0:
            if self._truth_nav is not None:  # fast path: the truth needs no checks
                self._p_nav, self._v_nav = self._origin_frame.position_velocity(raw)
                self._truth_nav.update(self._p_nav, self._v_nav)
                self.guidance.update(self._p_nav)
            else:
                self._ask_navigation_source()
        self.controller.control(self.fdm, self._p_nav, self._v_nav, self.guidance, h_agl_m)

    def _ask_navigation_source(self) -> None:
        p_ned, v_ned = self.navigation_source.position_velocity(self.t)
        p_ned, v_ned = np.asarray(p_ned, dtype=float), np.asarray(v_ned, dtype=float)
        usable = p_ned.shape == (3,) and v_ned.shape == (3,)
        if usable and np.all(np.isfinite(p_ned)) and np.all(np.isfinite(v_ned)):
            self._p_nav, self._v_nav = p_ned, v_ned
            self.guidance.update(p_ned)
        else:  # a diverged or not-yet-initialised estimate: keep flying on the last good one, count it
            self.navigation_bad_samples += 1

    def _check_state(self, raw: np.ndarray) -> None:
        if not np.all(np.isfinite(raw)):
            raise FlightError(f"JSBSim state became non-finite before t={self.t:.3f} s")
        if len(raw) and np.min(raw[:, 16]) < 0.0:
            k = int(np.argmin(raw[:, 16]))
            raise FlightError(f"{self.scenario.airframe} hit the ground at t={raw[k, 0] - self._t0_s:.2f} s")

    def _chunk_from_raw(self, raw: np.ndarray) -> SimChunk:
        truth = self._origin_frame.truth_from_raw(raw, t_offset_s=self._t0_s)
        truth["t"] = np.round(truth["t"] / self.dt_s) * self.dt_s  # exact grid, no float drift
        make_quaternions_continuous(truth["q_nb"], self._last_q)
        if len(truth):
            self._last_q = truth["q_nb"][-1].copy()
        return SimChunk(truth=truth, **self.sensors.measure(truth))

    # ---------------------------------------------------------------- metadata
    def metadata(self) -> dict:
        """Scenario, seed, units, route progress and the drawn sensor constants (for evaluation only)."""
        import jsbsim

        prog = self.guidance.progress
        imu = self.sensors.models.get("imu")
        constants = {}
        if imu is not None:
            constants["imu"] = {
                "gyro_turn_on_bias_rad_s": imu.gyro.turn_on_bias,
                "accel_turn_on_bias_mps2": imu.accel.turn_on_bias,
                "gyro_transfer": imu.gyro.transfer,
                "accel_transfer": imu.accel.transfer,
                "bias_history_columns": ["t_s", "b_gx", "b_gy", "b_gz", "b_ax", "b_ay", "b_az"],
                "bias_history": imu.bias_history,
            }
        for name, attr in (("baro", "turn_on_bias_m"), ("heading", "bias_rad"), ("airspeed", "scale_error")):
            model = self.sensors.models.get(name)
            if model is not None:
                constants[name] = {attr: getattr(model, attr)}
        return {
            "scenario": self.scenario.as_dict(),
            "seed": self.scenario.seed,
            "airframe": self.scenario.airframe,
            "dt_s": self.dt_s,
            "jsbsim_version": jsbsim.__version__,
            "units": LOG_UNITS,
            "route": {
                "waypoints_reached": prog.reached_count,
                "target_index": prog.target_index,
                "reached_closest_approach_m": prog.reached_closest_m,
            },
            "sensor_constants_truth": constants,
            "navigation_bad_samples": self.navigation_bad_samples,
        }


def simulate(scenario, *, navigation_source: NavigationSource | None = None, progress: bool = False) -> FlightLog:
    """Fly the whole scenario; return truth and every sensor stream as a :class:`FlightLog`."""
    sim = FlightSimulator(scenario, navigation_source=navigation_source)
    chunks: list[SimChunk] = []
    block_s = 10.0
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=round(scenario.duration_s), unit="sim s", desc=f"flying {scenario.airframe}")
    while True:
        t_before = sim.t
        chunks.append(sim.run_until(sim.t + block_s))
        if bar is not None:
            bar.update(round(sim.t) - round(t_before))
        if sim.done:
            break
    if bar is not None:
        bar.close()
    streams = {name: np.concatenate([getattr(c, name) for c in chunks]) for name in ("truth", *STREAM_DTYPES)}
    return FlightLog(origin=sim.origin, metadata=sim.metadata(), **streams)
