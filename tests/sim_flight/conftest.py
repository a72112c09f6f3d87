"""Session fixtures for the flight and sensor tests (short flights shared by several tests)."""

import pytest

from sim_flight.helpers import edited_scenario


@pytest.fixture(scope="session")
def calm_ideal_c172x_80s():
    """The default c172x loop, 80 s, ideal IMU, no wind or turbulence (truth and IMU are equal)."""
    from sim.flight import simulate

    sc = edited_scenario(
        duration_s=80.0,
        sensors__imu__grade="ideal",
        wind__north_mps=0.0,
        wind__east_mps=0.0,
        wind__turbulence__severity=0,
    )
    return simulate(sc)


@pytest.fixture(scope="session")
def turbulent_ideal_c172x_80s():
    """The default c172x loop (light wind and turbulence), 80 s, ideal IMU."""
    from sim.flight import simulate

    return simulate(edited_scenario(duration_s=80.0, sensors__imu__grade="ideal"))
