"""The scenario's steady wind is the wind the aircraft flies in (JSBSim's run_ic() resets winds
set on the atmosphere before it; the simulator re-applies them — this test caught the reset)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares

from sim_flight.helpers import edited_scenario


def _flown_wind(log) -> tuple[np.ndarray, float]:
    """Horizontal wind that best explains truth ground velocity and true airspeed,
    ``|v_ned − w| = TAS`` (least squares over the flight), and the residual RMS (m/s)."""
    tr = log.truth[::20]
    v, tas = tr["v_ned"], tr["airspeed_mps"]

    def residual(w):
        return np.linalg.norm(v - np.array([w[0], w[1], 0.0]), axis=1) - tas

    fit = least_squares(residual, [0.0, 0.0])
    return fit.x, float(np.sqrt(np.mean(residual(fit.x) ** 2)))


@pytest.mark.parametrize("airframe, base, duration_s", [("c172x", None, 120.0), ("F450", "f450_square", 60.0)])
def test_steady_wind_is_flown(airframe, base, duration_s):
    from sim.flight import simulate
    from sim.scenario import DEFAULT_SCENARIO_PATH

    path = None if base is None else DEFAULT_SCENARIO_PATH.with_name(f"{base}.yaml")
    sc = edited_scenario(path, duration_s=duration_s, wind__north_mps=3.0, wind__east_mps=-4.0,
                         wind__turbulence__severity=0)
    wind, rms = _flown_wind(simulate(sc))
    assert np.allclose(wind, [3.0, -4.0], atol=0.15), (airframe, wind)
    assert rms < 0.2
