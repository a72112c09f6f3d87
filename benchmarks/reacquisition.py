"""Re-acquisition benchmark (issue 17): do the estimators win back the track after a dropout?

Per seed, on the default flight (c172x loop over Helsinki, 10 min) with **IMU + fixes only**
(no baro, heading or odometry): GNSS until 60 s, then parametric fixes at 0.2 Hz, σ 3 m,
10 % outliers at 50–300 m, 0.3 s latency, and one 60 s dropout that ends
``--turn-margin-s`` (5 s) before the first turn that starts after 200 s (found in the
seed's own truth: yaw rate above 2 °/s). Variants per backend:

* ``consumer``: the scenario's consumer IMU (filter noise = the grade's preset);
* ``tactical``: the same flight flown with the tactical IMU;
* ``confidence_0.5``: consumer, every fix at confidence 0.5;
* ``no_initialize``: consumer, no GNSS and no ``initialize()`` call — the estimator starts
  itself from the 0.2 Hz fixes and the IMU's levelling.

Per run: ``reacquired_within_s`` (time after the dropout's end until the horizontal error
is < 3σ_fix = 9 m and stays there to the end of the flight; ``reacquired_rms20_within_s`` the
same for the error's trailing 20 s RMS — with IMU and 0.2 Hz fixes alone the steady-state
error itself crosses 9 m now and then), ``good_fixes_rejected_after_
reacquisition`` (fraction of inlier fixes rejected after that time; a fix held for agreement
after a gap and then used by the consensus is not a rejection but counted apart, see
:func:`good_fix_rejections`) and the longest run of inlier rejections (s), horizontal
RMSE outside and inside the dropout (after the denial), NEES in band (3-D, and horizontal alone:
no height source here, so the 3-D one also judges the unobserved vertical), resets,
``fraction_of_time_above_3sigma_fix_after_dropout`` (of the estimates from the dropout's end on); the
``no_initialize`` run reports ``converged_within_s`` (time from the first fix until the error
is first < 10 m), ``converged_stays_within_s`` (… and stays there until the dropout) and
``converged_rms20_within_s`` (its trailing 20 s RMS does). Attitude honesty
(:func:`attitude_consistency`): yaw error and σ at the dropout's end, the RMS of yaw error / σ
and the fraction beyond 3σ in the 60 s after it and over the run.

Per ``consumer`` and ``tactical`` run, ``sensor_bound``: the same scores for what the run's own
measurements allow — the perfect-attitude linear filter of ``benchmarks/fusion_bound.py``
(told the true attitude at every IMU sample, outliers removed by their truth label, fixes at
their time of validity, the IMU's true white-noise and bias-random-walk densities: the
minimum-variance causal estimator of position, velocity and accelerometer bias on these data),
with ``expected_horizontal_rmse_outside_dropout_m`` from its covariance. The real estimators
must also estimate attitude and reject the outliers, so they can only do worse; a target below
the bound is beyond the sensors, not the estimator (``--no-bound`` leaves it out).

``--no-odometry-study`` adds the fusion acceptance study without odometry (1 Hz fixes σ 5 m,
two 60 s dropouts, baro and heading on) for both backends.

    python benchmarks/reacquisition.py --seeds 0 1 2 3 4 5 6 7 8 9 --backends eskf gtsam --out docs/results/reacquisition.json

Prints JSON (seeds included); same seeds → same numbers. Not part of the test suite.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

FIX_SIGMA_M = 3.0
FIX_RATE_HZ = 0.2
DROPOUT_S = 60.0
DENIED_FROM_S = 60.0


def fly(seed: int, grade: str):
    """The default scenario flown with ``seed`` and IMU ``grade``."""
    from sim.flight.simulator import simulate
    from sim.scenario import load_scenario, scenario_from_dict

    data = load_scenario(None).with_seed(seed).as_dict()
    data["sensors"]["imu"]["grade"] = grade
    return simulate(scenario_from_dict(data, source=f"default scenario, imu {grade}"))


def turn_starts(flight, yaw_rate_threshold_rad_s: float = math.radians(2.0), min_gap_s: float = 10.0) -> list[float]:
    """Times (s) at which the truth's yaw rate rises above the threshold after ``min_gap_s`` below it."""
    t = flight.truth["t"]
    v = flight.truth["v_ned"]
    course = np.unwrap(np.arctan2(v[:, 1], v[:, 0]))
    step = max(1, int(round(0.5 / np.median(np.diff(t)))))
    ts, cs = t[::step], course[::step]
    rate = np.abs(np.gradient(cs, ts))
    turning = rate > yaw_rate_threshold_rad_s
    starts, last_turn = [], -math.inf
    for k in range(1, len(ts)):
        if turning[k] and not turning[k - 1] and ts[k] - last_turn >= min_gap_s:
            starts.append(float(ts[k]))
        if turning[k]:
            last_turn = ts[k]
    return starts


def dropout_for(flight, turn_margin_s: float) -> tuple[float, float]:
    starts = [s for s in turn_starts(flight) if s - turn_margin_s - DROPOUT_S >= 200.0]
    end = starts[0] - turn_margin_s
    return (end - DROPOUT_S, end)


def fix_config(seed: int, dropout: tuple[float, float], confidence: float | None):
    from navfuse.fixsources.parametric import ParametricFixConfig

    return ParametricFixConfig(
        name="parametric", rate_hz=FIX_RATE_HZ, sigma_m=FIX_SIGMA_M, outlier_probability=0.1,
        outlier_distance_m=(50.0, 300.0), latency_s=0.3, dropouts=[dropout], fixed_confidence=confidence,
        seed=int(np.random.SeedSequence([seed, 17]).generate_state(1)[0]),
    )


def study_config(seed: int, backend: str, dropout, confidence: float | None = None):
    from navfuse.estimators.base import EstimatorConfig
    from navfuse.runner import StudyConfig

    return StudyConfig(seed=seed, estimator=EstimatorConfig(backend=backend), gnss_denied_from_s=DENIED_FROM_S,
                       fixes=fix_config(seed, dropout, confidence), use_baro=False, use_heading=False, use_odometry=False)


def run_without_initialize(config, flight):
    """IMU + the fix stream from the start, no GNSS, no ``initialize()``: a StudyResult-like record."""
    from navfuse.estimators import create
    from navfuse.fixsources.parametric import ParametricFixSource
    from navfuse.records import ImuSample
    from navfuse.runner import StudyResult, Trajectory, _estimator_config, _truth_at

    est_cfg = _estimator_config(config, flight)
    est = create(flight.origin, est_cfg)
    t_end = float(flight.truth["t"][-1])
    fixes = ParametricFixSource(config.fixes).fixes(flight.truth, flight.origin, float(flight.truth["t"][0]), t_end + 1e-9)
    imu = flight.imu
    t_list, f_list, w_list = imu["t"].tolist(), imu["f_b"].tolist(), imu["omega_b"].tolist()
    rec_t, rec_p, rec_v, rec_q, rec_c = [], [], [], [], []
    next_rec, k = 0.0, 0
    t_wall = time.perf_counter()
    for i in range(len(t_list)):
        while k < len(fixes) and fixes[k].t_arrival <= t_list[i]:
            est.feed_fix(fixes[k])
            k += 1
        est.feed_imu(ImuSample(t_list[i], f_list[i], w_list[i]))
        if est.initialized and t_list[i] >= next_rec - 1e-9:
            e = est.estimate()
            rec_t.append(e.t), rec_p.append(e.p_ned), rec_v.append(e.v_ned), rec_q.append(e.q_nb), rec_c.append(e.cov)
            next_rec = t_list[i] + 0.1
    fused = Trajectory(np.array(rec_t), np.array(rec_p), np.array(rec_v), np.array(rec_q), np.array(rec_c))
    return StudyResult(config=config, flight=flight, truth=_truth_at(flight, fused.t), fused=fused, imu_only=fused,
                       fixes=fixes, gnss_fixes=[], aid_log=list(est.aid_log), counters=dict(est.counters),
                       events=list(est.events), reset_counter=est.reset_counter,
                       timing={"fuse_s": time.perf_counter() - t_wall})


def _stays_below_from(t: np.ndarray, err: np.ndarray, bound: float, t_from: float, t_to: float = math.inf) -> float:
    """First time ≥ ``t_from`` after which ``err`` stays below ``bound`` up to ``t_to`` (inf if never)."""
    m = (t >= t_from) & (t < t_to)
    tt, ee = t[m], err[m]
    if len(tt) == 0:
        return math.inf
    above = np.flatnonzero(ee >= bound)
    if len(above) == 0:
        return float(tt[0])
    if above[-1] == len(tt) - 1:
        return math.inf
    return float(tt[above[-1] + 1])


def _moving_rms(t: np.ndarray, err: np.ndarray, window_s: float) -> np.ndarray:
    """RMS of ``err`` over the trailing ``window_s`` at each sample (the steady-state level, not one spike)."""
    c = np.concatenate([[0.0], np.cumsum(err**2)])
    lo = np.searchsorted(t, t - window_s, side="left")
    n = np.arange(1, len(t) + 1) - lo
    return np.sqrt((c[1:] - c[lo]) / np.maximum(n, 1))


def good_fix_rejections(result, t_from: float) -> dict:
    """Good (inlier) fixes valid after ``t_from`` that the estimator did not use.

    A fix is *used* when it is fused at its own gate decision, or when it was **held for
    agreement** (``reason == "consensus_hold"``: after a gap the gate is too wide to judge one
    fix alone, :func:`navfuse.aiding.reset.consensus_hold_due`) and is among the fixes of a later
    consensus event (``EstimatorEvent.fix_times`` of a ``"consensus"`` or ``"reset_to_fixes"``
    event): its information then enters the estimate at that event, late by the hold. Rejected
    are every other inlier decision — a gate rejection (even one a later reset to fixes uses:
    the state was wrong meanwhile) and a held fix that never enters a consensus.

    Returns ``good_fixes_rejected_after_reacquisition`` (fraction of the inlier decisions),
    ``longest_good_fix_rejection_run_s`` (from the first rejected inlier of a run to the last
    plus one fix interval; outliers in between do not end a run, a used inlier does),
    ``good_fixes_held_for_agreement`` (fraction of the inlier decisions held and later used) and
    ``longest_hold_s`` (the longest time from a held, later used inlier to its consensus event).
    """
    inlier_t = {round(f.t, 6): not f.provenance.truth_outlier for f in result.fixes}
    used_at = {}  # held fix time of validity → time of the consensus event that used it
    for e in result.events:
        if e.kind in ("consensus", "reset_to_fixes"):
            for tf in getattr(e, "fix_times", ()):
                used_at.setdefault(round(tf, 6), float(e.t))
    decisions = []  # (t, used, held)
    for a in result.aid_log:
        if a.source != "fix" or a.t < t_from or not inlier_t.get(round(a.t, 6), False):
            continue
        held = (not a.fused) and a.reason == "consensus_hold" and round(a.t, 6) in used_at
        decisions.append((a.t, a.fused or held, held))
    nan = float("nan")
    if not decisions:
        return {"good_fixes_rejected_after_reacquisition": nan, "longest_good_fix_rejection_run_s": nan,
                "good_fixes_held_for_agreement": nan, "longest_hold_s": nan}
    longest, run_start = 0.0, None
    for t, used, _ in decisions:
        if not used:
            run_start = t if run_start is None else run_start
            longest = max(longest, t - run_start + 1.0 / FIX_RATE_HZ)
        else:
            run_start = None
    holds = [used_at[round(t, 6)] - t for t, _, held in decisions if held]
    return {"good_fixes_rejected_after_reacquisition": float(np.mean([not used for _, used, _ in decisions])),
            "longest_good_fix_rejection_run_s": float(longest),
            "good_fixes_held_for_agreement": float(np.mean([held for _, _, held in decisions])),
            "longest_hold_s": float(max(holds)) if holds else 0.0}


def sensor_bound(result, dropout: tuple[float, float]) -> dict:
    """What the run's own measurements allow: the perfect-attitude linear filter of
    ``benchmarks/fusion_bound.py`` (true attitude at every IMU sample, outliers removed by their
    truth label, fixes at their time of validity, the IMU's true noise model: the minimum-variance
    causal estimator of ``[p, v, b_a]`` for these data) scored as the estimators are."""
    from fusion_bound import perfect_attitude_series

    t, err2, var = perfect_attitude_series(result.flight, result, result.config)
    err = np.sqrt(err2)
    inside = (t >= dropout[0]) & (t < dropout[1])
    rms20 = _moving_rms(t, err, 20.0)
    return {
        "horizontal_rmse_outside_dropout_m": float(np.sqrt(np.mean(err2[~inside]))),
        "expected_horizontal_rmse_outside_dropout_m": float(np.sqrt(np.mean(var[~inside]))),
        "horizontal_rmse_inside_dropout_m": float(np.sqrt(np.mean(err2[inside]))),
        "reacquired_within_s": _stays_below_from(t, err, 3.0 * FIX_SIGMA_M, dropout[1]) - dropout[1],
        "reacquired_rms20_within_s": _stays_below_from(t, rms20, 3.0 * FIX_SIGMA_M, dropout[1] + 20.0) - dropout[1],
        "fraction_of_time_above_3sigma_fix_after_dropout": float(np.mean(err[t >= dropout[1]] >= 3.0 * FIX_SIGMA_M)),
    }


def _rot(q: np.ndarray) -> np.ndarray:
    """Rotation matrices ``[n, 3, 3]`` of unit quaternions ``[n, 4]`` (w, x, y, z)."""
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def attitude_consistency(result, dropout: tuple[float, float], window_s: float = 60.0) -> dict:
    """Is the yaw σ honest? The attitude error δθ (NED, ``R_true = (I + [δθ]×) R_est``) against the
    estimator's σ: the yaw error and σ at the dropout's end, and over the ``window_s`` after it
    (while the fixes re-observe the attitude) and over the whole run the RMS of yaw error / σ
    (1 when honest) and the share beyond 3σ (0.27 % for a Gaussian)."""
    f, tr = result.fused, result.truth
    E = _rot(tr.q_nb) @ np.transpose(_rot(f.q_nb), (0, 2, 1))
    yaw_err = 0.5 * (E[:, 1, 0] - E[:, 0, 1])
    yaw_sig = np.sqrt(np.maximum(f.cov[:, 8, 8], 1e-30))
    z = yaw_err / yaw_sig
    t = f.t
    k_end = min(int(np.searchsorted(t, dropout[1])), len(t) - 1)
    after = (t >= dropout[1]) & (t < dropout[1] + window_s)
    run = t >= DENIED_FROM_S
    return {
        "abs_yaw_error_at_dropout_end_deg": float(np.degrees(abs(yaw_err[k_end]))),
        "yaw_sigma_at_dropout_end_deg": float(np.degrees(yaw_sig[k_end])),
        "yaw_z_rms_after_dropout": float(np.sqrt(np.mean(z[after] ** 2))),
        "yaw_beyond_3sigma_share_after_dropout": float(np.mean(np.abs(z[after]) > 3.0)),
        "yaw_z_rms": float(np.sqrt(np.mean(z[run] ** 2))),
        "yaw_beyond_3sigma_share": float(np.mean(np.abs(z[run]) > 3.0)),
    }


def horizontal_nees_in_band(result) -> float:
    """As ``nees_in_band_fraction`` (:func:`navfuse.metrics.nees_series`: 1 Hz over the denied part,
    95 % two-sided χ² band) for the horizontal position alone (2 degrees of freedom). Without a
    height source (no baro, no fix altitude) the 3-D NEES also judges the vertical channel's
    honesty, which the fixes cannot observe; this one judges what they do observe."""
    from scipy.stats import chi2

    f, tr = result.fused, result.truth
    idx = np.flatnonzero(f.t >= result.denied_from_s)
    if len(idx) == 0:
        return float("nan")
    step = max(1, int(round(1.0 / np.median(np.diff(f.t))))) if len(f.t) > 1 else 1
    idx = idx[::step]
    e = f.p_ned[idx, :2] - tr.p_ned[idx, :2]
    nees = np.einsum("ni,ni->n", e, np.linalg.solve(f.cov[idx, 0:2, 0:2], e[..., None])[..., 0])
    lo, hi = chi2.ppf(0.025, 2), chi2.ppf(0.975, 2)
    return float(np.mean((nees >= lo) & (nees <= hi)))


def score(result, dropout: tuple[float, float], no_initialize: bool = False) -> dict:
    from navfuse.metrics import study_metrics

    f, tr = result.fused, result.truth
    err = np.hypot(*(f.p_ned[:, :2] - tr.p_ned[:, :2]).T)
    t = f.t
    t_from = DENIED_FROM_S if not no_initialize else float(t[0])
    inside = (t >= dropout[0]) & (t < dropout[1])
    outside = (t >= t_from) & ~inside
    t_reacq = _stays_below_from(t, err, 3.0 * FIX_SIGMA_M, dropout[1])
    rejections = good_fix_rejections(result, t_reacq if math.isfinite(t_reacq) else dropout[1])
    m = study_metrics(result)
    rms20 = _moving_rms(t, err, 20.0)
    row = {
        "dropout_s": list(dropout),
        "reacquired_within_s": t_reacq - dropout[1],
        "reacquired_rms20_within_s": _stays_below_from(t, rms20, 3.0 * FIX_SIGMA_M, dropout[1] + 20.0) - dropout[1],
        **rejections,
        "horizontal_rmse_outside_dropout_m": float(np.sqrt(np.mean(err[outside] ** 2))),
        "horizontal_rmse_inside_dropout_m": float(np.sqrt(np.mean(err[inside] ** 2))),
        "horizontal_max_after_reacquisition_m": float(np.max(err[t >= dropout[1]])),
        "nees_in_band_fraction": m["consistency"]["nees_in_band_fraction"],
        "horizontal_nees_in_band_fraction": horizontal_nees_in_band(result),
        "resets": int(result.reset_counter),
        "events": sorted({e.kind for e in result.events}),
        "fuse_wall_s": result.timing.get("fuse_s", float("nan")),
    }
    if no_initialize:
        first_fix = min(fx.t_arrival for fx in result.fixes)
        row["converged_within_s"] = float(t[np.argmax(err < 10.0)]) - first_fix if np.any(err < 10.0) else math.inf
        row["converged_stays_within_s"] = _stays_below_from(t, err, 10.0, float(t[0]), dropout[0]) - first_fix
        row["converged_rms20_within_s"] = _stays_below_from(t, rms20, 10.0, float(t[0]) + 20.0, dropout[0]) - first_fix
    row["fraction_of_time_above_3sigma_fix_after_dropout"] = float(np.mean(err[t >= dropout[1]] >= 3.0 * FIX_SIGMA_M))
    row.update(attitude_consistency(result, dropout))
    return row


def _summary(rows: list[dict]) -> dict:
    out = {}
    for key, v0 in rows[0].items():
        if not isinstance(v0, (int, float)) or isinstance(v0, bool):
            continue
        vals = np.array([r.get(key, np.nan) for r in rows], dtype=float)  # rows of older runs may lack a key
        worst = np.nanmin(vals) if key.endswith("fraction") else np.nanmax(vals)
        out[key] = {"mean": float(np.nanmean(vals)), "worst": float(worst)}
    return out


def no_odometry_study(seeds: list[int], backends: list[str], flown: dict | None = None) -> dict:
    """The fusion acceptance study (1 Hz σ 5 m fixes, two 60 s dropouts) without odometry
    (``flown``: consumer flights already flown by seed — the same default scenario)."""
    from navfuse.estimators.base import EstimatorConfig
    from navfuse.metrics import study_metrics
    from navfuse.runner import StudyConfig, run_study

    out = {}
    flown = flown or {}
    flights = {s: flown.get((s, "consumer")) or fly(s, "consumer") for s in seeds}
    for backend in backends:
        rows = []
        for s in seeds:
            cfg = StudyConfig(seed=s, estimator=EstimatorConfig(backend=backend), use_odometry=False)
            m = study_metrics(run_study(cfg, flight_log=flights[s]))
            rows.append({"seed": s, "horizontal_rmse_m": m["fused"]["horizontal_rmse_m"],
                         "nees_in_band_fraction": m["consistency"]["nees_in_band_fraction"],
        "horizontal_nees_in_band_fraction": horizontal_nees_in_band(result),
                         "resets": m["estimator"]["reset_counter"]})
            print(json.dumps({"study": "no_odometry", "backend": backend, **rows[-1]}), file=sys.stderr, flush=True)
        out[backend] = {"per_seed": rows, "summary": _summary(rows)}
    return out


VARIANTS = ("consumer", "tactical", "confidence_0.5", "no_initialize")


def run(seeds: list[int], backends: list[str], variants: list[str], turn_margin_s: float, no_odometry: bool,
        no_odometry_seeds: list[int] | None = None, with_bound: bool = True) -> dict:
    from navfuse.runner import run_study

    out: dict = {
        "seeds": seeds, "machine": f"{platform.processor() or platform.machine()}, python {platform.python_version()}",
        "settings": (f"default scenario, IMU + fixes only; GNSS until {DENIED_FROM_S:.0f} s, then fixes "
                     f"{FIX_RATE_HZ} Hz σ {FIX_SIGMA_M} m, 10% outliers 50-300 m, 0.3 s latency; one {DROPOUT_S:.0f} s "
                     f"dropout ending {turn_margin_s} s before the first turn after 200 s"),
        "backends": {},
    }
    cpu0, wall0, load0 = time.process_time(), time.perf_counter(), list(os.getloadavg())
    flights: dict = {}
    bounds: dict = {}  # (seed, grade) → sensor_bound (the same data for every backend)
    for backend in backends:
        out["backends"][backend] = {}
        for variant in variants:
            rows = []
            for seed in seeds:
                grade = "tactical" if variant == "tactical" else "consumer"
                if (seed, grade) not in flights:
                    flights[(seed, grade)] = fly(seed, grade)
                flight = flights[(seed, grade)]
                dropout = dropout_for(flight, turn_margin_s)
                cfg = study_config(seed, backend, dropout, 0.5 if variant == "confidence_0.5" else None)
                if variant == "no_initialize":
                    row = score(run_without_initialize(cfg, flight), dropout, no_initialize=True)
                else:
                    result = run_study(cfg, flight_log=flight)
                    row = score(result, dropout)
                    if with_bound and variant in ("consumer", "tactical"):
                        if (seed, grade) not in bounds:
                            bounds[(seed, grade)] = sensor_bound(result, dropout)
                        row["sensor_bound"] = bounds[(seed, grade)]
                rows.append({"seed": seed, **row})
                print(json.dumps({"backend": backend, "variant": variant, **rows[-1]}), file=sys.stderr, flush=True)
            out["backends"][backend][variant] = {"per_seed": rows, "summary": _summary(rows)}
            if all("sensor_bound" in r for r in rows):
                out["backends"][backend][variant]["sensor_bound_summary"] = _summary([r["sensor_bound"] for r in rows])
        by = out["backends"][backend]
        if "consumer" in by and "confidence_0.5" in by:
            a = by["consumer"]["summary"]["horizontal_rmse_outside_dropout_m"]["mean"]
            b = by["confidence_0.5"]["summary"]["horizontal_rmse_outside_dropout_m"]["mean"]
            by["confidence_0.5_rmse_ratio"] = b / a
    if no_odometry:
        out["no_odometry_acceptance_study"] = no_odometry_study(no_odometry_seeds or seeds, backends, flights)
    out["timing"] = {"cpu_s": time.process_time() - cpu0, "wall_s": time.perf_counter() - wall0,
                     "load_average_start": load0, "load_average_end": list(os.getloadavg())}
    return out


def merge(parts: list[dict]) -> dict:
    """One result from runs of disjoint seed sets (the same settings): per-seed rows joined in
    seed order, summaries recomputed from them."""
    out = {k: v for k, v in parts[0].items() if k not in ("backends", "no_odometry_acceptance_study", "seeds")}
    out["seeds"] = sorted(s for p in parts for s in p["seeds"])
    out["backends"] = {}
    for part in parts:
        for backend, variants in part.get("backends", {}).items():
            for variant, block in variants.items():
                if isinstance(block, dict) and "per_seed" in block:
                    rows = out["backends"].setdefault(backend, {}).setdefault(variant, {"per_seed": []})["per_seed"]
                    rows.extend(block["per_seed"])
    for backend, variants in out["backends"].items():
        for variant, block in variants.items():
            block["per_seed"].sort(key=lambda r: r["seed"])
            block["summary"] = _summary(block["per_seed"])
            if all("sensor_bound" in r for r in block["per_seed"]):
                block["sensor_bound_summary"] = _summary([r["sensor_bound"] for r in block["per_seed"]])
        if "consumer" in variants and "confidence_0.5" in variants:
            variants["confidence_0.5_rmse_ratio"] = (variants["confidence_0.5"]["summary"]["horizontal_rmse_outside_dropout_m"]["mean"]
                                                     / variants["consumer"]["summary"]["horizontal_rmse_outside_dropout_m"]["mean"])
    studies = [p["no_odometry_acceptance_study"] for p in parts if "no_odometry_acceptance_study" in p]
    if studies:
        out["no_odometry_acceptance_study"] = {}
        for study in studies:
            for backend, block in study.items():
                out["no_odometry_acceptance_study"].setdefault(backend, {"per_seed": []})["per_seed"].extend(block["per_seed"])
        for block in out["no_odometry_acceptance_study"].values():
            block["per_seed"].sort(key=lambda r: r["seed"])
            block["summary"] = _summary(block["per_seed"])
    return out


def _fmt(v, pct: bool = False, digits: int = 1) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "—"
    if isinstance(v, float) and math.isinf(v):
        return "never"
    return f"{100.0 * v:.0f} %" if pct else f"{v:.{digits}f}"


def markdown(result: dict) -> str:
    """Per-seed tables of a result (``--md``): accuracy against the sensor bound, re-acquisition,
    gating, NEES, and the attitude's honesty (yaw error / σ)."""
    lines = [f"Settings: {result.get('settings', '')}. Machine: {result.get('machine', '')}.", ""]
    for backend, variants in result.get("backends", {}).items():
        for variant, block in variants.items():
            if not isinstance(block, dict) or "per_seed" not in block:
                continue
            rows = block["per_seed"]
            bound = all("sensor_bound" in r for r in rows)
            lines += [f"**{backend}, {variant}** (seeds {', '.join(str(r['seed']) for r in rows)})", ""]
            head = ["seed", "RMSE outside dropout m" + (" / bound" if bound else ""), "inside m",
                    "re-acquired after s", "good fixes rejected after", "held, then used (longest hold s)", "NEES in band 3-D / horizontal", "resets",
                    "yaw error / σ at dropout end °", "yaw error/σ RMS after / run"]
            if variant == "no_initialize":
                head += ["converged < 10 m s", "stays < 10 m from s", "20 s RMS < 10 m from s"]
            lines += ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
            for r in rows + [dict(seed="mean", **{k: v["mean"] for k, v in block["summary"].items() if k != "seed"})]:
                b = r.get("sensor_bound", {}) if r["seed"] != "mean" else {}
                rm = _fmt(r.get("horizontal_rmse_outside_dropout_m"))
                if bound and b:
                    rm += f" / {_fmt(b['horizontal_rmse_outside_dropout_m'])}"
                elif bound and "sensor_bound_summary" in block:
                    rm += f" / {_fmt(block['sensor_bound_summary']['horizontal_rmse_outside_dropout_m']['mean'])}"
                cells = [str(r["seed"]), rm, _fmt(r.get("horizontal_rmse_inside_dropout_m")),
                         _fmt(r.get("reacquired_within_s")), _fmt(r.get("good_fixes_rejected_after_reacquisition"), pct=True),
                         f"{_fmt(r.get('good_fixes_held_for_agreement'), pct=True)} ({_fmt(r.get('longest_hold_s'))})",
                         f"{_fmt(r.get('nees_in_band_fraction'), digits=3)} / {_fmt(r.get('horizontal_nees_in_band_fraction'), digits=3)}", _fmt(r.get("resets"), digits=1 if r["seed"] == "mean" else 0),
                         f"{_fmt(r.get('abs_yaw_error_at_dropout_end_deg'))} / {_fmt(r.get('yaw_sigma_at_dropout_end_deg'))}",
                         f"{_fmt(r.get('yaw_z_rms_after_dropout'), digits=2)} / {_fmt(r.get('yaw_z_rms'), digits=2)}"]
                if variant == "no_initialize":
                    cells += [_fmt(r.get("converged_within_s")), _fmt(r.get("converged_stays_within_s")),
                              _fmt(r.get("converged_rms20_within_s"))]
                lines.append("| " + " | ".join(cells) + " |")
            lines.append("")
        ratio = variants.get("confidence_0.5_rmse_ratio")
        if ratio is not None:
            lines += [f"{backend}: RMSE outside the dropout, confidence 0.5 / confidence 1.0 (means): {ratio:.3f}", ""]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=list(range(10)))
    ap.add_argument("--backends", nargs="+", default=["eskf", "gtsam"], choices=["eskf", "gtsam"])
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--turn-margin-s", type=float, default=5.0)
    ap.add_argument("--no-odometry-study", action="store_true")
    ap.add_argument("--no-odometry-seeds", type=int, nargs="+", default=None, help="seeds of that study (default --seeds)")
    ap.add_argument("--no-bound", action="store_true", help="leave out the perfect-attitude sensor bound per run")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--md", type=Path, default=None, help="also write per-seed markdown tables here")
    ap.add_argument("--merge", type=Path, nargs="+", default=None,
                    help="join these result files (disjoint seeds, same settings) instead of running")
    args = ap.parse_args()
    if args.merge:
        result = merge([json.loads(p.read_text()) for p in args.merge])
        result["merged_from"] = [str(p) for p in args.merge]
        _emit(result, args.out, args.md)
        return
    result = run(args.seeds, args.backends, args.variants, args.turn_margin_s, args.no_odometry_study, args.no_odometry_seeds,
                 with_bound=not args.no_bound)
    _emit(result, args.out, args.md)


def _emit(result: dict, out: Path | None, md: Path | None = None) -> None:
    """Print the result's JSON and write it to ``out`` (and its tables to ``md``) when given."""
    text = json.dumps(result, indent=2)
    print(text)
    for path, body in ((out, text), (md, markdown(result) if md is not None else "")):
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(body)


if __name__ == "__main__":
    main()
