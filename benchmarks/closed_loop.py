"""Closed-loop GNSS-denied flights: speed, memory, accuracy (issue 14's acceptance).

For the default scenario (c172x loop over the procedural city, 200 m AGL, GNSS lost at 60 s)
and the F450 quadrotor at 150 m over the bundled Helsinki OSM world, per estimator backend,
closed loop (guidance by the fused estimate) and open loop (by the truth, same seed), per fix
source (``parametric``; ``cvgl`` when this build has the CVGL source and its shipped model),
over the seeds: horizontal RMSE (mean over seeds and worst seed) and max, cross-track RMSE,
IMU-only RMSE on the same flights, fix availability, real-time factor of the whole loop.
The runs go through :mod:`navfuse.campaign` (a LocalCluster of ``--workers`` single-threaded
workers), so finished runs in ``--work`` are reused.

Memory: ``peak_rss_mb`` of one closed-loop flight of ``--rss-long-s`` (default 1 h) against one
of ``--rss-short-s`` (10 min), each in its own process (``navfuse run``), and their ratio; the fix source
is ``--rss-source`` (parametric by default; ``cvgl``: the shipped model and its gallery in the same process).
Speed baseline measured in the same run: the flight alone (``sim.flight.simulator.simulate``,
JSBSim + guidance + sensors, no estimator) over the same duration.

    python benchmarks/closed_loop.py --seeds 1 2 3 4 5 --backends eskf gtsam --out docs/results/closed_loop.json

Where a simulated second goes (``--profile``): one CVGL closed-loop flight (``--profile-duration``,
GNSS lost at half of it) in this process with each exposure's fix in the worker thread, and the same
flight inline as the baseline; thread CPU seconds per simulated second of each part (JSBSim + guidance
+ sensors, the estimators, logging, rendering, the CVGL fix), and the real-time factor that CPU allows
(:func:`realtime_bound`). Both flights give the same result; the inline one, second in the process, finds
the terrain the first rasterised in the world's tile cache, so the pair also measures the fix on new and
on already seen terrain.

    python benchmarks/closed_loop.py --profile --out docs/results/closed_loop_profile.json

Prints the JSON (and writes it with ``--out``). Not part of the test suite.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SCENARIOS = {
    "c172x_procedural_200m": {"scenario": None, "world": {"source": "procedural"}},
    "f450_osm_helsinki_150m": {"scenario_file": "sim/scenarios/f450_square.yaml", "world": {"source": "osm"},
                               "overrides": {"scenario.route.altitude_agl_m": 150.0}},
}
ROOT = Path(__file__).resolve().parents[1]


def _campaign(name: str, entry: dict, seeds, backends, sources, duration, work: Path, workers: int, loops=(True, False)):
    from navfuse.campaign import CampaignSpec, run_campaign

    study = {"world": entry["world"], "report": {"plots": False, "html": False}}
    if entry.get("scenario_file"):
        study["scenario"] = str(ROOT / entry["scenario_file"])
    overrides = dict(entry.get("overrides", {}))
    if duration is not None:
        overrides["duration_s"] = duration
    spec = CampaignSpec.model_validate({
        "name": name, "study": study, "seeds": list(seeds), "overrides": overrides,
        "grid": {"estimator.backend": list(backends), "closed_loop": list(loops), "fix_source.kind": list(sources)},
        "failure_threshold_m": 1e9,
    })
    return run_campaign(spec, work / name, base=ROOT, workers=workers,
                        on_result=lambda r: print(f"{name} {r['id']} seed {r['seed']} {r['status']} "
                                                  f"{r['fused_horizontal_rmse_m']:.2f} m", file=sys.stderr, flush=True))


def _aggregate(rows: list[dict], sources) -> dict:
    out: dict = {}
    for backend in sorted({r["estimator.backend"] for r in rows}):
        for closed in sorted({bool(r["closed_loop"]) for r in rows}, reverse=True):
            sel = [r for r in rows if r["estimator.backend"] == backend and bool(r["closed_loop"]) == closed]
            block: dict = {}
            for src in sources:
                rs = [r for r in sel if r["fix_source.kind"] == src and r["status"] != "failed"]
                errors = sorted({r["error"] for r in sel if r["fix_source.kind"] == src and r["error"]})
                if errors:
                    block[f"{src}_errors"] = errors
                if not rs:
                    continue
                rm = np.array([r["fused_horizontal_rmse_m"] for r in rs])
                block[f"{src}_horizontal_rmse_m_mean"] = float(rm.mean())
                block[f"{src}_horizontal_rmse_m_worst"] = float(rm.max())
                block[f"{src}_horizontal_max_m"] = float(max(r["fused_horizontal_max_m"] for r in rs))
                block[f"{src}_cross_track_rmse_m_mean"] = float(np.mean([r["cross_track_rmse_m"] for r in rs]))
                block[f"{src}_fix_availability_mean"] = float(np.mean([r["fix_availability"] for r in rs]))
                block[f"{src}_realtime_factor_mean"] = float(np.mean([r["realtime_factor"] for r in rs]))
                # CPU seconds the loop (set-up excluded) spent per simulated second, the load-independent speed
                block[f"{src}_loop_cpu_per_sim_s_mean"] = float(np.mean([r.get("loop_cpu_per_sim_s", float("nan")) for r in rs]))
                block[f"{src}_imu_only_horizontal_rmse_m_mean"] = float(np.mean([r["imu_only_horizontal_rmse_m"] for r in rs]))
                block["seeds"] = sorted(r["seed"] for r in rs)
            out[f"{backend}_{'closed' if closed else 'open'}_loop"] = block
    return out


def _rss_run(duration_s: float, seed: int, source: str = "parametric") -> dict:
    """One closed-loop flight in a fresh process (``source``: its fix source, the shipped model for
    ``cvgl``, the fix computed in the loop's process); its metrics' timing block."""
    with tempfile.TemporaryDirectory() as tmp:
        study = Path(tmp) / "study.yaml"
        study.write_text(json.dumps({"duration_s": duration_s, "seed": seed, "fix_source": {"kind": source},
                                     "report": {"plots": False, "html": False}}))
        subprocess.run([sys.executable, "-m", "navfuse.cli", "run", str(study), "--out", str(Path(tmp) / "run"),
                        "--no-progress", "--cores", "1"], check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
        return json.loads((Path(tmp) / "run" / "metrics.json").read_text())["timing"]


def _emit(result: dict, out: Path | None) -> int:
    """Print the result's JSON and write it to ``out`` when given."""
    text = json.dumps(result, indent=2)
    print(text)
    if out:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text + "\n")
    return 0


def realtime_bound(timing: dict, exposures: int, rate_hz: float, latency_s: float, step_s: float, cores: int) -> dict:
    """The real-time factor the measured CPU allows while fixes are computed (GNSS denied).

    ``C_loop``: the loop thread's CPU per simulated second (flight, estimators, logging, GNSS);
    ``C_fix``: one exposure's CPU (render + localisation + the report's sample frames), on the
    one thread the fix runs on. Two bounds, both must hold:

    * **cores**: everything fits on the cores, RTF ≤ cores / (C_loop + rate·C_fix);
    * **chain**: exposure k+1 is rendered at the pose the flight reaches at t_k+1, which follows
      guidance by the estimate that took fix k at t_k + latency: fix k overlaps at most the loop's
      work up to the step in which its latency falls (⌈latency/step⌉·step of flight), so per
      exposure period wall ≥ C_fix + C_loop·(1/rate − overlap): RTF ≤ (1/rate) / that.
    """
    cpu = timing["cpu_s"]
    t_sim = timing["loop_cpu_s"] / timing["loop_cpu_per_sim_s"] if timing["loop_cpu_per_sim_s"] else float("nan")
    c_loop = sum(cpu.get(k, 0.0) for k in ("flight", "estimator", "logging", "gnss")) / t_sim
    c_fix = sum(cpu.get(k, 0.0) for k in ("render", "fix_source", "report_frames")) / max(exposures, 1)
    period = 1.0 / rate_hz
    overlap = min(period, float(np.ceil(latency_s / step_s - 1e-9)) * step_s)
    cores_bound = cores / (c_loop + rate_hz * c_fix)
    chain_bound = period / (c_fix + c_loop * (period - overlap))
    return {"cores": cores, "c_loop_cpu_per_sim_s": c_loop, "c_fix_cpu_per_exposure_s": c_fix,
            "c_render_cpu_per_exposure_s": cpu.get("render", 0.0) / max(exposures, 1),
            "c_localize_cpu_per_exposure_s": cpu.get("fix_source", 0.0) / max(exposures, 1),
            "overlap_s": overlap, "rtf_bound_cores": cores_bound, "rtf_bound_chain": chain_bound,
            "rtf_bound": min(cores_bound, chain_bound),
            "c_fix_for_rtf_10_s": period / 10.0 - c_loop * (period - overlap),
            # the loop is one Python thread: without any fix it is bound by its own CPU
            "rtf_bound_without_fixes": 1.0 / c_loop}


def _profile(duration_s: float, seed: int, cores: int) -> dict:
    """One CVGL closed-loop flight with the fix in the worker process (on ≥ 2 cores), in the worker
    thread, and inline (the baseline), in that order in this process."""
    from navfuse.closed_loop import DEFAULT_STEP_S, ClosedLoopRun, run_config_from_dict

    study = {"duration_s": duration_s, "seed": seed, "gnss_denied": [[duration_s / 2.0, None]],
             "fix_source": {"kind": "cvgl"}, "report": {"plots": False, "html": False}}
    out: dict = {"duration_s": duration_s, "seed": seed, "denied_from_s": duration_s / 2.0, "cores": cores,
                 "uptime_at_start": _uptime()}
    runs = ([("process", "process")] if cores >= 2 else []) + [("threaded", "thread"), ("inline", "inline")]
    with tempfile.TemporaryDirectory() as tmp:
        for name, mode in runs:
            cfg = run_config_from_dict(study)
            c0 = time.process_time()
            m = ClosedLoopRun(cfg, Path(tmp) / name, cores=cores, fix_worker=mode).run().metrics
            t = m["timing"]
            from navfuse.fixsources.cvgl import CvglSourceConfig

            latency = float(cfg.fix_source.cvgl.options.get("latency_s", CvglSourceConfig.model_fields["latency_s"].default))
            out[name] = {"horizontal_rmse_m": m["fused"]["horizontal_rmse_m"], "fix_availability": m["fixes"]["fix_availability"],
                         "exposures": m["fixes"]["exposures"], "process_cpu_s": time.process_time() - c0, "timing": t,
                         "uptime_after": _uptime(),
                         "bound": realtime_bound(t, m["fixes"]["exposures"], cfg.camera.rate_hz, latency,
                                                 DEFAULT_STEP_S["c172x"], cores)}
    out["same_result"] = out["threaded"]["horizontal_rmse_m"] == out["inline"]["horizontal_rmse_m"]
    if "process" in out:
        out["same_result_process"] = out["process"]["horizontal_rmse_m"] == out["inline"]["horizontal_rmse_m"]
        tp = out["process"]["timing"]  # the loop's wall without its wait for the worker's set-up
        out["loop_wall_ratio_threaded_over_process"] = out["threaded"]["timing"]["loop_wall_s"] / (
            tp["loop_wall_s"] - tp.get("fix_worker_setup_wait_s", 0.0))
    out["loop_wall_ratio_inline_over_threaded"] = out["inline"]["timing"]["loop_wall_s"] / out["threaded"]["timing"]["loop_wall_s"]
    return out


def _uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True, check=False).stdout.strip()
    except OSError:
        return ""


def _flight_only_rtf(duration_s: float, seed: int) -> float:
    from sim.flight.simulator import simulate
    from sim.scenario import load_scenario

    sc = load_scenario(None)
    sc = type(sc).model_validate({**sc.as_dict(), "seed": seed, "duration_s": duration_s})
    t = time.perf_counter()
    simulate(sc)
    return duration_s / (time.perf_counter() - t)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    ap.add_argument("--backends", nargs="+", default=["eskf", "gtsam"], choices=["eskf", "gtsam"])
    ap.add_argument("--scenarios", nargs="+", default=list(SCENARIOS), choices=list(SCENARIOS))
    ap.add_argument("--duration", type=float, default=None, help="flight length, s (default: each scenario's)")
    ap.add_argument("--loops", nargs="+", default=["closed", "open"], choices=["closed", "open"])
    ap.add_argument("--sources", nargs="+", default=None, choices=["parametric", "cvgl"],
                    help="fix sources (default: parametric, and cvgl when available)")
    ap.add_argument("--rss-short-s", type=float, default=600.0)
    ap.add_argument("--rss-long-s", type=float, default=3600.0)
    ap.add_argument("--no-rss", action="store_true", help="skip the two memory flights")
    ap.add_argument("--rss-only", action="store_true", help="only the two memory flights")
    ap.add_argument("--rss-source", default="parametric", choices=["parametric", "cvgl"],
                    help="fix source of the two memory flights (cvgl: the shipped model in the same process)")
    ap.add_argument("--workers", type=int, default=len(os.sched_getaffinity(0)))
    ap.add_argument("--work", type=Path, default=Path("out/bench_closed_loop"), help="campaign folders (runs reused)")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--profile", action="store_true", help="only the CPU profile of one CVGL flight (see module doc)")
    ap.add_argument("--profile-duration", type=float, default=120.0)
    ap.add_argument("--cores", type=int, default=1, help="thread budget of the profiled flight")
    args = ap.parse_args(argv)

    sys.path.insert(0, str(ROOT))
    from navfuse.commands.demo import cvgl_available

    ok, why = cvgl_available()
    sources = ["parametric", "cvgl"] if ok else ["parametric"]
    if args.sources:
        sources = [s for s in args.sources if s != "cvgl" or ok]
    result: dict = {
        "benchmark": "closed_loop", "command": "python benchmarks/closed_loop.py " + " ".join(argv or sys.argv[1:]),
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "load_avg_at_start": os.getloadavg()},
        "seeds": args.seeds, "backends": args.backends, "fix_sources": sources,
        "cvgl": "run" if ok else f"not run: {why}", "scenarios": {},
    }
    t0 = time.perf_counter()
    if args.profile:
        result.pop("scenarios")
        result["profile"] = _profile(args.profile_duration, args.seeds[0], args.cores)
        result["load_avg_at_end"] = os.getloadavg()
        result["wall_s"] = time.perf_counter() - t0
        return _emit(result, args.out)
    for name in ([] if args.rss_only else args.scenarios):
        camp = _campaign(name, SCENARIOS[name], args.seeds, args.backends, sources, args.duration, args.work, args.workers,
                         [x == "closed" for x in args.loops])
        result["scenarios"][name] = _aggregate(camp["rows"], sources)
    dur = args.duration or 600.0
    if not args.rss_only:
        result["flight_only_realtime_factor"] = _flight_only_rtf(dur, args.seeds[0])
    if not args.no_rss:
        short = _rss_run(args.rss_short_s, args.seeds[0], args.rss_source)
        long_ = _rss_run(args.rss_long_s, args.seeds[0], args.rss_source)
        result["memory"] = {"source": args.rss_source, "short_s": args.rss_short_s, "long_s": args.rss_long_s,
                            "peak_rss_mb_short": short["peak_rss_mb"], "peak_rss_mb_long": long_["peak_rss_mb"],
                            "ratio": long_["peak_rss_mb"] / short["peak_rss_mb"],
                            "realtime_factor_short": short["realtime_factor"], "realtime_factor_long": long_["realtime_factor"]}
    result["wall_s"] = time.perf_counter() - t0
    return _emit(result, args.out)


if __name__ == "__main__":
    sys.exit(main())
