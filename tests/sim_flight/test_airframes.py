"""Both airframes fly their routes: F450 cascade (altitude ±2 m, waypoints within 5 m), c172x loop."""

import numpy as np
import pytest

from sim.flight import FlightSimulator, simulate
from sim_flight.helpers import F450_SQUARE, edited_scenario


def _distance_to_route_m(p_ne: np.ndarray, waypoints: np.ndarray) -> np.ndarray:
    poly = np.vstack([waypoints, waypoints[:1]])
    dists = []
    for a, b in zip(poly[:-1], poly[1:]):
        ab = b - a
        s = np.clip(((p_ne - a) @ ab) / (ab @ ab), 0.0, 1.0)
        dists.append(np.linalg.norm(p_ne - (a + s[:, None] * ab), axis=1))
    return np.min(dists, axis=0)


@pytest.fixture(scope="module")
def f450_log():
    return simulate(edited_scenario(F450_SQUARE, duration_s=150.0))  # light turbulence, 2.2 m/s wind


def test_f450_holds_altitude_within_2m(f450_log):
    h = f450_log.truth["h_agl_m"]
    assert np.max(np.abs(h - 100.0)) < 2.0


def test_f450_reaches_every_waypoint_within_5m(f450_log):
    route = f450_log.metadata["route"]
    assert route["waypoints_reached"] >= 4  # the whole square at least once
    assert max(route["reached_closest_approach_m"]) < 5.0
    wp = np.array(f450_log.metadata["scenario"]["route"]["waypoints_ne_m"])
    closest = np.linalg.norm(f450_log.truth["p_ned"][:, None, :2] - wp[None], axis=2).min(axis=0)
    assert np.all(closest < 5.0)


def test_f450_cruises_at_the_commanded_10_to_15_mps(f450_log):
    tr = f450_log.truth
    speed = np.hypot(tr["v_ned"][:, 0], tr["v_ned"][:, 1])
    on_leg = _distance_to_route_m(tr["p_ned"][:, :2], np.array([[400, 0], [400, 400], [0, 400], [0, 0]])) < 5.0
    cruising = speed[on_leg & (speed > 5.0)]
    assert 11.0 < np.median(cruising) < 13.0  # commanded 12 m/s
    assert np.percentile(cruising, 95) < 15.0


def test_c172x_flies_the_default_loop():
    log = simulate(edited_scenario(duration_s=330.0))  # the first lap of the default loop
    tr = log.truth
    route = log.metadata["route"]
    assert route["waypoints_reached"] >= 5
    wp = np.array(log.metadata["scenario"]["route"]["waypoints_ne_m"])
    after_first_leg = tr["t"] > 60.0
    off_route = _distance_to_route_m(tr["p_ned"][after_first_leg, :2], wp)
    assert np.sqrt(np.mean(off_route**2)) < 40.0 and np.percentile(off_route, 95) < 100.0
    assert np.max(np.abs(tr["h_agl_m"] - 200.0)) < 40.0
    assert np.min(tr["airspeed_mps"]) > 26.0  # 50.5 kt: above the 48 kt clean stall


class _OffsetNavigation:
    """A navigation source reporting the latest truth shifted 50 m east (a biased estimate)."""

    def __init__(self):
        self.p_ned, self.v_ned = np.zeros(3), np.zeros(3)

    def feed(self, truth):
        self.p_ned = truth["p_ned"][-1] + np.array([0.0, 50.0, 0.0])
        self.v_ned = truth["v_ned"][-1]

    def position_velocity(self, t):
        return self.p_ned, self.v_ned


def test_guidance_follows_the_navigation_source_not_the_truth():
    sc = edited_scenario(F450_SQUARE, duration_s=40.0, wind__turbulence__severity=0)
    nav = _OffsetNavigation()
    sim = FlightSimulator(sc, navigation_source=nav)
    chunks = []
    while not sim.done:  # the closed-loop pattern: step, update the estimate, step again
        chunks.append(sim.run_until(sim.t + 0.02).truth)
        nav.feed(chunks[-1])
    truth = np.concatenate(chunks)
    # The first leg runs north along east = 0; believing it is 50 m east, the vehicle flies east = −50.
    east_on_leg = truth["p_ned"][truth["t"] > 25.0, 1]
    np.testing.assert_allclose(east_on_leg, -50.0, atol=2.0)


class _SometimesNanNavigation(_OffsetNavigation):
    """Every third answer is NaN (a filter that has not converged)."""

    def __init__(self):
        super().__init__()
        self.calls = 0

    def position_velocity(self, t):
        self.calls += 1
        if self.calls % 3 == 0:
            return np.full(3, np.nan), np.full(3, np.nan)
        return self.p_ned - np.array([0.0, 50.0, 0.0]), self.v_ned


def test_non_finite_navigation_answers_are_counted_and_skipped():
    sc = edited_scenario(F450_SQUARE, duration_s=10.0, wind__turbulence__severity=0)
    nav = _SometimesNanNavigation()
    sim = FlightSimulator(sc, navigation_source=nav)
    chunks = []
    while not sim.done:
        chunks.append(sim.run_until(sim.t + 0.02).truth)
        nav.feed(chunks[-1])
    truth = np.concatenate(chunks)
    assert sim.navigation_bad_samples == nav.calls // 3 and sim.navigation_bad_samples > 100
    assert np.max(np.abs(truth["h_agl_m"] - 100.0)) < 2.0 and truth["p_ned"][-1, 0] > 80.0  # still flying the leg
