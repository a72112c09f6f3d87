"""``navfuse demo``: the closed-loop GNSS-denied demo flight (the README's first command).

The default c172x loop over the procedural city at 200 m AGL, GNSS lost after 60 s, ESKF,
guidance by the fused estimate. Fix sources on the same seed: CVGL (when this build has
:mod:`navfuse.fixsources.cvgl` and its shipped model) and the parametric source; the table
sets each beside IMU-only dead reckoning. ``--parametric`` runs the former open-loop
parametric study instead (fly first, fuse afterwards).
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer


#: The demo's flight, s: 60 s with GNSS, then 60 s on CVGL fixes (the scenario's 600 s with --duration 600).
#: The CVGL gallery and its map cover the route flown while denied and are cached on disk
#: (``~/.cache/navfuse/cvgl``, keyed by the world, the corridor and the model's hash).
DEMO_DURATION_S = 120.0


def cvgl_available() -> tuple[bool, str]:
    """Whether the CVGL source and the shipped model are in this build, and why not."""
    import importlib.util

    if importlib.util.find_spec("navfuse.fixsources.cvgl") is None:
        return False, "this build has no navfuse.fixsources.cvgl"
    if importlib.util.find_spec("mgs2net.shipped") is None:
        return False, "this build has no shipped CVGL model (mgs2net.shipped)"
    from mgs2net.shipped import SHIPPED_CHECKPOINT

    if not SHIPPED_CHECKPOINT.is_file():
        return False, f"the shipped CVGL model {SHIPPED_CHECKPOINT} is not in this build"
    return True, str(SHIPPED_CHECKPOINT)


def demo(
    out: Path = typer.Option(Path("out/demo"), "--out", help="Output folder (one run folder per fix source)."),
    backend: str = typer.Option("eskf", "--backend", help="Estimator backend: eskf or gtsam."),
    seed: Optional[int] = typer.Option(None, "--seed", help="Override the scenario and fix-source seeds."),
    parametric: bool = typer.Option(False, "--parametric", help="The open-loop parametric study demo instead."),
    cores: Optional[int] = typer.Option(None, "--cores", min=1, help="Cores the flight may use (default: all). On 2 or more "
                                        "the CVGL fix runs in a worker process beside the loop, one thread each; on 1, "
                                        "in a thread of the loop's process."),
    duration: Optional[float] = typer.Option(None, "--duration", help="Fly this many seconds (default 120: 60 s with GNSS, 60 s denied)."),
) -> None:
    """Fly the default scenario in the closed loop with GNSS lost at 60 s and print horizontal RMSE and max of
    the fused estimate per fix source (CVGL when available, parametric) beside IMU-only; write each run's folder
    and report.html under --out."""
    if backend not in ("eskf", "gtsam"):
        typer.echo(f"error: --backend {backend!r}: expected eskf or gtsam", err=True)
        raise typer.Exit(code=2)
    if parametric:
        from navfuse.commands.fuse import run_and_report
        from navfuse.estimators.base import EstimatorConfig
        from navfuse.runner import StudyConfig

        run_and_report(StudyConfig(seed=seed, estimator=EstimatorConfig(backend=backend)), out, title="navfuse demo")
        return
    run_closed_loop_demo(out, backend, seed, duration, cores)


def run_closed_loop_demo(out: Path, backend: str, seed: int | None, duration: float | None, cores: int | None = 1) -> dict:
    """The closed-loop demo; returns {source: metrics}."""
    from rich.console import Console
    from rich.table import Table

    from navfuse.closed_loop import run_config_from_dict, run_study_file

    console = Console()
    sources = ["parametric"]
    ok, why = cvgl_available()
    if ok:
        sources.insert(0, "cvgl")
    else:
        console.print(f"CVGL fixes: not run ({why}); the parametric source stands in")
    study = {"estimator": {"backend": backend}, "world": {"source": "procedural"}}
    if seed is not None:
        study["seed"] = seed
    study["duration_s"] = DEMO_DURATION_S if duration is None else duration
    results = {}
    for kind in sources:
        cfg = run_config_from_dict({**study, "fix_source": {"kind": kind}})
        results[kind] = run_study_file(cfg, out / kind, progress=True, cores=cores)
        if results[kind].status == "interrupted":
            break
    table = Table(title=f"navfuse demo — closed loop, {backend}, GNSS lost at 60 s (errors while denied)")
    for col in ("estimate", "horizontal RMSE (m)", "horizontal max (m)", "fix availability", "cross-track RMSE (m)"):
        table.add_column(col, justify="left" if col == "estimate" else "right")
    for kind, r in results.items():
        m = r.metrics
        table.add_row(f"fused, {kind} fixes", f"{m['fused']['horizontal_rmse_m']:.2f}", f"{m['fused']['horizontal_max_m']:.2f}",
                      f"{m['fixes']['fix_availability']:.2f}", f"{m['cross_track']['rmse_m']:.1f}")
    first = next(iter(results.values()))
    d = first.metrics["imu_only"]
    table.add_row("IMU-only", f"{d['horizontal_rmse_m']:.1f}", f"{d['horizontal_max_m']:.1f}", "—", "—")
    console.print(table)
    for kind, r in results.items():
        t = r.metrics["timing"]
        console.print(f"{kind}: {r.metrics['t_reached_s']:.0f} sim s in {t['wall_s']:.0f} s (real-time factor "
                      f"{t['realtime_factor']:.1f}); report {r.paths.get('report_html', r.out_dir)}")
    return {k: r.metrics for k, r in results.items()}
