"""Waypoint guidance with a pluggable navigation source.

Lateral guidance is L1-style path following (Park, Deyst & How 2004; the law of
ArduPilot's and PX4's L1 controllers): the reference point lies on the current leg at
distance ``L1`` from the vehicle; the commanded course points at it. Commanding the
course to the L1 point with a fast course loop is the same law as the lateral
acceleration ``a = 2 V² sin η / L1``, expressed as a course instead of an acceleration.

Guidance never reads the truth itself: it asks a :class:`NavigationSource` for
position and velocity — the truth today (:class:`TruthNavigation`), the fused estimate
in closed loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class NavigationSource(Protocol):
    """Where guidance gets position and velocity from."""

    def position_velocity(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(``p_ned`` m, ``v_ned`` m/s) in the scenario's NED frame at time ``t`` (s)."""
        ...


class TruthNavigation:
    """Navigation source that returns the simulator's own truth (the default)."""

    def __init__(self) -> None:
        self.p_ned = np.zeros(3)
        self.v_ned = np.zeros(3)

    def update(self, p_ned, v_ned) -> None:
        self.p_ned = p_ned
        self.v_ned = v_ned

    def position_velocity(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        return np.asarray(self.p_ned, dtype=float), np.asarray(self.v_ned, dtype=float)


@dataclass
class RouteProgress:
    """Which leg is flown and which waypoints were reached.

    ``closest_approach_m[i]``: closest horizontal approach (m) to waypoint ``i`` on the
    current lap; ``reached_closest_m``: that distance for every waypoint reached so far.
    """

    leg_start_ne: np.ndarray
    target_index: int = 0
    reached_count: int = 0
    finished: bool = False
    closest_approach_m: list[float] = field(default_factory=list)
    reached_closest_m: list[float] = field(default_factory=list)  # closest approach of each reached waypoint, in order


class WaypointGuidance:
    """Follows ``waypoints_ne`` (``[k, 2]`` m) as straight legs, starting from ``start_ne``.

    ``acceptance_radius_m``: a waypoint is reached within this horizontal distance;
    ``switch_on_pass``: also switch when the vehicle passes the plane through the
    waypoint perpendicular to the leg (fixed-wing: a turn cannot always hit the point).
    """

    def __init__(
        self,
        waypoints_ne: np.ndarray,
        start_ne: np.ndarray,
        *,
        loop: bool,
        lookahead_m: float,
        acceptance_radius_m: float,
        switch_on_pass: bool,
    ) -> None:
        self.waypoints_ne = np.asarray(waypoints_ne, dtype=float).reshape(-1, 2)
        self.loop = loop
        self.lookahead_m = float(lookahead_m)
        self.acceptance_radius_m = float(acceptance_radius_m)
        self.switch_on_pass = switch_on_pass
        self._wp = [(float(n), float(e)) for n, e in self.waypoints_ne]  # scalar copies for the hot path
        self.progress = RouteProgress(leg_start_ne=np.asarray(start_ne, dtype=float).copy())
        self._leg_start = (float(start_ne[0]), float(start_ne[1]))
        self.progress.closest_approach_m = [math.inf] * len(self.waypoints_ne)

    @property
    def target_ne(self) -> np.ndarray:
        return self.waypoints_ne[self.progress.target_index]

    def update(self, p_ne) -> None:
        """Advance the route given the navigation position ``p_ne`` (north, east m)."""
        prog = self.progress
        if prog.finished:
            return
        i = prog.target_index
        pn, pe = float(p_ne[0]), float(p_ne[1])
        tn, te = self._wp[i]
        dist = math.hypot(tn - pn, te - pe)
        if dist < prog.closest_approach_m[i]:
            prog.closest_approach_m[i] = dist
        leg_n, leg_e = tn - self._leg_start[0], te - self._leg_start[1]
        passed = self.switch_on_pass and (pn - tn) * leg_n + (pe - te) * leg_e > 0.0
        if dist <= self.acceptance_radius_m or passed:
            self._advance()

    def _advance(self) -> None:
        prog = self.progress
        prog.reached_count += 1
        prog.reached_closest_m.append(prog.closest_approach_m[prog.target_index])
        prog.leg_start_ne = self.target_ne.copy()
        self._leg_start = self._wp[prog.target_index]
        nxt = prog.target_index + 1
        if nxt >= len(self.waypoints_ne):
            if not self.loop:
                prog.finished = True
                return
            nxt = 0
            prog.closest_approach_m[:] = [math.inf] * len(self.waypoints_ne)
        prog.target_index = nxt

    def l1_point(self, p_ne) -> tuple[float, float]:
        """The point (north, east m) on the current leg at distance ``L1`` ahead of ``p_ne`` (or the target)."""
        an, ae = self._leg_start
        bn, be = self._wp[self.progress.target_index]
        pn, pe = float(p_ne[0]), float(p_ne[1])
        length = math.hypot(bn - an, be - ae)
        if length < 1e-6 or math.hypot(bn - pn, be - pe) < self.lookahead_m:
            return bn, be
        un, ue = (bn - an) / length, (be - ae) / length
        along = (pn - an) * un + (pe - ae) * ue
        cross = un * (pe - ae) - ue * (pn - an)
        ahead = math.sqrt(max(self.lookahead_m**2 - cross**2, 0.0))
        s = min(along + ahead, length)
        return an + s * un, ae + s * ue

    def course_command(self, p_ne) -> float:
        """Commanded course over ground (rad, from north, clockwise) toward the L1 point."""
        ln, le = self.l1_point(p_ne)
        return math.atan2(le - float(p_ne[1]), ln - float(p_ne[0]))

    def distance_to_target(self, p_ne) -> float:
        tn, te = self._wp[self.progress.target_index]
        return math.hypot(tn - float(p_ne[0]), te - float(p_ne[1]))


def wrap_angle(angle_rad: float) -> float:
    """Wrap to (−π, π]."""
    a = math.fmod(angle_rad + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi
