"""JSBSim flight: airframes (c172x, F450) and their controllers, waypoint guidance, the simulator.

Public API::

    from sim.flight import simulate, FlightSimulator, NavigationSource
    log = simulate(load_scenario())                 # whole flight → navfuse.records.FlightLog
    sim = FlightSimulator(scenario, navigation_source=my_estimator)
    chunk = sim.run_until(1.0)                       # new truth + sensor samples up to t = 1 s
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
