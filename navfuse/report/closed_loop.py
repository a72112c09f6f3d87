"""Plots of a closed-loop run folder (see :mod:`navfuse.closed_loop`), read back from its files.

* ``ground_track.png`` — over the map imagery: truth, fused estimate, IMU-only, the route,
  fixes coloured by confidence (accepted) and marked ✕ (rejected), where GNSS was lost and
  regained;
* ``errors.png`` — fused horizontal error with its 3σ bound, IMU-only on a log scale,
  denial windows shaded;
* ``nees.png`` — position NEES with its 95 % χ²₃ band;
* ``cross_track.png`` — the truth's distance to the route (drift pushing the aircraft off its path);
* ``frames.png`` — sample camera frames beside their matched tiles, when the fix log holds them
  (a CVGL source writes ``frame_png``/``tile_png`` paths into a fix's details).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np

from navfuse import metrics as M


def _figure(figsize):
    from matplotlib.figure import Figure

    return Figure(figsize=figsize)


def _shade(ax, windows, t_end) -> None:
    for i, (a, b) in enumerate(windows):
        ax.axvspan(a, min(b, t_end), color="tab:orange", alpha=0.10, label="GNSS denied" if i == 0 else None)


def map_background(world, box_ne: tuple[float, float, float, float], gsd_m: float, max_km2: float,
                   cache_dir: Path | None = None) -> tuple[np.ndarray | None, tuple | None, str]:
    """(RGB, (east_min, east_max, north_min, north_max), note) of the map under ``box_ne``
    (north_min, north_max, east_min, east_max, m); ``None`` with the reason when it is not drawn.

    Read at ``gsd_m`` from the world's satellite variant; cached on disk by the source's
    fingerprint and the window, so runs over the same map read it once.
    """
    from sim.world.georef import GroundWindow

    n0, n1, e0, e1 = box_ne
    area_km2 = (n1 - n0) * (e1 - e0) / 1e6
    if area_km2 > max_km2:
        return None, None, f"map imagery left out: the track's box is {area_km2:.1f} km² > report.map_max_km2 = {max_km2:g}"
    ext = world.extent_ne()
    if ext is not None:
        n0, n1, e0, e1 = max(n0, ext[0]), min(n1, ext[1]), max(e0, ext[2]), min(e1, ext[3])
        if n1 <= n0 or e1 <= e0:
            return None, None, "map imagery left out: the track lies outside the map"
    win = GroundWindow.covering(world.origin, n0, n1, e0, e1, gsd_m)
    key = hashlib.sha1(f"{world.fingerprint()}|{win.north_max_m}|{win.east_min_m}|{gsd_m}|{win.width}|{win.height}".encode()).hexdigest()[:20]
    cache = (cache_dir or Path.home() / ".cache" / "navfuse" / "map_backgrounds") / f"{key}.npy"
    extent = (win.east_min_m, win.east_max_m, win.north_min_m, win.north_max_m)
    if cache.exists():
        return np.load(cache), extent, "map imagery (cached)"
    try:
        rgb = world.read(win, "satellite").rgb
    except Exception as err:  # a map that cannot answer leaves the plot without imagery, not the run without plots
        return None, None, f"map imagery left out: {err}"
    cache.parent.mkdir(parents=True, exist_ok=True)
    np.save(cache, rgb)
    return rgb, extent, "map imagery"


def corridor_background(map_path: str | Path, box_ne: tuple[float, float, float, float], gsd_m: float,
                        origin=None) -> tuple[np.ndarray | None, tuple | None, str]:
    """(RGBA, (east_min, east_max, north_min, north_max), note) of a CVGL run's registration map
    — the corridor mosaic of the gallery tiles it already built (:func:`navfuse.closed_loop.map_from_tiles`,
    saved as :meth:`mgs2net.localize.GeoMap.save`) — cropped to ``box_ne`` (north_min, north_max,
    east_min, east_max, m) and thinned to about ``gsd_m``; pixels no tile covers are transparent.
    ``None`` with the reason when the file cannot be used (missing, another origin, outside the box)."""
    path = Path(map_path)
    try:
        with np.load(path, allow_pickle=False) as f:
            n_max, e_min, g, width, height = (float(x) for x in f["window"])
            map_origin = tuple(float(x) for x in f["origin"])
            if origin is not None and not np.allclose(map_origin, (origin.lat_deg, origin.lon_deg, origin.h_m), atol=1e-9):
                return None, None, f"corridor mosaic left out: {path.name} is on another origin"
            n0, n1, e0, e1 = box_ne
            r0, r1 = max(0, int(np.floor((n_max - n1) / g))), min(int(height), int(np.ceil((n_max - n0) / g)))
            c0, c1 = max(0, int(np.floor((e0 - e_min) / g))), min(int(width), int(np.ceil((e1 - e_min) / g)))
            if r1 <= r0 or c1 <= c0:
                return None, None, "corridor mosaic left out: it lies outside the track's box"
            step = max(1, int(round(gsd_m / g)))
            rgb = f["rgb"][r0:r1:step, c0:c1:step]
            valid = f["valid"][r0:r1:step, c0:c1:step] if "valid" in f else np.ones(rgb.shape[:2], bool)
    except (OSError, KeyError, ValueError) as err:
        return None, None, f"corridor mosaic left out: {path}: {err}"
    rgba = np.dstack([rgb, np.where(valid, 255, 0).astype(np.uint8)])
    rows, cols = rgb.shape[0] * step, rgb.shape[1] * step
    extent = (e_min + c0 * g, e_min + (c0 + cols) * g, n_max - (r0 + rows) * g, n_max - r0 * g)
    return rgba, extent, f"CVGL corridor mosaic, {100.0 * float(valid.mean()):.0f} % of the box"


def plot_ground_track(est: np.ndarray, fixes: list[dict], windows, scenario, path: Path, world=None,
                      report=None, corridor_map: str | Path | None = None) -> tuple[Path, str]:
    """The ground track over the map (see module doc); returns the path and a note on the imagery.

    The world's imagery is read when the track's box is at most ``report.map_max_km2``; beyond
    that (or without a world), a CVGL run's ``corridor_map`` — the mosaic of the gallery tiles
    the run built, covering the stretch flown while denied — is drawn instead."""
    fig = _figure((8.5, 8))
    ax = fig.subplots()
    tr, fu, dr = est["truth_p_ned"], est["fused_p_ned"], est["imu_only_p_ned"]
    lo = np.minimum(tr[:, :2].min(axis=0), fu[:, :2].min(axis=0))
    hi = np.maximum(tr[:, :2].max(axis=0), fu[:, :2].max(axis=0))
    pad = 0.08 * float(np.max(hi - lo)) + 80.0
    box = (lo[0] - pad, hi[0] + pad, lo[1] - pad, hi[1] + pad)
    note = "no map"
    if world is not None and report is not None and report.map_background:
        rgb, extent, note = map_background(world, box, report.map_gsd_m, report.map_max_km2)
        if rgb is not None:
            ax.imshow(rgb, extent=extent, origin="upper", zorder=0, alpha=0.85)
    if (report is None or report.map_background) and corridor_map is not None and (world is None or "left out" in note
                                                                                   or note == "no map"):
        gsd = report.map_gsd_m if report is not None else 6.0
        rgba, extent, corridor_note = corridor_background(corridor_map, box, gsd, getattr(world, "origin", None))
        if rgba is not None:
            ax.imshow(rgba, extent=extent, origin="upper", zorder=0, alpha=0.85)
            note = corridor_note
    r = scenario.route
    route = np.array([r.start_ne_m, *r.waypoints_ne_m] + ([r.waypoints_ne_m[0]] if r.loop else []), float)
    ax.plot(route[:, 1], route[:, 0], ":", c="white", lw=2.5, zorder=1)
    ax.plot(route[:, 1], route[:, 0], ":", c="k", lw=1.0, label="route", zorder=1)
    ax.plot(dr[:, 1], dr[:, 0], "--", c="tab:gray", lw=1.0, label="IMU-only", zorder=2)
    ax.plot(tr[:, 1], tr[:, 0], "-", c="k", lw=1.6, label="truth", zorder=3)
    ax.plot(fu[:, 1], fu[:, 0], "-", c="tab:blue", lw=1.0, label="fused estimate", zorder=4)
    got = [x for x in fixes if "p_ne_m" in x and x.get("reason") != "not_delivered"]
    acc = [x for x in got if x.get("accepted")]
    rej = [x for x in got if not x.get("accepted")]
    if acc:
        ne = np.array([x["p_ne_m"] for x in acc])
        sc = ax.scatter(ne[:, 1], ne[:, 0], s=10, c=[x["confidence"] for x in acc], cmap="viridis", vmin=0, vmax=1,
                        label=f"fixes accepted ({len(acc)})", zorder=5)
        fig.colorbar(sc, ax=ax, shrink=0.6, label="fix confidence")
    if rej:
        ne = np.array([x["p_ne_m"] for x in rej])
        ax.scatter(ne[:, 1], ne[:, 0], s=22, c="tab:red", marker="x", label=f"fixes rejected ({len(rej)})", zorder=6)
    t = est["t"]
    for i, (a, b) in enumerate(windows):
        k = min(int(np.searchsorted(t, a)), len(t) - 1)
        ax.plot(tr[k, 1], tr[k, 0], "o", mfc="none", mec="tab:orange", mew=2, ms=11, zorder=7,
                label="GNSS lost" if i == 0 else None)
        if b < t[-1]:
            k = min(int(np.searchsorted(t, b)), len(t) - 1)
            ax.plot(tr[k, 1], tr[k, 0], "s", mfc="none", mec="tab:green", mew=2, ms=10, zorder=7,
                    label="GNSS back" if i == 0 else None)
    ax.set_xlim(box[2], box[3])
    ax.set_ylim(box[0], box[1])
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title(f"Ground track ({note})", fontsize=9)
    ax.legend(loc="best", fontsize=7, framealpha=0.85)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path, note


def plot_errors(est: np.ndarray, windows, path: Path) -> Path:
    t = est["t"]
    eh, _ = M.horizontal_vertical_error(est["fused_p_ned"], est["truth_p_ned"])
    dh, _ = M.horizontal_vertical_error(est["imu_only_p_ned"], est["truth_p_ned"])
    sig3 = 3.0 * np.sqrt(est["fused_var"][:, 0] + est["fused_var"][:, 1])
    m = est["denied"]
    fig = _figure((10, 7))
    a1, a2 = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [3, 2]})
    t_end = float(t[-1]) if len(t) else 0.0
    _shade(a1, windows, t_end)
    a1.fill_between(t, 0, sig3, color="tab:blue", alpha=0.15, label="3σ horizontal (√(P_nn+P_ee))")
    a1.plot(t, eh, c="tab:blue", lw=1.2, label="fused horizontal error")
    top = max(1.5 * float(np.max(np.r_[eh[m], sig3[m]])) if np.any(m) else 10.0, 10.0)
    a1.set_ylim(0, top)
    a1.set_ylabel("horizontal error (m)")
    a1.set_title(f"Horizontal error while GNSS-denied: RMSE {M.rmse(eh[m]):.2f} m, "
                 f"max {float(np.max(eh[m])) if np.any(m) else float('nan'):.2f} m", fontsize=10)
    a1.grid(alpha=0.3)
    a1.legend(loc="upper left", fontsize=8)
    _shade(a2, windows, t_end)
    a2.semilogy(t, np.maximum(eh, 1e-2), c="tab:blue", lw=1.0, label="fused")
    a2.semilogy(t, np.maximum(dh, 1e-2), "--", c="tab:gray", lw=1.0, label="IMU-only")
    a2.set_xlabel("time (s)")
    a2.set_ylabel("horizontal error (m, log)")
    a2.grid(alpha=0.3, which="both")
    a2.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def plot_nees(est: np.ndarray, windows, path: Path) -> Path:
    lo, hi = M.nees_band()
    idx = np.flatnonzero(est["denied"])
    if len(idx) > 1:
        step = max(1, int(round(1.0 / np.median(np.diff(est["t"])))))
        idx = idx[::step]
    t = est["t"][idx]
    nees = M.position_nees(est["fused_p_ned"][idx], est["truth_p_ned"][idx], est["fused_cov_p"][idx]) if len(idx) else np.zeros(0)
    frac = float(np.mean((nees >= lo) & (nees <= hi))) if len(nees) else float("nan")
    fig = _figure((10, 3.8))
    ax = fig.subplots()
    _shade(ax, windows, float(est["t"][-1]) if len(est) else 0.0)
    ax.axhspan(lo, hi, color="tab:green", alpha=0.12, label=f"95% χ²₃ band [{lo:.2f}, {hi:.2f}]")
    ax.semilogy(t, np.maximum(nees, 1e-4), ".", ms=3, c="tab:blue", label="position NEES (1 Hz)")
    ax.axhline(M.NEES_DOF, color="k", lw=0.8, ls=":", label="expected mean (3)")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("NEES")
    ax.set_title(f"Consistency while GNSS-denied: {100 * frac:.1f}% of samples inside the band", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(loc="upper left", fontsize=7, ncol=4)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def plot_cross_track(est: np.ndarray, windows, scenario, path: Path) -> Path:
    from navfuse.closed_loop import cross_track_m

    t = est["t"]
    xt = cross_track_m(est["truth_p_ned"][:, :2], scenario)
    fig = _figure((10, 3.5))
    ax = fig.subplots()
    _shade(ax, windows, float(t[-1]) if len(t) else 0.0)
    ax.plot(t, xt, c="k", lw=1.0, label="truth to route")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("cross-track (m)")
    m = est["denied"]
    ax.set_title(f"Cross-track error (distance of the aircraft to its route): RMSE while denied "
                 f"{M.rmse(xt[m]):.1f} m", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def plot_frames(fixes: list[dict], run_dir: Path, path: Path, n: int = 6) -> Path | None:
    """Sample frames with their matched tiles, from the images a CVGL source saved (None when there are none)."""
    import matplotlib.image as mpimg

    with_img = [x for x in fixes if isinstance(x.get("details"), dict) and x["details"].get("frame_png")]
    if not with_img:
        return None
    pick = [with_img[int(i)] for i in np.linspace(0, len(with_img) - 1, min(n, len(with_img)))]
    fig = _figure((2.2 * len(pick), 4.6))
    axes = np.atleast_2d(fig.subplots(2, len(pick)))
    for j, x in enumerate(pick):
        for i, key in enumerate(("frame_png", "tile_png")):
            ax = axes[i, j]
            ax.axis("off")
            p = x["details"].get(key)
            if p and (run_dir / p).exists():
                ax.imshow(mpimg.imread(run_dir / p))
        status = "accepted" if x.get("accepted") else (x.get("reason") or "rejected")
        err = x.get("truth_error_m")
        axes[0, j].set_title(f"t={x['t']:.0f} s, {status}" + (f"\n{err:.1f} m" if err is not None else ""), fontsize=7)
    axes[1, 0].set_title("matched tile", fontsize=7, loc="left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


#: Estimate rows the plots draw at most: a longer flight's estimates are drawn every k-th row
#: (the metrics are computed from every row). 20 000 rows: 33 min at the default 10 Hz.
REPORT_MAX_ROWS = 20_000

#: The keys of a ``fixes.jsonl`` line the plots read (the rest of a line stays on disk).
_PLOTTED_FIX_KEYS = ("t", "t_arrival", "p_ne_m", "confidence", "accepted", "reason", "truth_error_m")


def _plotted_fix(line: dict) -> dict:
    out = {k: line[k] for k in _PLOTTED_FIX_KEYS if k in line}
    details = line.get("details")
    if isinstance(details, dict):
        out["details"] = {k: details[k] for k in ("frame_png", "tile_png") if k in details}
    return out


def write_run_report(run_dir: str | Path, config=None) -> dict[str, Path]:
    """Plots and ``report.html`` of a run folder (config: the :class:`~navfuse.closed_loop.RunConfig`,
    default the folder's ``config.json``)."""
    from navfuse.closed_loop import RunConfig, iter_fix_log, load_estimates, load_run_scenario, make_world
    from navfuse.report.html import write_html

    run_dir = Path(run_dir)
    if config is None:
        config = RunConfig.model_validate(json.loads((run_dir / "config.json").read_text())["study"])
    scenario = load_run_scenario(config)
    est = load_estimates(run_dir, max_rows=REPORT_MAX_ROWS)
    metrics: dict[str, Any] = json.loads((run_dir / "metrics.json").read_text())
    fixes = [_plotted_fix(x) for x in iter_fix_log(run_dir / "fixes.jsonl")]
    windows = [tuple(w) for w in metrics["denied_windows_s"]]
    paths: dict[str, Path] = {}
    if len(est) < 2:
        return paths
    if config.report.plots or config.report.html:
        world = None
        if config.report.map_background:
            try:
                world = make_world(config, scenario)
            except Exception:  # the track is drawn without imagery; the note says so
                world = None
        paths["ground_track_png"], note = plot_ground_track(est, fixes, windows, scenario, run_dir / "ground_track.png",
                                                            world, config.report, metrics.get("fix_map"))
        paths["errors_png"] = plot_errors(est, windows, run_dir / "errors.png")
        paths["nees_png"] = plot_nees(est, windows, run_dir / "nees.png")
        paths["cross_track_png"] = plot_cross_track(est, windows, scenario, run_dir / "cross_track.png")
        frames = plot_frames(fixes, run_dir, run_dir / "frames.png")
        if frames is not None:
            paths["frames_png"] = frames
    if config.report.html:
        paths["report_html"] = write_html(run_dir, metrics, [p for k, p in paths.items() if k.endswith("_png")])
    return paths
