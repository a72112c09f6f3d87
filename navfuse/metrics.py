"""Study metrics: errors against the truth, consistency, gating scores, ATE/RPE with evo.

Everything here is computation (no printing, no files). Errors are over the GNSS-denied
part of a study (``t ≥ gnss_denied_from_s``) unless a function says otherwise:

* horizontal ``‖p_ne − p_ne,true‖`` and vertical ``|p_d − p_d,true|`` error (m) over
  time, their RMSE and maximum — for the fused estimate, IMU-only dead reckoning and the
  raw fixes (each fix against the truth at its time of validity);
* error after N s without an accepted fix (the worst over all such moments);
* drift: final horizontal error as % of the horizontal distance flown since the denial;
* the horizontal RMS the estimator expected, ``√mean(σ_n² + σ_e²)`` of its covariance;
* NEES of the 3-D position, ``e ᵀ P_pp⁻¹ e``, at 1 Hz, with the two-sided 95 % band of
  χ²₃ and the fraction of samples inside it;
* ATE (absolute translation error, no alignment — the frames are shared) and RPE
  (translation over 100 m segments) computed by ``evo``;
* outlier rejection rate and inlier acceptance rate from the aid log against the fix
  source's ``truth_outlier`` (parametric fixes only).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from navfuse.runner import StudyResult, Trajectory
    from navfuse.records import AidStatus, Fix, FlightLog

NEES_DOF = 3
NEES_BAND_PROBABILITY = 0.95


def horizontal_vertical_error(p_ned: np.ndarray, p_true: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-sample horizontal and vertical error magnitudes, m."""
    d = np.asarray(p_ned) - np.asarray(p_true)
    return np.hypot(d[:, 0], d[:, 1]), np.abs(d[:, 2])


def rmse(x: np.ndarray) -> float:
    x = np.asarray(x, dtype=float)
    return float(np.sqrt(np.mean(x**2))) if len(x) else float("nan")


def _max(x: np.ndarray) -> float:
    return float(np.max(x)) if len(x) else float("nan")


def distance_flown(p_true: np.ndarray) -> float:
    """Horizontal path length, m."""
    return float(np.sum(np.hypot(*np.diff(np.asarray(p_true)[:, :2], axis=0).T)))


def nees_band(dof: int = NEES_DOF, probability: float = NEES_BAND_PROBABILITY) -> tuple[float, float]:
    """Two-sided χ² band of one NEES sample: ``(χ²_dof((1−p)/2), χ²_dof((1+p)/2))``."""
    a = (1.0 - probability) / 2.0
    from scipy.stats import chi2  # imported here: scipy.stats costs ≈ 0.8 s at start-up

    return float(chi2.ppf(a, dof)), float(chi2.ppf(1.0 - a, dof))


def position_nees(p_ned: np.ndarray, p_true: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """``eᵀ P_pp⁻¹ e`` per sample (``cov`` (N, 15, 15) or (N, 3, 3))."""
    e = np.asarray(p_ned) - np.asarray(p_true)
    P = np.asarray(cov)[:, 0:3, 0:3]
    return np.einsum("ni,ni->n", e, np.linalg.solve(P, e[..., None])[..., 0])


def time_since_fix(t: np.ndarray, fused_fix_times: np.ndarray, t_from: float) -> np.ndarray:
    """Seconds since the last accepted fix (validity time) at each ``t``; counted from ``t_from`` before the first."""
    ft = np.sort(np.asarray(fused_fix_times, dtype=float))
    idx = np.searchsorted(ft, t, side="right") - 1
    last = np.where(idx >= 0, ft[np.clip(idx, 0, None)] if len(ft) else t_from, t_from)
    return np.asarray(t) - np.maximum(last, t_from)


def error_after_without_fixes(t, err_h, since_fix, seconds: float) -> float:
    """Worst horizontal error at the moments ``seconds`` after the last accepted fix (NaN if never)."""
    mask = (since_fix >= seconds) & (since_fix < seconds + 0.15)
    return _max(err_h[mask]) if np.any(mask) else float("nan")


def fix_errors(fixes: list["Fix"], flight: "FlightLog") -> tuple[np.ndarray, np.ndarray]:
    """(horizontal error m, truth_outlier flag) of each fix against the truth at its validity time."""
    from navfuse.aiding.fix import fix_position_ne

    if not fixes:
        return np.zeros(0), np.zeros(0, bool)
    t = np.array([f.t for f in fixes])
    tr = flight.truth
    true_ne = np.stack([np.interp(t, tr["t"], tr["p_ned"][:, i]) for i in range(2)], axis=1)
    ne = np.array([fix_position_ne(f, flight.origin) for f in fixes])
    flags = np.array([bool(f.provenance.truth_outlier) for f in fixes])
    return np.hypot(*(ne - true_ne).T), flags


def gating_scores(fixes: list["Fix"], aid_log: list["AidStatus"]) -> dict[str, float]:
    """Outlier rejection and inlier acceptance, matching aid-log fix entries to fixes by validity time."""
    from navfuse.aiding.fix import FIX_SOURCES

    decided = {round(a.t, 6): a.fused for a in aid_log if a.source in FIX_SOURCES}
    out_total = out_rej = in_total = in_acc = 0
    for f in fixes:
        if f.provenance.truth_outlier is None:
            continue
        fused = decided.get(round(f.t, 6))
        if fused is None:
            continue
        if f.provenance.truth_outlier:
            out_total += 1
            out_rej += not fused
        else:
            in_total += 1
            in_acc += fused
    return {
        "outliers": out_total, "inliers": in_total,
        "outlier_rejection_rate": out_rej / out_total if out_total else float("nan"),
        "inlier_acceptance_rate": in_acc / in_total if in_total else float("nan"),
    }


def evo_ate_rpe(traj: "Trajectory", truth: "Trajectory", rpe_delta_m: float = 100.0) -> dict[str, float]:
    """ATE (translation, m) and RPE (translation per ``rpe_delta_m`` m) with evo's metrics."""
    from evo.core import metrics as evo_metrics
    from evo.core.units import Unit

    est, ref = to_evo(traj), to_evo(truth)
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    out = {"ate_rmse_m": float(ape.get_statistic(evo_metrics.StatisticsType.rmse)),
           "ate_max_m": float(ape.get_statistic(evo_metrics.StatisticsType.max))}
    rpe = evo_metrics.RPE(evo_metrics.PoseRelation.translation_part, delta=rpe_delta_m, delta_unit=Unit.meters,
                          all_pairs=False)
    try:
        rpe.process_data((ref, est))
        out["rpe_rmse_m"] = float(rpe.get_statistic(evo_metrics.StatisticsType.rmse))
        out["rpe_delta_m"] = rpe_delta_m
    except Exception as err:  # evo raises its own MetricsException for too-short paths
        out["rpe_rmse_m"] = float("nan")
        out["rpe_error"] = str(err)
    return out


def to_evo(traj: "Trajectory"):
    """An evo ``PoseTrajectory3D`` (positions NED m, quaternion w-x-y-z, timestamps s)."""
    from evo.core.trajectory import PoseTrajectory3D

    q = np.asarray(traj.q_nb, dtype=float)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    return PoseTrajectory3D(positions_xyz=np.asarray(traj.p_ned, float), orientations_quat_wxyz=q,
                            timestamps=np.asarray(traj.t, float))


def _trajectory_block(t, err_h, err_v, since_fix, p_true, horizon: float) -> dict[str, float]:
    flown = distance_flown(p_true)
    return {
        "horizontal_rmse_m": rmse(err_h), "horizontal_max_m": _max(err_h),
        "vertical_rmse_m": rmse(err_v), "vertical_max_m": _max(err_v),
        "final_horizontal_m": float(err_h[-1]) if len(err_h) else float("nan"),
        "drift_pct_of_distance": 100.0 * float(err_h[-1]) / flown if flown > 0 and len(err_h) else float("nan"),
        "distance_flown_m": flown,
        **{f"error_after_{int(s)}s_without_fixes_m": error_after_without_fixes(t, err_h, since_fix, s)
           for s in (10.0, 30.0, 60.0) if s <= horizon},
    }


def study_metrics(result: "StudyResult") -> dict[str, Any]:
    """All metrics of one study as a JSON-ready dict (sections ``fused``, ``imu_only``, ``fixes``, ``gating``,
    ``consistency``, ``estimator``)."""
    t0 = result.denied_from_s
    f, tr, dr = result.fused, result.truth, result.imu_only
    m = f.t >= t0
    from navfuse.aiding.fix import FIX_SOURCES

    fused_fix_t = np.array([a.t for a in result.aid_log if a.source in FIX_SOURCES and a.fused])
    since = time_since_fix(f.t, fused_fix_t, t0)
    eh, ev = horizontal_vertical_error(f.p_ned, tr.p_ned)
    dh, dv = horizontal_vertical_error(dr.p_ned, tr.p_ned)
    horizon = float(f.t[-1] - t0) if len(f.t) else 0.0
    fused = _trajectory_block(f.t[m], eh[m], ev[m], since[m], tr.p_ned[m], horizon)
    from navfuse.runner import Trajectory

    sel = lambda x: Trajectory(x.t[m], x.p_ned[m], x.v_ned[m], x.q_nb[m], x.cov[m])  # noqa: E731
    fused.update(evo_ate_rpe(sel(f), sel(tr)))
    since_dr = f.t[m] - t0
    imu_only = _trajectory_block(f.t[m], dh[m], dv[m], since_dr, tr.p_ned[m], horizon)
    fe, outl = fix_errors(result.fixes, result.flight)
    fixes = {
        "count": int(len(fe)), "horizontal_rmse_m": rmse(fe), "horizontal_max_m": _max(fe),
        "inlier_horizontal_rmse_m": rmse(fe[~outl]) if len(fe) else float("nan"),
        "outlier_fraction": float(np.mean(outl)) if len(outl) else float("nan"),
    }
    nees, lo, hi, in_band = nees_series(result)
    return {
        "denied_from_s": t0,
        "fused": fused,
        "imu_only": imu_only,
        "fixes": fixes,
        "gating": gating_scores(result.fixes, result.aid_log),
        "consistency": {"nees_dof": NEES_DOF, "nees_band": [lo, hi], "nees_in_band_fraction": in_band,
                        "nees_mean": float(np.mean(nees[1])) if len(nees[1]) else float("nan"),
                        # what the filter expected: √mean(σ_n² + σ_e²), to set against horizontal_rmse_m
                        "predicted_horizontal_rms_m": float(np.sqrt(np.mean(f.cov[m, 0, 0] + f.cov[m, 1, 1])))
                        if np.any(m) else float("nan")},
        "estimator": {"counters": dict(result.counters), "reset_counter": int(result.reset_counter),
                      "events": [{"t": e.t, "kind": e.kind, "detail": e.detail} for e in result.events]},
    }


def nees_series(result: "StudyResult", rate_hz: float = 1.0) -> tuple[tuple[np.ndarray, np.ndarray], float, float, float]:
    """((t, NEES) at ``rate_hz`` over the denied part, band low, band high, in-band fraction)."""
    f, tr = result.fused, result.truth
    m = f.t >= result.denied_from_s
    t = f.t[m]
    if len(t) == 0:
        lo, hi = nees_band()
        return (t, t), lo, hi, float("nan")
    step = max(1, int(round(1.0 / (rate_hz * np.median(np.diff(f.t))))) if len(f.t) > 1 else 1)
    idx = np.flatnonzero(m)[::step]
    nees = position_nees(f.p_ned[idx], tr.p_ned[idx], f.cov[idx])
    lo, hi = nees_band()
    return (f.t[idx], nees), lo, hi, float(np.mean((nees >= lo) & (nees <= hi)))
