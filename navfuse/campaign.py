"""Campaigns: many closed-loop runs over seeds and parameters on a Dask cluster.

A campaign spec (YAML) names a base study (a study file path or an inline mapping, see
:class:`navfuse.closed_loop.RunConfig`), the seeds, and how parameters vary — each
parameter a dotted path into the study mapping (``estimator.backend``,
``fix_source.parametric.rate_hz``, ``scenario.route.altitude_agl_m``,
``scenario.sensors.imu.grade``, ``closed_loop`` …):

* ``grid``: every combination of the listed values;
* ``sweep``: one parameter at a time, the others at the base study's values (the base point once);
* ``random``: ``samples`` draws (``uniform: [lo, hi]``, ``loguniform: [lo, hi]``, ``choice: [...]``) from
  ``numpy.random.default_rng(seed)``.

Each point runs once per seed. A run's folder is ``runs/<id>`` with ``id`` a hash of its
parameters and seed, so a rerun of the same spec finds its finished runs (``metrics.json``
with ``"status"`` ``"complete"`` or ``"flight_error"``) and does not repeat them; interrupted
runs and runs that raised run again. Runs go to ``dask.distributed`` — a ``LocalCluster`` of one single-threaded worker
per core by default, or an existing scheduler (``tcp://HOST:8786``); each run limits its
threads to one (:func:`navfuse.closed_loop.configure_threads`). The table of all runs is
``table.csv`` and ``table.parquet`` (the same rows), ``summary.json`` holds
mean/worst per parameter point and the failure rate, and three plots show the error
distributions, drift against distance flown, and the failure rate.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import logging
import math
import shutil
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

log = logging.getLogger(__name__)


class RandomParameter(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    uniform: tuple[float, float] | None = None
    loguniform: tuple[float, float] | None = None
    choice: list[Any] | None = None

    @model_validator(mode="after")
    def _one(self) -> "RandomParameter":
        given = [k for k in ("uniform", "loguniform", "choice") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(f"give exactly one of uniform, loguniform, choice (got {given or 'none'})")
        if self.loguniform is not None and not 0 < self.loguniform[0] <= self.loguniform[1]:
            raise ValueError(f"loguniform {self.loguniform}: need 0 < low ≤ high")
        if self.uniform is not None and not self.uniform[0] <= self.uniform[1]:
            raise ValueError(f"uniform {self.uniform}: need low ≤ high")
        if self.choice is not None and not self.choice:
            raise ValueError("choice: needs at least one value")
        return self

    def draw(self, rng: np.random.Generator):
        if self.uniform is not None:
            return float(rng.uniform(*self.uniform))
        if self.loguniform is not None:
            lo, hi = np.log(self.loguniform)
            return float(np.exp(rng.uniform(lo, hi)))
        return self.choice[int(rng.integers(len(self.choice)))]


class RandomSpec(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    samples: int = Field(ge=1, le=100_000)
    seed: int = Field(0, ge=0)
    parameters: dict[str, RandomParameter]


class CampaignSpec(BaseModel):
    """A campaign (see the module doc). ``overrides`` apply to every run (e.g. ``duration_s``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = "campaign"
    study: str | dict[str, Any] | None = None
    seeds: list[int] = Field(default_factory=lambda: [1], min_length=1)
    grid: dict[str, list[Any]] = Field(default_factory=dict)
    sweep: dict[str, list[Any]] = Field(default_factory=dict)
    random: RandomSpec | None = None
    overrides: dict[str, Any] = Field(default_factory=dict)
    #: Write each run's plots and HTML page (slower; the metrics and logs are always kept).
    run_reports: bool = False
    #: A run fails when its fused horizontal max while denied exceeds this, m (or it raised).
    failure_threshold_m: float = Field(50.0, gt=0)

    @model_validator(mode="after")
    def _one_design(self) -> "CampaignSpec":
        used = [k for k in ("grid", "sweep") if getattr(self, k)] + (["random"] if self.random else [])
        if len(used) > 1:
            raise ValueError(f"give one of grid, sweep, random (got {', '.join(used)})")
        for key, values in {**self.grid, **self.sweep}.items():
            if not values:
                raise ValueError(f"{key}: needs at least one value")
        return self


class CampaignError(ValueError):
    """A campaign spec that does not validate (the message names the file and field)."""


def load_campaign_spec(path: str | Path) -> tuple[CampaignSpec, Path]:
    """The spec and the folder its relative paths start from."""
    import yaml

    path = Path(path)
    if not path.exists():
        raise CampaignError(f"campaign spec {path} does not exist")
    data = yaml.safe_load(path.read_text()) or {}
    try:
        return CampaignSpec.model_validate(data), path.parent.resolve()
    except ValidationError as err:
        from navfuse.closed_loop import _describe

        raise CampaignError(f"invalid campaign spec {path}: {_describe(err)}") from err


# ------------------------------------------------------------------------------------------
# The runs a spec asks for
# ------------------------------------------------------------------------------------------


def set_dotted(data: dict[str, Any], key: str, value: Any) -> dict[str, Any]:
    """A copy of ``data`` with ``a.b.c`` set to ``value`` (intermediate mappings created)."""
    out = dict(data)
    head, _, rest = key.partition(".")
    if not rest:
        out[head] = value
        return out
    inner = out.get(head)
    out[head] = set_dotted(inner if isinstance(inner, dict) else {}, rest, value)
    return out


def base_study(spec: CampaignSpec, base: Path) -> dict[str, Any]:
    """The base study mapping with its scenario inlined (so ``scenario.*`` parameters apply) and
    every path absolute (runs execute on workers in other folders)."""
    import yaml

    from navfuse.closed_loop import _resolve_paths

    if isinstance(spec.study, str):
        study_path = (base / spec.study).resolve()
        if not study_path.exists():
            raise CampaignError(f"campaign study: {study_path} does not exist")
        data = yaml.safe_load(study_path.read_text()) or {}
        study_base = study_path.parent
    else:
        data, study_base = dict(spec.study or {}), base
    data = _resolve_paths(data, study_base)
    scenario = data.get("scenario")
    if not isinstance(scenario, dict):
        from sim.scenario import DEFAULT_SCENARIO_PATH

        data["scenario"] = yaml.safe_load(Path(scenario or DEFAULT_SCENARIO_PATH).read_text())
    for key, value in spec.overrides.items():
        data = set_dotted(data, key, value)
    return data


def design_points(spec: CampaignSpec) -> list[dict[str, Any]]:
    """The parameter points (dotted key → value), before seeds."""
    if spec.grid:
        keys = list(spec.grid)
        return [dict(zip(keys, combo)) for combo in itertools.product(*(spec.grid[k] for k in keys))]
    if spec.sweep:
        points: list[dict[str, Any]] = [{}]
        for key, values in spec.sweep.items():
            points += [{key: v} for v in values]
        return points
    if spec.random is not None:
        rng = np.random.default_rng(spec.random.seed)
        return [{k: p.draw(rng) for k, p in spec.random.parameters.items()} for _ in range(spec.random.samples)]
    return [{}]


def run_id(params: dict[str, Any], seed: int) -> str:
    text = json.dumps({"params": params, "seed": seed}, sort_keys=True, default=str)
    return hashlib.sha1(text.encode()).hexdigest()[:12]


def planned_runs(spec: CampaignSpec, base: Path) -> list[dict[str, Any]]:
    """Every run: ``{"id", "seed", "params", "study"}`` with the study mapping validated."""
    from navfuse.closed_loop import RunConfigError, run_config_from_dict

    study = base_study(spec, base)
    runs, seen = [], set()
    for params in design_points(spec):
        for seed in spec.seeds:
            rid = run_id(params, seed)
            if rid in seen:
                continue
            seen.add(rid)
            data = study
            for key, value in params.items():
                data = set_dotted(data, key, value)
            data = set_dotted(data, "seed", seed)
            try:
                config = run_config_from_dict(data, source=f"campaign run {params} seed {seed}", base=base)
            except RunConfigError as err:
                raise CampaignError(str(err)) from err
            runs.append({"id": rid, "seed": seed, "params": params, "study": data,
                         "config": json.loads(json.dumps(config.model_dump(mode="json"), default=str))})
    return runs


# ------------------------------------------------------------------------------------------
# Executing
# ------------------------------------------------------------------------------------------

#: The columns of the table taken from a run's metrics (section, key) → column.
METRIC_COLUMNS = {
    "fused_horizontal_rmse_m": ("fused", "horizontal_rmse_m"),
    "fused_horizontal_max_m": ("fused", "horizontal_max_m"),
    "fused_final_horizontal_m": ("fused", "final_horizontal_m"),
    "imu_only_horizontal_rmse_m": ("imu_only", "horizontal_rmse_m"),
    "imu_only_horizontal_max_m": ("imu_only", "horizontal_max_m"),
    "distance_flown_m": ("fused", "distance_flown_m"),
    "cross_track_rmse_m": ("cross_track", "rmse_m"),
    "nees_in_band_fraction": ("consistency", "nees_in_band_fraction"),
    "fix_availability": ("fixes", "fix_availability"),
    "realtime_factor": ("timing", "realtime_factor"),
    "loop_realtime_factor": ("timing", "loop_realtime_factor"),
    "loop_cpu_per_sim_s": ("timing", "loop_cpu_per_sim_s"),
    "wall_s": ("timing", "wall_s"),
    "peak_rss_mb": ("timing", "peak_rss_mb"),
}


def _row(run: dict[str, Any], metrics: dict[str, Any] | None, status: str, error: str = "", reused: bool = False) -> dict:
    row: dict[str, Any] = {"id": run["id"], "seed": run["seed"], **{k: _scalar(v) for k, v in run["params"].items()},
                           "status": status, "error": error, "reused": reused}
    for col, (section, key) in METRIC_COLUMNS.items():
        row[col] = (metrics or {}).get(section, {}).get(key, float("nan"))
    return row


def _scalar(v: Any) -> Any:
    return v if isinstance(v, (int, float, str, bool)) or v is None else json.dumps(v)


def finished_metrics(run_dir: Path) -> dict[str, Any] | None:
    """The metrics of a finished run folder, or None (absent, interrupted, unreadable)."""
    try:
        metrics = json.loads((run_dir / "metrics.json").read_text())
    except (OSError, json.JSONDecodeError):
        return None
    # a flight that left the envelope is finished too: the same seed would leave it again
    return metrics if metrics.get("status") in ("complete", "flight_error") else None


def _same_study(run_dir: Path, config: dict[str, Any]) -> bool:
    """Whether a run folder's ``config.json`` holds the validated study ``config`` (a run's id names
    only its parameters and seed; the study around them — overrides, the base study — may change)."""
    try:
        stored = json.loads((run_dir / "config.json").read_text())["study"]
    except (OSError, json.JSONDecodeError, KeyError):
        return False
    return json.loads(json.dumps(stored, default=str)) == config


def execute_run(study: dict[str, Any], run_dir: str, report: bool) -> dict[str, Any]:
    """One run on a worker (one thread): fly it into ``run_dir``; returns its metrics."""
    from navfuse.closed_loop import run_config_from_dict, run_study_file

    config = run_config_from_dict(study, source=f"campaign run {Path(run_dir).name}")
    shutil.rmtree(run_dir, ignore_errors=True)  # an unfinished earlier attempt
    return run_study_file(config, run_dir, cores=1, report=report).metrics


def _client(scheduler: str | None, workers: int | None):
    from dask.distributed import Client, LocalCluster

    if scheduler:
        return Client(scheduler, timeout="30s"), None
    import os

    n = workers or len(os.sched_getaffinity(0))
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None)
    return Client(cluster), cluster


def on_cluster(fn: Callable, tasks: list[tuple], *, scheduler: str | None = None, workers: int | None = None):
    """Run ``fn(*task)`` for every task on Dask; yields ``(index, result, error)`` as tasks finish.

    A ``LocalCluster`` of ``workers`` single-threaded worker processes (default: one per core), or
    the scheduler at ``scheduler``. When the caller stops iterating (a KeyboardInterrupt, an
    exception), the tasks not yet started are cancelled and the cluster is closed; a task already
    running on a worker thread is not killed: closing the worker waits for it to return.
    """
    from dask.distributed import as_completed

    if not tasks:
        return
    client, cluster = _client(scheduler, workers)
    futures = []
    try:
        index = {}
        for i, task in enumerate(tasks):
            fut = client.submit(fn, *task, key=f"navfuse-{getattr(fn, '__name__', 'task')}-{i}-{time.time_ns()}", pure=False)
            index[fut.key] = i
            futures.append(fut)
        for fut in as_completed(futures):
            try:
                yield index[fut.key], fut.result(), None
            except Exception as err:  # noqa: BLE001 - a task that raised is reported, the others go on
                yield index[fut.key], None, err
    finally:
        pending = [f for f in futures if not f.done()]
        if pending:
            client.cancel(pending)
        client.close()
        if cluster is not None:
            _close_local_cluster(cluster)


def _close_local_cluster(cluster) -> None:
    """Close a LocalCluster whose results are all in. Its nannies give each worker process a few
    seconds to exit; on a loaded machine (a niced campaign beside other jobs) one can take longer,
    and the close raises ``TimeoutError`` — after every run finished into its folder. That must not
    lose the campaign's table: warn instead (the nanny still ends its worker process)."""
    try:
        cluster.close()
    except TimeoutError as err:
        log.warning("the local Dask cluster did not close in time (%s); every run had finished", err or "TimeoutError")


def run_campaign(spec: CampaignSpec, out_dir: str | Path, *, base: Path | None = None, scheduler: str | None = None,
                 workers: int | None = None, on_result: Callable[[dict], None] | None = None) -> dict[str, Any]:
    """Run (or resume) ``spec`` into ``out_dir``; returns ``{"rows", "summary", "paths", "executed", "reused"}``.

    ``on_result(row)`` is called as each run finishes (a progress line, or a test's hook).
    A KeyboardInterrupt cancels the runs not yet started and still writes the table of those that
    finished; runs already flying finish into their folders while the workers close, and a resume
    reuses them.
    """
    out = Path(out_dir)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    base = base or Path.cwd()
    runs = planned_runs(spec, base)
    (out / "spec.json").write_text(json.dumps({"spec": spec.model_dump(mode="json"), "runs": [
        {k: r[k] for k in ("id", "seed", "params")} for r in runs]}, indent=2, default=str))
    rows: dict[str, dict] = {}
    todo = []
    for r in runs:
        done = finished_metrics(out / "runs" / r["id"])
        if done is not None and not _same_study(out / "runs" / r["id"], r["config"]):
            done = None  # the folder holds this point and seed of another study (other overrides): fly it again
        if done is not None:
            rows[r["id"]] = _row(r, done, _status(done, spec), reused=True)
        else:
            todo.append(r)
    executed = 0
    wall0 = time.perf_counter()
    tasks = [(r["study"], str((out / "runs" / r["id"]).resolve()), spec.run_reports) for r in todo]
    try:
        for i, metrics, err in on_cluster(execute_run, tasks, scheduler=scheduler, workers=workers):
            r = todo[i]
            if err is None:
                row = _row(r, metrics, _status(metrics, spec))
            else:  # a run that raised is a failed row, the campaign goes on
                row = _row(r, None, "failed", error=f"{type(err).__name__}: {err}")
            rows[r["id"]] = row
            executed += 1
            if on_result is not None:
                on_result(row)
    except KeyboardInterrupt:
        _write_outputs(out, spec, runs, rows)
        raise
    summary, paths = _write_outputs(out, spec, runs, rows)
    return {"rows": [rows[r["id"]] for r in runs if r["id"] in rows], "summary": summary, "paths": paths,
            "executed": executed, "reused": len(runs) - len(todo), "wall_s": time.perf_counter() - wall0}


def _status(metrics: dict[str, Any], spec: CampaignSpec) -> str:
    worst = metrics.get("fused", {}).get("horizontal_max_m", float("nan"))
    ok = metrics.get("status") == "complete" and math.isfinite(worst) and worst <= spec.failure_threshold_m
    return "complete" if ok else "failed"


# ------------------------------------------------------------------------------------------
# Aggregation
# ------------------------------------------------------------------------------------------


def _write_outputs(out: Path, spec: CampaignSpec, runs, rows: dict[str, dict]):
    import pandas as pd

    ordered = [rows[r["id"]] for r in runs if r["id"] in rows]
    df = pd.DataFrame(ordered)
    paths: dict[str, Path] = {"table_csv": out / "table.csv"}
    df.to_csv(paths["table_csv"], index=False)
    paths["table_parquet"] = out / "table.parquet"
    df.to_parquet(paths["table_parquet"], index=False, engine="pyarrow")
    params = sorted({k for r in runs for k in r["params"]})
    summary = summarize(ordered, params, len(runs))
    paths["summary"] = out / "summary.json"
    paths["summary"].write_text(json.dumps(summary, indent=2, default=str))
    if ordered:
        paths.update(plot_campaign(ordered, params, out, spec))
    return summary, paths


def _point_label(row: dict[str, Any], params: list[str]) -> str:
    return ", ".join(f"{k.rsplit('.', 1)[-1]}={row.get(k)}" for k in params) or "base"


def summarize(rows: list[dict], params: list[str], planned: int) -> dict[str, Any]:
    """Per parameter point: runs, mean and worst of the fused/IMU-only RMSE and max, failure rate."""
    groups: dict[str, list[dict]] = {}
    for row in rows:
        groups.setdefault(_point_label(row, params), []).append(row)
    points = {}
    for label, rs in groups.items():
        def col(name):
            return np.array([r[name] for r in rs if r["status"] != "failed" or math.isfinite(r[name])], float)

        rm, mx, dr = col("fused_horizontal_rmse_m"), col("fused_horizontal_max_m"), col("imu_only_horizontal_rmse_m")
        points[label] = {
            "runs": len(rs), "seeds": sorted(r["seed"] for r in rs),
            "fused_horizontal_rmse_m_mean": float(np.nanmean(rm)) if len(rm) else float("nan"),
            "fused_horizontal_rmse_m_worst": float(np.nanmax(rm)) if len(rm) else float("nan"),
            "fused_horizontal_max_m_worst": float(np.nanmax(mx)) if len(mx) else float("nan"),
            "imu_only_horizontal_rmse_m_mean": float(np.nanmean(dr)) if len(dr) else float("nan"),
            "failure_rate": sum(r["status"] == "failed" for r in rs) / len(rs),
        }
    return {"planned_runs": planned, "finished_runs": len(rows), "points": points}


def plot_campaign(rows: list[dict], params: list[str], out: Path, spec: CampaignSpec) -> dict[str, Path]:
    """``errors.png`` (fused RMSE per point, each seed a dot, IMU-only beside), ``drift_vs_distance.png``,
    ``failure_rate.png``."""
    from matplotlib.figure import Figure

    labels = list(dict.fromkeys(_point_label(r, params) for r in rows))
    paths = {}
    fig = Figure(figsize=(max(6.0, 1.1 * len(labels) + 2), 4.5))
    ax = fig.subplots()
    for i, label in enumerate(labels):
        rs = [r for r in rows if _point_label(r, params) == label]
        y = np.array([r["fused_horizontal_rmse_m"] for r in rs], float)
        d = np.array([r["imu_only_horizontal_rmse_m"] for r in rs], float)
        ax.scatter(np.full(len(y), i - 0.12), y, c="tab:blue", s=18, label="fused" if i == 0 else None)
        ax.scatter(np.full(len(d), i + 0.12), d, c="tab:gray", marker="s", s=14, label="IMU-only" if i == 0 else None)
    ax.set_yscale("log")
    ax.set_xticks(range(len(labels)))
    ax.set_xticklabels(labels, rotation=30, ha="right", fontsize=7)
    ax.set_ylabel("horizontal RMSE while denied (m)")
    ax.set_title(f"{spec.name}: error distribution per point ({len(rows)} runs)", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    paths["errors_png"] = out / "errors.png"
    fig.savefig(paths["errors_png"], dpi=110)

    fig = Figure(figsize=(7, 4.5))
    ax = fig.subplots()
    for label in labels:
        rs = [r for r in rows if _point_label(r, params) == label]
        ax.scatter([r["distance_flown_m"] / 1000 for r in rs], [r["fused_final_horizontal_m"] for r in rs], s=18, label=label)
    ax.set_xlabel("distance flown while denied (km)")
    ax.set_ylabel("final horizontal error (m)")
    ax.set_title("Drift against distance flown", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6)
    fig.tight_layout()
    paths["drift_png"] = out / "drift_vs_distance.png"
    fig.savefig(paths["drift_png"], dpi=110)

    fig = Figure(figsize=(max(6.0, 1.1 * len(labels) + 2), 3.8))
    ax = fig.subplots()
    rates = [np.mean([r["status"] == "failed" for r in rows if _point_label(r, params) == lb]) for lb in labels]
    ax.bar(range(len(labels)), rates, color="tab:red")
    ax.set_xticks(range(len(labels)))
    ax.set_xticklabels(labels, rotation=30, ha="right", fontsize=7)
    ax.set_ylim(0, 1)
    ax.set_ylabel("failure rate")
    ax.set_title(f"Runs failed (raised, or horizontal max > {spec.failure_threshold_m:g} m)", fontsize=10)
    fig.tight_layout()
    paths["failure_png"] = out / "failure_rate.png"
    fig.savefig(paths["failure_png"], dpi=110)
    return paths
