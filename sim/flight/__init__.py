"""JSBSim flight: airframes (c172x, F450) and their controllers, waypoint guidance, the simulator.

Open loop (guidance on the truth)::

    from sim.scenario import load_scenario
    from sim.flight import simulate
    log = simulate(load_scenario())          # navfuse.records.FlightLog: truth + every sensor stream

Closed loop (guidance on an estimate)::

    sim = FlightSimulator(scenario, navigation_source=estimator)   # has position_velocity(t)
    while not sim.done:
        chunk = sim.run_until(sim.t + 0.02)  # new truth/imu/baro/... samples (SimChunk)
        estimator.feed(chunk)                # fuse; guidance asks the estimator next time

The first chunk also holds the initial sample at t = 0. Guidance asks the navigation
source at 20 Hz (c172x) or 50 Hz (F450) for ``(p_ned, v_ned)`` in the scenario's NED
frame (m, m/s); non-finite answers are skipped (the last good one is kept) and counted
in ``FlightSimulator.navigation_bad_samples``. Chunking never changes the output (truth as
navigation source): any sequence of ``run_until`` calls gives the streams of ``simulate``, bit for bit.
"""

from sim.flight.guidance import NavigationSource, TruthNavigation, WaypointGuidance
from sim.flight.simulator import FlightError, FlightSimulator, SimChunk, simulate

__all__ = [
    "FlightError",
    "FlightSimulator",
    "NavigationSource",
    "SimChunk",
    "TruthNavigation",
    "WaypointGuidance",
    "simulate",
]
