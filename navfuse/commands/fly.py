"""``navfuse fly``: fly a scenario in JSBSim, write the flight log and a plot."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Optional

import typer


def fly(
    scenario: Optional[Path] = typer.Argument(None, help="Scenario YAML (default: the shipped Helsinki c172x loop)."),
    out: Path = typer.Option(..., "--out", help="Output folder for flight.npz, flight.json and flight.png."),
    seed: Optional[int] = typer.Option(None, "--seed", help="Override the scenario's seed."),
) -> None:
    """Fly SCENARIO (JSBSim + sensors) and write DIR/flight.npz, flight.json and flight.png."""
    import numpy as np

    from sim.flight import simulate
    from sim.flight.plot import plot_flight
    from sim.scenario import ScenarioError, load_scenario

    try:
        sc = load_scenario(scenario)
        if seed is not None:
            sc = sc.with_seed(seed)
    except ScenarioError as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(code=2) from err

    start = time.perf_counter()
    log = simulate(sc, progress=True)
    wall_s = time.perf_counter() - start

    npz = log.save(out / "flight.npz")
    fig = plot_flight(log)
    fig.savefig(out / "flight.png", dpi=110)

    p = log.truth["p_ned"]
    distance_m = float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)))
    streams = ("truth", "imu", "baro", "heading", "airspeed", "odometry")
    counts = ", ".join(f"{name} {len(getattr(log, name))}" for name in streams)
    typer.echo(
        f"Flew {sc.name} ({sc.airframe}, seed {sc.seed}) for {sc.duration_s:.0f} s: {distance_m / 1000:.2f} km flown, "
        f"{log.metadata['route']['waypoints_reached']} waypoints reached, AGL {log.truth['h_agl_m'].min():.0f}–"
        f"{log.truth['h_agl_m'].max():.0f} m. Samples: {counts}. Wall time {wall_s:.1f} s "
        f"({sc.duration_s / wall_s:.0f}× real time). Wrote {npz}, {npz.with_suffix('.json')}, {out / 'flight.png'}."
    )
