"""CVGL as a navigation sensor, end to end: frames along flights over a held-out area →
fixes, scored against the truth. Prints JSON (and writes it with ``--out``).

World: the procedural city (``--world-seed``). The **test area** (``--area-m`` square,
centred at bearing 315°, 1.1 km from the origin — inside the pairs generator's test
sector, never used in training) holds the gallery the frames are localized in; the
**validation area** (bearing 225°, the validation sector) gives the frames the confidence
calibration is fitted on. Flights: straight legs at 33 m/s, one frame a second
(``--frames-per-flight``), AGL U(150, 300) m and gimbal pitch U(0, 30)° per leg, any
heading, roll/pitch N(0, 3°)/N(0, 2°). The estimate each frame is rectified and searched
with is the truth plus errors as a flying filter has them: position σ U(5, 20) m per
leg (``--wide-prior-fraction`` of the legs σ 100 m: where wrong matches can happen),
roll/pitch σ 0.5°, yaw σ 2°, height 2 %. Per frame: the drone capture with effects
(rendered by the fix source: ``render_ms_per_frame_in_flight`` includes world
generation), then rectify + descriptor + prior search + registration (``ms_per_fix``).
``--global-fraction`` of the test legs are searched over the whole gallery (lost); the validation
legs (``--calibration-wide-fraction``, ``--calibration-global-fraction``) have more wide priors and
global searches: the wrong matches the calibration must see to be fitted. ``--stage`` / ``--part`` /
``--records`` split the frames over parallel processes; ``--validation-records`` / ``--test-records``
merge them; ``--save-calibration`` writes the fitted :class:`mgs2net.calibration.FixCalibration`
with the default chosen by measurement (the calibration that meets both ECE ≤ 0.05 and outliers
passed ≤ 0.02).

Keys (issue "CVGL as a navigation sensor", acceptance benchmark):
``recall_at_1_global`` / ``recall_at_1_prior`` (prior σ 50 m around the estimate's
predicted ground point), ``strict`` (top-1 = the tile nearest the true ground point) and
``lenient`` (top-1 centre within one grid spacing, Chebyshev, of the true point);
``ground_point_error_m_median``, ``fix_error_m_median`` / ``_p95`` (drone position with
the estimate's attitude), ``within_5m_fraction`` (fix error), ``heading_error_deg_median``;
``confidence_ece`` (held-out area, calibration fitted on the validation area; a fix is
correct when its ground point is within ``--correct-m`` of the truth) of the default calibration
beside ``_margin_only`` (top-1/top-2), ``_margin_non_neighbour`` and ``_with_registration``, ``outlier_passed_fraction`` (fixes wrong by more
than ``--correct-m`` that reach the estimator with confidence > 0.5, over all fixes);
``ms_per_fix``; the 100,000-tile synthetic index (``ms_per_query``, ``recall_vs_exact``,
``index_memory_mb``, with exact search as the baseline measured in the same run).
Figures (``--figures DIR``): the reliability diagram, a grid of queries with their top-5
tiles (green: right, red: wrong, the paper's Fig. 4) and the MGS-F mask (Fig. 3).

    python benchmarks/cvgl_fixes.py --model shipped --frames 500 --out cvgl_fixes.json --figures figs/
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np

TEST_BEARING_DEG, VAL_BEARING_DEG, AREA_RADIUS_M = 315.0, 225.0, 1100.0


def load_model(spec: str):
    """(model, description). ``shipped``, a checkpoint path, or ``random:PRESET`` (untrained)."""
    import torch

    if spec.startswith("random:"):
        from mgs2net.model.net import MGS2Net
        from mgs2net.model.presets import get_preset

        with torch.random.fork_rng():
            torch.manual_seed(0)
            model = MGS2Net(get_preset(spec.split(":", 1)[1])[0]).eval()
        return model, {"model": spec, "trained": False}
    from navfuse.fixsources.cvgl import load_model_spec

    model, _, data = load_model_spec(spec)
    return model.eval(), {"model": spec, "trained": True, "preset": model.config.preset, "variant": model.config.variant,
                          "data_settings": data.to_dict() if data is not None and hasattr(data, "to_dict") else None}


def area_config(bearing_deg: float, side_m: float, tile_px: int):
    from sim.world.gallery import GalleryConfig

    b = np.radians(bearing_deg)
    n, e = AREA_RADIUS_M * np.cos(b), AREA_RADIUS_M * np.sin(b)
    h = side_m / 2
    return GalleryConfig(north_min_m=n - h, north_max_m=n + h, east_min_m=e - h, east_max_m=e + h,
                         tile_size_m=200.0, overlap=0.5, image_px=tile_px)


def flights(rng, area, n_frames: int, per_flight: int, wide_fraction: float, global_fraction: float = 0.0):
    """Truth samples + estimate errors, leg by leg (a leg stays ≥ 180 m inside the area,
    so the ground point ahead of a 30° camera at 300 m stays in the gallery)."""
    from navfuse.records import TRUTH_DTYPE
    from sim.camera.model import euler_to_rot

    from scipy.spatial.transform import Rotation

    legs = []
    while sum(len(leg["truth"]) for leg in legs) < n_frames:
        m = 180.0
        n_lo, n_hi, e_lo, e_hi = area.north_min_m + m, area.north_max_m - m, area.east_min_m + m, area.east_max_m - m
        heading = rng.uniform(0, 2 * np.pi)
        start = np.array([rng.uniform(n_lo, n_hi), rng.uniform(e_lo, e_hi)])
        step = 33.0 * np.array([np.cos(heading), np.sin(heading)])
        k = min(per_flight, n_frames - sum(len(leg["truth"]) for leg in legs))
        pts = start + np.arange(k)[:, None] * step
        inside = (pts[:, 0] > n_lo - m / 2) & (pts[:, 0] < n_hi + m / 2) & (pts[:, 1] > e_lo - m / 2) & (pts[:, 1] < e_hi + m / 2)
        if not inside.all():
            continue
        alt, pitch = rng.uniform(150, 300), rng.uniform(0, 30)
        wide = rng.uniform() < wide_fraction
        lost = rng.uniform() < global_fraction
        sigma_p = 100.0 if wide else rng.uniform(5, 20)
        truth = np.zeros(k, TRUTH_DTYPE)
        est = []
        for i in range(k):
            yaw = heading + rng.normal(0, np.radians(2))
            R = euler_to_rot(rng.normal(0, np.radians(3)), rng.normal(0, np.radians(2)), yaw)
            q = Rotation.from_matrix(R).as_quat()  # x, y, z, w
            truth[i]["t"] = float(len(legs) * 1000 + i)
            truth[i]["p_ned"] = (pts[i, 0], pts[i, 1], -alt)
            truth[i]["q_nb"] = (q[3], q[0], q[1], q[2])
            truth[i]["omega_ib_b"] = rng.normal(0, 0.05, 3)
            truth[i]["h_agl_m"] = alt
            est.append({"dp": np.array([rng.normal(0, sigma_p), rng.normal(0, sigma_p), -alt * rng.normal(0, 0.02)]),
                        "dtheta": np.array([rng.normal(0, np.radians(0.5)), rng.normal(0, np.radians(0.5)), rng.normal(0, np.radians(2.0))])})
        legs.append({"truth": truth, "errors": est, "alt": alt, "pitch_deg": pitch, "sigma_p": sigma_p, "wide": wide, "global": lost})
    return legs


def estimate_of(truth, err, sigma_p, origin):
    from scipy.spatial.transform import Rotation

    from navfuse.records import NavEstimate

    qt = truth["q_nb"]
    R = Rotation.from_rotvec(err["dtheta"]) * Rotation.from_quat([qt[1], qt[2], qt[3], qt[0]])
    q = R.as_quat()
    cov = np.diag([sigma_p**2, sigma_p**2, (0.02 * truth["h_agl_m"]) ** 2] + [0.25] * 3
                  + [np.radians(0.5) ** 2] * 2 + [np.radians(2.0) ** 2] + [1e-4] * 6)
    return NavEstimate(t=float(truth["t"]), origin=origin, p_ned=truth["p_ned"] + err["dp"], v_ned=np.zeros(3),
                       q_nb=np.array([q[3], q[0], q[1], q[2]]), b_a=np.zeros(3), b_g=np.zeros(3), cov=cov)


def run_area(model, city, area, legs, args, cache, label: str, keep_views: int = 0):
    """Every frame of every leg through the fix source; one record per frame."""
    from mgs2net.localize import FrameLocalizer, LocalizerConfig, build_area_gallery
    from navfuse.fixsources.cvgl import CvglFixSource, CvglSourceConfig
    from sim.camera.model import CameraConfig

    gallery, geomap = build_area_gallery(model, city, area, cache, map_margin_m=260.0)
    localizer = FrameLocalizer(model, gallery, geomap, LocalizerConfig())
    records, views = [], []
    for leg in legs:
        cfg = CvglSourceConfig(model="given", camera=CameraConfig(gimbal_pitch_deg=leg["pitch_deg"]), seed=args.seed)
        src = CvglFixSource(cfg, city, localizer)
        for truth, err in zip(leg["truth"], leg["errors"]):
            est = estimate_of(truth, err, leg["sigma_p"], city.origin)
            t0, c0 = time.perf_counter(), time.process_time()
            rgb, depth, _ = src.render(float(truth["t"]), truth)
            render_ms = 1e3 * (time.perf_counter() - t0)
            render_cpu_ms = 1e3 * (time.process_time() - c0)
            out = src.measure(float(truth["t"]), rgb, depth, est, city.origin, truth, render_ms, global_search=leg.get("global", False))
            res = src.last_result
            rec = {"reason": out.reason, "wide": leg["wide"] or leg.get("global", False), "global_search": leg.get("global", False), "sigma_p": leg["sigma_p"], "alt": leg["alt"], "pitch_deg": leg["pitch_deg"],
                   "render_ms": render_ms, "render_cpu_ms": render_cpu_ms, **{k: out.details.get(k) for k in (
                       "truth_ground_error_m", "truth_fix_error_m", "truth_yaw_error_deg", "margin_non_neighbour", "margin_top2",
                       "registration_score", "registration_sharpness", "registration_second_peak", "search_mode", "truth_ground_ne_m",
                       "predicted_ground_ne_m", "ecc_converged", "prior_mahalanobis2")},
                   "ms": out.details.get("ms", {}), "confidence_reported": None if out.fix is None else out.fix.confidence}
            if res is not None and res.cov_ne_m2 is not None and rec["truth_ground_ne_m"] is not None:
                e = res.ground_ne_m - np.asarray(rec["truth_ground_ne_m"])
                rec["nees"] = float(e @ np.linalg.solve(res.cov_ne_m2, e))
                rec["normalised_error"] = np.linalg.solve(np.linalg.cholesky(res.cov_ne_m2), e).tolist()
                rec["sigma_m"] = float(np.sqrt(np.trace(res.cov_ne_m2) / 2))
            if res is not None and res.descriptor is not None and rec["truth_ground_ne_m"] is not None:
                rec.update(retrieval(localizer, res.descriptor, np.asarray(rec["truth_ground_ne_m"]),
                                     np.asarray(out.details["predicted_ground_ne_m"])))
                if len(views) < keep_views and res.descriptor is not None:
                    views.append({"rgb": rgb, "depth": depth, "truth": truth, "est": est, "camera": cfg.camera,
                                  "top5": rec["global_top5"], "right": rec["global_top5_right"]})
            records.append(rec)
        print(f"[{label}] {len(records)} frames", flush=True)
        if getattr(args, "records", None):  # after every leg: a stopped run keeps what it measured
            _emit({label: records}, args.records + ".partial", quiet=True)
    return records, gallery, geomap, localizer, views


def retrieval(localizer, desc, truth_ne, predicted_ne) -> dict:
    g = localizer.gallery
    d = g.centres_ne_m - truth_ne[None]
    nearest = int(np.argmin(np.hypot(*d.T)))
    cheb = np.max(np.abs(d), axis=1)
    out = {}
    for mode, (sims, rows) in {"global": localizer.candidates(desc, None, None)[1:],
                               "prior": localizer.candidates(desc, predicted_ne, 50.0)[1:]}.items():
        top = int(rows[0]) if len(rows) else -1
        out[f"{mode}_strict"] = top == nearest
        out[f"{mode}_lenient"] = top >= 0 and bool(cheb[top] <= g.stride_m)
        if mode == "global":
            out["global_top5"] = [g.tile_ids[int(r)] for r in rows[:5]]
            out["global_top5_right"] = [bool(cheb[int(r)] <= g.stride_m) for r in rows[:5]]
    return out


def auc(score, label) -> float | None:
    """Area under the ROC curve (Mann–Whitney): P(score of a right one > a wrong one)."""
    s, y = np.asarray(score, float), np.asarray(label, bool)
    if y.all() or (~y).all():
        return None
    from scipy.stats import rankdata

    r = rankdata(s)
    n1, n0 = y.sum(), (~y).sum()
    return float((r[y].sum() - n1 * (n1 + 1) / 2) / (n1 * n0))


def index_benchmark(n: int, dim: int, n_queries: int, seed: int) -> dict:
    """Synthetic clustered unit descriptors (1,000 clusters, a tile's neighbours share one);
    queries are gallery descriptors plus noise. Exact search is the baseline."""
    from mgs2net.index import GalleryIndex

    rng = np.random.default_rng(seed)
    centres = rng.standard_normal((1000, dim)).astype(np.float32)
    x = centres[rng.integers(0, 1000, n)] + 0.8 * rng.standard_normal((n, dim)).astype(np.float32)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    pick = rng.choice(n, n_queries, replace=False)
    q = x[pick] + 0.5 / np.sqrt(dim) * rng.standard_normal((n_queries, dim)).astype(np.float32) * 4
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    keys = [str(i) for i in range(n)]
    out = {"tiles": n, "dim": dim, "queries": n_queries, "exact_float32_mb": n * dim * 4 / 1e6}
    exact = GalleryIndex(x, keys, "exact")
    t0 = time.perf_counter()
    _, ex_ids = exact.search_ids(q, 10)
    out["exact_ms_per_query"] = 1e3 * (time.perf_counter() - t0) / n_queries
    c0, t0 = time.process_time(), time.perf_counter()
    ivf = GalleryIndex(x, keys, "ivfpq", keep_descriptors=False, seed=seed)
    out["ivfpq_build_s"] = time.perf_counter() - t0
    out["ivfpq_build_cpu_s"] = time.process_time() - c0
    del exact
    t0 = time.perf_counter()
    _, iv_ids = ivf.search_ids(q, 10)
    out["ms_per_query"] = 1e3 * (time.perf_counter() - t0) / n_queries
    out["recall_vs_exact"] = float(np.mean(iv_ids[:, 0] == ex_ids[:, 0]))
    out["recall_at_10_vs_exact"] = float(np.mean([len(set(a) & set(b)) / 10 for a, b in zip(iv_ids, ex_ids)]))
    out["index_memory_mb"] = ivf.memory_mb()
    out["speedup_vs_exact"] = out["exact_ms_per_query"] / out["ms_per_query"]
    out["kind"] = "IVF-PQ (sqrt(N) lists, 64-byte PQ, nprobe 16) re-ranked on 8-bit SQ (k_factor 16)"
    return out


def summarise(test, cal_records, args) -> dict:
    from mgs2net.calibration import ConfidenceCalibration, reliability
    from mgs2net.localize import RegistrationAwareCalibration

    def fixes(recs):
        return [r for r in recs if r["reason"] == "" and r["truth_ground_error_m"] is not None]

    def correct(recs):
        return np.array([r["truth_ground_error_m"] <= args.correct_m for r in recs])

    out = {}
    for mode in ("global", "prior"):
        for kind in ("strict", "lenient"):
            vals = [r[f"{mode}_{kind}"] for r in test if f"{mode}_{kind}" in r]
            out.setdefault(f"recall_at_1_{mode}", {})[kind] = float(np.mean(vals)) if vals else None
    fx = fixes(test)
    narrow = [r for r in fx if not r["wide"]]
    out["frames"] = len(test)
    out["fixes"] = len(fx)
    out["fix_rate"] = len(fx) / max(len(test), 1)
    out["reasons"] = {k: sum(1 for r in test if r["reason"] == k) for k in sorted({r["reason"] for r in test})}
    if fx:
        ge = np.array([r["truth_ground_error_m"] for r in fx])
        fe = np.array([r["truth_fix_error_m"] for r in fx])
        he = np.abs([r["truth_yaw_error_deg"] for r in fx if r["truth_yaw_error_deg"] is not None])
        ok = ge <= args.correct_m
        out.update(ground_point_error_m_median=float(np.median(ge)), ground_point_error_m_p90=float(np.percentile(ge, 90)),
                   fix_error_m_median=float(np.median(fe)), fix_error_m_p95=float(np.percentile(fe, 95)),
                   within_5m_fraction=float(np.mean(fe <= 5.0)), heading_error_deg_median=float(np.median(he)),
                   heading_error_deg_p90=float(np.percentile(he, 90)), wrong_fixes=int((~ok).sum()),
                   ground_point_error_m_median_correct=float(np.median(ge[ok])) if ok.any() else None,
                   nees_median_correct=float(np.median([r["nees"] for r, c in zip(fx, ok) if c and "nees" in r])) if ok.any() else None)
        z = np.array([r["normalised_error"] for r, c in zip(fx, ok) if c and r.get("normalised_error") is not None]).reshape(-1)
        if z.size:
            nees_c = np.array([r["nees"] for r, c in zip(fx, ok) if c and "nees" in r])
            out["ground_point_covariance"] = {
                "note": "right fixes: error whitened by the fix's covariance (unit spread when honest); NEES 2-dof median 1.39, 95 % <= 5.99",
                "normalised_error_robust_sd": float(1.4826 * np.median(np.abs(z))), "normalised_error_sd": float(z.std()),
                "nees_median": float(np.median(nees_c)), "nees_within_95_fraction": float(np.mean(nees_c <= 5.991)),
                "sigma_m_median": float(np.median([r["sigma_m"] for r, c in zip(fx, ok) if c and r.get("sigma_m") is not None]))}
        if narrow:
            gn = np.array([r["truth_ground_error_m"] for r in narrow])
            out["narrow_prior"] = {"fixes": len(narrow), "ground_point_error_m_median": float(np.median(gn)),
                                   "within_5m_fraction": float(np.mean([r["truth_fix_error_m"] <= 5 for r in narrow])),
                                   "wrong_fixes": int(np.sum(gn > args.correct_m))}
    # confidence: fitted on the validation area, scored on the test area
    cf = fixes(cal_records)
    yc = correct(cf) if cf else np.zeros(0, bool)
    if cf and fx and 0 < yc.sum() < len(yc):
        y = correct(fx)
        cal_nn = ConfidenceCalibration.fit([r["margin_non_neighbour"] for r in cf], yc)
        cal2 = ConfidenceCalibration.fit([r["margin_top2"] for r in cf], yc)
        reg = RegistrationAwareCalibration.fit([r["margin_top2"] for r in cf], [r["registration_score"] for r in cf],
                                               [r["registration_sharpness"] for r in cf], yc, margin_kind="top2")
        conf = {"margin_only": cal2([r["margin_top2"] for r in fx]),
                "margin_non_neighbour": cal_nn([r["margin_non_neighbour"] for r in fx]),
                "with_registration": reg.probability([r["margin_top2"] for r in fx], [r["registration_score"] for r in fx],
                                                     [r["registration_sharpness"] for r in fx])}
        rel = {k: reliability(np.asarray(v, float), y) for k, v in conf.items()}
        passed = {k: float(np.mean((~y) & (np.asarray(v) > 0.5))) for k, v in conf.items()}
        # the default: the one that meets both targets (ECE <= 0.05, outliers passed <= 0.02); else the lower sum
        meets = {k: rel[k]["ece"] <= 0.05 and passed[k] <= 0.02 for k in ("margin_only", "with_registration")}
        if meets["with_registration"] != meets["margin_only"]:
            default = "with_registration" if meets["with_registration"] else "margin_only"
        else:
            default = min(("with_registration", "margin_only"), key=lambda k: rel[k]["ece"] + passed[k])
        out["confidence_calibration_default"] = default
        out["confidence_ece"] = rel[default]["ece"]
        out["outlier_passed_fraction"] = passed[default]
        for k in conf:
            out[f"confidence_ece_{k}"] = rel[k]["ece"]
            out[f"outlier_passed_fraction_{k}"] = passed[k]
            out[f"confidence_brier_{k}"] = rel[k]["brier"]
        out["calibration"] = {"fitted_on": "validation area", "fixes": len(cf), "wrong_fixes": int((~yc).sum()),
                              "correct_fraction": float(yc.mean()), "margin_only_top2": cal2.to_dict(),
                              "margin_only_non_neighbour": cal_nn.to_dict(), "with_registration": reg.to_dict()}
        out["_fix_calibration"] = (cal2, reg, default, len(cf), int((~yc).sum()))
        out["_reliability"] = {{"margin_only": "margin only (top-1 - top-2)", "margin_non_neighbour": "margin vs best non-neighbour",
                                "with_registration": "margin + registration"}[k]: v for k, v in rel.items()}
    else:
        out["confidence_ece"] = None
        out["outlier_passed_fraction"] = None
        out["calibration"] = {"fitted_on": "validation area", "fixes": len(cf), "note": "needs right and wrong fixes to fit"}
    cf = cf or []
    # separation (AUC) of right/wrong by each margin: fixes (ground point) and global retrieval (lenient top-1)
    sep = {}
    allrec = [r for r in test + cal_records if r.get("margin_non_neighbour") is not None]
    if fx:
        sep["fix_correct"] = {m: auc([r[m] for r in fx + cf], correct(fx + cf)) for m in ("margin_non_neighbour", "margin_top2", "registration_score", "registration_sharpness")}
    out["separation_auc"] = sep
    del allrec
    stage = {}
    for key in ("rectify", "descriptor", "search", "registration", "total", "rectify_cpu", "descriptor_cpu", "search_cpu",
                "registration_cpu", "total_cpu"):
        v = [r["ms"][key] for r in test if key in r["ms"]]
        if v:
            stage[key] = {"median": float(np.median(v)), "mean": float(np.mean(v))}
    out["ms_per_fix"] = stage.get("total_cpu", {}).get("median")  # CPU time: what the fix costs, less sensitive to other load
    out["ms_per_fix_wall"] = stage.get("total", {}).get("median")
    out["ms_per_fix_cpu"] = stage.get("total_cpu", {}).get("median")
    out["ms_per_fix_cpu_mean"] = stage.get("total_cpu", {}).get("mean")
    out["render_cpu_ms_per_frame_in_flight"] = float(np.mean([r["render_cpu_ms"] for r in test]))
    out["ms_per_fix_stages"] = stage
    out["render_ms_per_frame_in_flight"] = float(np.mean([r["render_ms"] for r in test]))
    out["render_ms_per_frame_median"] = float(np.median([r["render_ms"] for r in test]))
    return out


def figures(out_dir, rel, views, localizer, gallery_dir, model):
    from pathlib import Path

    from matplotlib.figure import Figure

    from mgs2net.calibration import plot_reliability

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {}
    if rel:
        paths["reliability"] = str(plot_reliability(rel, out_dir / "cvgl_reliability.png", "CVGL fix confidence, held-out area"))
    if views:
        import cv2

        from mgs2net.localize import centre_ground_point, rectify
        from sim.camera.model import camera_pose
        from sim.world.georef import GroundWindow

        tiles = {p.stem: p for p in Path(gallery_dir).glob("tiles-*/tiles/*.jpg")}
        n = len(views)
        fig = Figure(figsize=(12, 2.2 * n))
        axes = fig.subplots(n, 6, squeeze=False)
        masks = []
        for i, v in enumerate(views):
            pose = camera_pose(v["est"].p_ned, v["est"].q_nb, v["camera"])
            c = centre_ground_point(pose, 0.0)
            win = GroundWindow.centred(localizer.geomap.window.origin, c[0], c[1], localizer.gallery.tile_size_m, localizer.gsd_m)
            view, _, vdepth = rectify(v["rgb"], v["depth"], pose, win, 0.0)
            masks.append((view, vdepth))
            axes[i, 0].imshow(view)
            axes[i, 0].set_title("query (rectified)", fontsize=7)
            for j, (tid, right) in enumerate(zip(v["top5"], v["right"])):
                ax = axes[i, j + 1]
                if tid in tiles:
                    ax.imshow(cv2.imread(str(tiles[tid]))[..., ::-1])
                for side in ax.spines.values():
                    side.set_edgecolor("green" if right else "red")
                    side.set_linewidth(4)
                ax.set_title(f"top-{j + 1} {tid}", fontsize=7)
        for ax in axes.ravel():
            ax.set_xticks([])
            ax.set_yticks([])
        fig.tight_layout()
        fig.savefig(out_dir / "cvgl_top5.png", dpi=80)
        paths["top5_grid"] = str(out_dir / "cvgl_top5.png")
        paths.update(mgsf_figure(out_dir, masks[:4], model))
    return paths


def mgsf_figure(out_dir, views, model) -> dict:
    """Query, its depth and the MGS-F geometric mask M_geo (paper Fig. 3) of a few queries."""
    import torch
    from matplotlib.figure import Figure

    from mgs2net.data.common import resize_depth
    from mgs2net.localize import image_tensor

    if getattr(model, "mgs_f", None) is None:
        return {"mgsf_masks": "model variant has no MGS-F"}
    size = model.config.img_size_test
    fig = Figure(figsize=(7, 2.3 * len(views)))
    axes = fig.subplots(len(views), 3, squeeze=False)
    for i, (view, depth) in enumerate(views):
        with torch.no_grad():
            out = model.eval()(image_tensor(view, size)[None], resize_depth(depth, size)[None])
        axes[i, 0].imshow(view)
        axes[i, 1].imshow(depth, cmap="viridis")
        axes[i, 2].imshow(view)
        m = out.m_geo[0, 0].numpy()
        axes[i, 2].imshow(m, cmap="magma", alpha=0.6, extent=(0, view.shape[1], view.shape[0], 0))
        for ax, t in zip(axes[i], ("query", "depth", "M_geo (MGS-F)")):
            ax.set_title(t, fontsize=8)
            ax.set_xticks([])
            ax.set_yticks([])
    fig.tight_layout()
    fig.savefig(out_dir / "cvgl_mgsf_masks.png", dpi=90)
    return {"mgsf_masks": str(out_dir / "cvgl_mgsf_masks.png")}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="shipped", help="shipped | checkpoint path | random:PRESET (untrained)")
    parser.add_argument("--frames", type=int, default=500, help="test-area frames (the issue's spec: 500)")
    parser.add_argument("--calibration-frames", type=int, default=200, help="validation-area frames for the calibration")
    parser.add_argument("--frames-per-flight", type=int, default=10)
    parser.add_argument("--wide-prior-fraction", type=float, default=0.2)
    parser.add_argument("--global-fraction", type=float, default=0.2, help="test legs searched over the whole gallery (lost)")
    parser.add_argument("--calibration-wide-fraction", type=float, default=0.3, help="validation legs with a 100 m prior")
    parser.add_argument("--calibration-global-fraction", type=float, default=0.5,
                        help="validation legs searched over the whole gallery: where wrong matches happen to calibrate on")
    parser.add_argument("--stage", choices=("all", "validation", "test"), default="all",
                        help="validation / test: run only that area's frames and write them with --records (no summary)")
    parser.add_argument("--part", default="0/1", help="K/N: only every N-th leg from the K-th (parallel processes; merge "
                                                      "their --records with --validation-records / --test-records A,B,...)")
    parser.add_argument("--records", default=None, help="write the per-frame records (JSON) here")
    parser.add_argument("--validation-records", default=None, help="read the validation frames' records (files, comma-separated) instead of running them")
    parser.add_argument("--test-records", default=None, help="read the test frames' records (files, comma-separated) instead of running them")
    parser.add_argument("--save-calibration", default=None, help="write the fitted FixCalibration (JSON) here")
    parser.add_argument("--correct-m", type=float, default=10.0, help="a fix is right when its ground point is this close")
    parser.add_argument("--area-m", type=float, default=800.0)
    parser.add_argument("--tile-px", type=int, default=256)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--world-seed", type=int, default=0)
    parser.add_argument("--index-tiles", type=int, default=100_000)
    parser.add_argument("--index-dim", type=int, default=0, help="synthetic descriptor dims (0: the model's)")
    parser.add_argument("--index-queries", type=int, default=200)
    parser.add_argument("--only-index", action="store_true", help="only the synthetic large-index part")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--cache", default="out/cvgl_bench_cache")
    parser.add_argument("--figures", default=None)
    parser.add_argument("--views", type=int, default=6, help="queries in the top-5 figure")
    parser.add_argument("--out", default=None)
    args = parser.parse_args()

    import torch

    torch.set_num_threads(args.threads)
    from sim.world.sources import make_source

    t_start, load_start = time.perf_counter(), list(os.getloadavg())
    model, model_info = load_model(args.model)
    if args.only_index:
        dim = args.index_dim or int(model.config.descriptor_dim)
        result = {"benchmark": "cvgl_fixes (large index only)", "seed": args.seed, **model_info,
                  "large_index": index_benchmark(args.index_tiles, dim, args.index_queries, args.seed),
                  "machine": {"cpus": os.cpu_count(), "load_average_end": list(os.getloadavg())},
                  "wall_s": time.perf_counter() - t_start}
        _emit(result, args.out)
        return
    city = make_source("procedural", seed=args.world_seed)
    rng = np.random.default_rng(args.seed)
    test_area = area_config(TEST_BEARING_DEG, args.area_m, args.tile_px)
    val_area = area_config(VAL_BEARING_DEG, args.area_m, args.tile_px)
    cal_legs = flights(np.random.default_rng([args.seed, 1]), val_area, args.calibration_frames, args.frames_per_flight,
                       args.calibration_wide_fraction, args.calibration_global_fraction)
    test_legs = flights(rng, test_area, args.frames, args.frames_per_flight, args.wide_prior_fraction, args.global_fraction)
    k_part, n_parts = (int(v) for v in args.part.split("/"))
    if not 0 <= k_part < n_parts:
        parser.error(f"--part {args.part}: expected K/N with 0 <= K < N")
    cal_legs, test_legs = cal_legs[k_part::n_parts], test_legs[k_part::n_parts]
    cal_records, test_records, views, localizer, gallery = [], [], [], None, None
    if args.validation_records:
        cal_records = [r for path in args.validation_records.split(",") for r in json.loads(open(path).read())["validation"]]
    elif args.stage in ("all", "validation") and args.calibration_frames:
        cal_records = run_area(model, city, val_area, cal_legs, args, args.cache, "validation")[0]
    if args.test_records:
        test_records = [r for path in args.test_records.split(",") for r in json.loads(open(path).read())["test"]]
    elif args.stage in ("all", "test"):
        test_records, gallery, geomap, localizer, views = run_area(model, city, test_area, test_legs, args, args.cache, "test", args.views)
    if args.records:
        _emit({"validation": cal_records, "test": test_records}, args.records, quiet=True)
    if args.stage != "all" and not (args.validation_records or args.test_records):
        if args.figures and views:
            figures(args.figures, None, views, localizer, args.cache, model)
        return
    if gallery is None:
        from mgs2net.localize import FrameLocalizer, build_area_gallery

        gallery, geomap = build_area_gallery(model, city, test_area, args.cache, map_margin_m=260.0)
        localizer = FrameLocalizer(model, gallery, geomap)
    result = {"benchmark": "cvgl_fixes", "seed": args.seed, "world_seed": args.world_seed, **model_info,
              "test_area_ne_m": [test_area.north_min_m, test_area.north_max_m, test_area.east_min_m, test_area.east_max_m],
              "validation_area_ne_m": [val_area.north_min_m, val_area.north_max_m, val_area.east_min_m, val_area.east_max_m],
              "gallery_tiles": len(gallery), "gallery_gsd_m": gallery.gsd_m, "frames_requested": args.frames,
              "calibration_frames": len(cal_records), "correct_m": args.correct_m,
              "test_legs": {"wide_prior_fraction": args.wide_prior_fraction, "global_fraction": args.global_fraction},
              "validation_legs": {"wide_prior_fraction": args.calibration_wide_fraction, "global_fraction": args.calibration_global_fraction}}
    result.update(summarise(test_records, cal_records, args))
    fitted = result.pop("_fix_calibration", None)
    if args.save_calibration and fitted is not None:
        from mgs2net.calibration import FixCalibration
        from mgs2net.index import model_fingerprint

        cal2, reg, default, n_fit, n_wrong = fitted
        metrics = {k: result[k] for k in result if k.startswith(("confidence_ece", "outlier_passed_fraction"))}
        FixCalibration(cal2, reg, default, "top2", model_fingerprint(model),
                       f"benchmarks/cvgl_fixes.py validation area, world seed {args.world_seed}, seed {args.seed}: "
                       f"{n_fit} fixes ({n_wrong} wrong, > {args.correct_m} m)", metrics).save(args.save_calibration)
        result["saved_calibration"] = args.save_calibration
    rel = result.pop("_reliability", None)
    if args.index_tiles:
        dim = args.index_dim or int(model.config.descriptor_dim)
        result["large_index"] = index_benchmark(args.index_tiles, dim, args.index_queries, args.seed)
        for k in ("ms_per_query", "recall_vs_exact", "index_memory_mb"):
            result[k] = result["large_index"][k]
    if args.figures:
        result["figures"] = figures(args.figures, rel, views, localizer, args.cache, model)
    result["machine"] = {"cpus": os.cpu_count(), "torch_threads": args.threads, "platform": platform.platform(),
                         "load_average_start": load_start, "load_average_end": list(os.getloadavg())}
    result["wall_s"] = time.perf_counter() - t_start
    _emit(result, args.out)


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.bool_, np.integer, np.floating)):
        return o.item()
    return str(o)


def _emit(result: dict, out: str | None, quiet: bool = False) -> None:
    text = json.dumps(result, indent=None if quiet else 2, default=_json_default)
    if not quiet:
        print(text)
    if out:
        os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
        with open(out, "w") as f:
            f.write(text)


if __name__ == "__main__":
    main()
