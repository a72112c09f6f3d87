"""Flight simulator speed: full simulator (JSBSim + guidance/control + truth + all sensors at 200 Hz)
against a bare JSBSim ``run()`` loop on the same airframe and scenario, measured in the same run.

    python benchmarks/flight.py [--duration 120] [--repeats 3] [--out results.json]

Prints JSON: per airframe ``realtime_factor`` (simulated s per wall s, whole simulator, 10-s blocks),
``realtime_factor_in_20ms_chunks`` (the same flown in 20 ms ``run_until`` calls, as a closed loop does),
``jsbsim_only_realtime_factor`` (same initial state, same dt, same atmosphere, only
``fdm.run()``), and their ratio. Repeats alternate the two and keep the best of each
(the machine is shared; the best is the least disturbed). Seed: the scenario's.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

from sim.flight import FlightSimulator, simulate
from sim.scenario import DEFAULT_SCENARIO_PATH, load_scenario, scenario_from_dict

SCENARIOS = {"c172x": DEFAULT_SCENARIO_PATH, "F450": DEFAULT_SCENARIO_PATH.with_name("f450_square.yaml")}


def _scenario(path: Path, duration_s: float):
    data = load_scenario(path).as_dict()
    data["duration_s"] = duration_s
    return scenario_from_dict(data)


def time_full(scenario) -> float:
    start = time.perf_counter()
    simulate(scenario)
    return time.perf_counter() - start


def time_stepped(scenario, chunk_s: float) -> float:
    """Wall time to fly the scenario in ``run_until`` chunks of ``chunk_s`` (a closed-loop runner's pattern)."""
    sim = FlightSimulator(scenario)
    start = time.perf_counter()
    while not sim.done:
        sim.run_until(sim.t + chunk_s)
    return time.perf_counter() - start


def time_jsbsim_only(scenario) -> float:
    sim = FlightSimulator(scenario)  # trimmed / hovering start, wind and turbulence set, controls at trim
    n_steps = round(scenario.duration_s / sim.dt_s)
    run = sim.fdm.run
    start = time.perf_counter()
    for _ in range(n_steps):
        run()
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=120.0, help="simulated seconds per measurement")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()

    results = {}
    for airframe, path in SCENARIOS.items():
        sc = _scenario(path, args.duration)
        full, bare, stepped = [], [], []
        for _ in range(args.repeats):
            bare.append(time_jsbsim_only(sc))
            full.append(time_full(sc))
            stepped.append(time_stepped(sc, 0.02))
        rtf_full, rtf_bare = args.duration / min(full), args.duration / min(bare)
        results[airframe] = {
            "scenario": str(path.name),
            "seed": sc.seed,
            "imu_rate_hz": sc.sensors.imu.rate_hz,
            "simulated_s": args.duration,
            "realtime_factor": round(rtf_full, 1),
            "jsbsim_only_realtime_factor": round(rtf_bare, 1),
            "fraction_of_jsbsim_speed": round(rtf_full / rtf_bare, 3),
            "realtime_factor_in_20ms_chunks": round(args.duration / min(stepped), 1),
            "wall_s_full": [round(x, 3) for x in full],
            "wall_s_jsbsim_only": [round(x, 3) for x in bare],
        }
    report = {
        "benchmark": "flight",
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
        "note": "2-core CPU shared with other work; best of repeats",
        "target_fraction": 0.4,
        "airframes": results,
    }
    text = json.dumps(report, indent=2)
    print(text)
    if args.out is not None:
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
