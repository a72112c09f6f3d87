"""``navfuse demo``: the default GNSS-denied demo flight (the README's first command)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer


def demo(
    out: Path = typer.Option(Path("out/demo"), "--out", help="Output folder."),
    backend: str = typer.Option("eskf", "--backend", help="Estimator backend: eskf or gtsam."),
    seed: Optional[int] = typer.Option(None, "--seed", help="Override the scenario and fix-source seeds."),
) -> None:
    """Fly the default scenario (c172x loop over Helsinki, 10 min, 200 m AGL), deny GNSS at 60 s, fuse
    parametric CVGL-like fixes (1 Hz, σ 5 m, 10% outliers at 50–300 m, 0.3 s latency, two 60 s dropouts)
    with IMU, baro, heading and odometry; print fused vs IMU-only vs raw fixes and write
    flight.npz/json, report.json, trajectory.png, errors.png, nees.png into --out."""
    from navfuse.commands.fuse import run_and_report
    from navfuse.estimators.base import EstimatorConfig
    from navfuse.runner import StudyConfig

    if backend not in ("eskf", "gtsam"):
        typer.echo(f"error: --backend {backend!r}: expected eskf or gtsam", err=True)
        raise typer.Exit(code=2)
    cfg = StudyConfig(seed=seed, estimator=EstimatorConfig(backend=backend))
    run_and_report(cfg, out, title="navfuse demo")
