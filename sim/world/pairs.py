"""Training-pair generator: drone frames paired with satellite tiles, University-1652 layout.

Classes are places: the centre of a satellite tile. Train, validation and test classes
come from disjoint regions of the world, like University-1652's disjoint universities.
Two layouts (``PairConfig.layout``):

* ``"sectors"`` — bearing sectors around the origin, tiles placed at random without
  overlap, every tile wholly inside its sector.
* ``"grid"`` — each split is a rectangular block of tiles on a regular grid of spacing
  ``grid_spacing_m`` (tiles of ``tile_size_m`` overlap where the spacing is smaller), the
  blocks laid out west to east from ``grid_origin_ne_m`` (centre of the train block) with
  ``split_gap_m`` between them. A regular grid is what a gallery is, and it makes a
  "lenient" hit (the top-1 tile within one grid spacing of the truth) well defined.
  Test distractors are grid cells of the test block (drawn at random) that get a tile
  and no drone query.

Each class gets ``frames_per_class`` drone frames from the ``"drone"`` capture (AGL
uniform in ``altitude_m``, or cycling through ``altitude_levels_m``; pitch from nadir
in ``pitch_deg``; any heading; optical axis on the class centre ± jitter) and one
``"satellite"`` tile. Query protocol (``query``):

* ``"raw"`` — the oblique frame as the camera saw it (the public datasets' protocol).
* ``"rectified"`` — the frame warped through the ground plane to a north-up ground view
  of ``tile_size_m`` × ``tile_size_m`` at ``tile_px``, centred on the ground point of the
  image centre, using a *perturbed* pose — the estimator's, not the truth: roll/pitch
  error σ ``attitude_sigma_deg``, yaw σ ``yaw_sigma_deg``, height error
  ``height_sigma_frac`` × AGL, horizontal position error σ drawn per frame from
  ``position_sigma_m``. Depth is warped with the same map (nearest); pixels outside the
  frame get RGB 0 and the farthest depth in view. ``raw_copy`` also writes the raw
  frames of val/test to ``val_raw``/``test_raw`` (same tiles), so both protocols are
  evaluated on the same places.

On a bounded map (a user's orthophoto, see :mod:`sim.world.coverage`) a class is placed
only where its tile, and the footprint of a nadir view from the lowest altitude, are
covered by at least ``1 − max_nodata`` of real map ground, and a
drone view is drawn again (up to ``view_attempts`` times) while its footprint, or the
rendered frame, shows more than ``max_nodata`` off the map or in a hole.

Beside every image ``X.ext``: ``X.depth.npy`` and ``X.json`` (camera pose, the pose the
rectification used, the true ground point of the image centre; or the tile's
georeference). Drone depth is metric along the optical axis (the farthest depth in view
where a ray met no surface); tile depth is ``H_ref − DSM``.

Speed: classes are rendered in spatially coherent order (4 × 4 blocks of grid cells,
serpentine), so the tile source's cache (the procedural city keeps its generated tiles)
serves neighbouring classes; ``workers`` processes render disjoint chunks. Resume: a
class is written to its folders and then marked done (``ROOT/.done/<cid>``); a rerun
with the same parameters skips the marked classes, other parameters are an error.

Layout (the contract with the mgs2net dataset loaders)::

    ROOT/train/drone/<cid>/image-XX.jpeg     ROOT/train/satellite/<cid>/<cid>.jpg
    ROOT/{val,test}/query_drone/<cid>/…      ROOT/{val,test}/gallery_satellite/<cid>/<cid>.jpg (+ distractors)
    ROOT/{val,test}/query_satellite/<cid>/…  ROOT/{val,test}/gallery_drone/<cid>/…
    ROOT/dataset.json
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from sim.camera.effects import ExposureConfig
from sim.world.gallery import DEFAULT_H_REF_M, render_tile, write_image
from sim.world.georef import GroundWindow

#: Bearing sectors (deg clockwise from north, [start, end)) of the three regions; each is
#: under 180° so a tile with all corners inside lies wholly inside.
REGIONS_DEG = {"train": (0.0, 170.0), "val": (190.0, 260.0), "test": (280.0, 350.0)}
SPLIT_NAMES = ("train", "val", "test")
DONE_DIR = ".done"


class PairConfig(BaseModel):
    """Parameters of a pair dataset (m, deg at this boundary)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    seed: int = 0
    train_classes: int = Field(24, ge=0)
    val_classes: int = Field(6, ge=0)
    test_classes: int = Field(8, ge=0)
    test_distractors: int = Field(4, ge=0)
    frames_per_class: int = Field(4, ge=1)
    altitude_m: tuple[float, float] = (150.0, 300.0)
    #: if set, frame f of a class flies at altitude_levels_m[f % len] (per-altitude tables)
    altitude_levels_m: tuple[float, ...] | None = None
    pitch_deg: tuple[float, float] = (0.0, 45.0)
    target_jitter_m: float = Field(15.0, ge=0.0)
    tile_size_m: float = Field(200.0, gt=10.0)
    tile_px: int = Field(256, ge=16)
    image_px: int = Field(256, ge=16)
    hfov_deg: float = Field(60.0, gt=5.0, lt=120.0)
    terrain_gsd_m: float = Field(1.0, gt=0.0)
    max_range_m: float = Field(700.0, gt=0.0)
    layout: Literal["sectors", "grid"] = "sectors"
    region_radius_m: tuple[float, float] = (250.0, 1600.0)
    #: grid layout: spacing of the tile centres (default: half a tile, the gallery's 50 % overlap)
    grid_spacing_m: float | None = Field(None, gt=0.0)
    grid_origin_ne_m: tuple[float, float] = (0.0, 0.0)
    split_gap_m: float = Field(1200.0, ge=0.0)
    #: grid layout: rows of every split's block (None: the most nearly square block); a
    #: strip of 1–2 rows fits a narrow region, e.g. beside a held-out block on a small map
    grid_rows: int | None = Field(None, ge=1)
    h_ref_m: float = DEFAULT_H_REF_M
    jpeg_quality: int = Field(90, ge=10, le=100)
    #: camera effects on the drone frames (None: clean renders); motion blur from body
    #: rates drawn per frame with this 1σ per axis (rad/s)
    exposure: ExposureConfig | None = None
    body_rate_sigma_rad_s: float = Field(0.15, ge=0.0)
    #: on a bounded map: the largest share of a tile or frame that may be no-data
    max_nodata: float = Field(0.05, ge=0.0, le=1.0)
    view_attempts: int = Field(200, ge=1)
    query: Literal["raw", "rectified"] = "raw"
    raw_copy: bool = False
    attitude_sigma_deg: float = Field(0.5, ge=0.0)
    yaw_sigma_deg: float = Field(2.0, ge=0.0)
    height_sigma_frac: float = Field(0.02, ge=0.0)
    position_sigma_m: tuple[float, float] = (5.0, 20.0)

    @model_validator(mode="after")
    def _check(self) -> "PairConfig":
        for name in ("altitude_m", "pitch_deg", "region_radius_m", "position_sigma_m"):
            lo, hi = getattr(self, name)
            if lo > hi:
                raise ValueError(f"{name}=({lo}, {hi}): lower bound above upper bound")
        if self.altitude_levels_m is not None and (not self.altitude_levels_m or min(self.altitude_levels_m) <= 0):
            raise ValueError(f"altitude_levels_m={self.altitude_levels_m} must be positive altitudes")
        return self

    @property
    def spacing_m(self) -> float:
        return self.grid_spacing_m if self.grid_spacing_m is not None else self.tile_size_m / 2.0


class PlacementError(ValueError):
    """The requested classes do not fit in their regions (the message says which)."""


@dataclass(frozen=True)
class PairClass:
    class_id: str
    split: str
    centre_ne: tuple[float, float]
    has_drone: bool = True
    grid_rc: tuple[int, int] | None = None


def _bearing_deg(north, east):
    return np.degrees(np.arctan2(east, north)) % 360.0


def place_classes(config: PairConfig, rng: np.random.Generator, accept=None) -> list[PairClass]:
    """Class centres per split (see the module doc for the two layouts), only where
    ``accept(north, east)`` is true when given (the map's coverage)."""
    if config.layout == "grid":
        return _place_grid(config, rng, accept)
    return _place_sectors(config, rng, accept)


def _wanted(config: PairConfig) -> dict[str, list[tuple[int, bool]]]:
    return {
        "train": [(config.train_classes, True)],
        "val": [(config.val_classes, True)],
        "test": [(config.test_classes, True), (config.test_distractors, False)],
    }


def _place_sectors(config: PairConfig, rng: np.random.Generator, accept=None) -> list[PairClass]:
    half = config.tile_size_m / 2
    r_min, r_max = config.region_radius_m
    classes: list[PairClass] = []
    next_id = 1
    for split, groups in _wanted(config).items():
        lo, hi = REGIONS_DEG[split]
        placed: list[tuple[float, float]] = []
        for count, has_drone in groups:
            made = 0
            for _ in range(20000):
                if made >= count:
                    break
                r = float(np.sqrt(rng.uniform(r_min**2, r_max**2)))
                b = np.radians(rng.uniform(lo, hi))
                n, e = r * np.cos(b), r * np.sin(b)
                corners = np.array([[n + dn, e + de] for dn in (-half, half) for de in (-half, half)])
                bearings = _bearing_deg(corners[:, 0], corners[:, 1])
                if not np.all((bearings >= lo) & (bearings < hi)):
                    continue
                if any(max(abs(n - pn), abs(e - pe)) < config.tile_size_m for pn, pe in placed):
                    continue
                if accept is not None and not accept(n, e):
                    continue
                placed.append((n, e))
                classes.append(PairClass(f"{next_id:04d}", split, (float(n), float(e)), has_drone))
                next_id += 1
                made += 1
            if made < count:
                raise PlacementError(
                    f"could place only {made} of {count} {split} classes of {config.tile_size_m} m in the sector "
                    f"{REGIONS_DEG[split]} deg, radius {config.region_radius_m} m: lower the counts, widen "
                    "region_radius_m or use layout='grid' (unbounded)"
                )
    return classes


def grid_shape(n: int, rows: int | None = None) -> tuple[int, int]:
    """(rows, cols) of the most nearly square block holding ``n`` cells, or of the block
    of ``rows`` rows (fewer where ``n`` is smaller) filled row by row."""
    if rows is not None:
        rows = max(1, min(rows, n))
        return rows, max(1, int(np.ceil(n / rows)))
    cols = max(1, int(np.ceil(np.sqrt(n))))
    return max(1, int(np.ceil(n / cols))), cols


def _place_grid(config: PairConfig, rng: np.random.Generator, accept=None) -> list[PairClass]:
    s = config.spacing_m
    classes: list[PairClass] = []
    next_id = 1
    east_edge = None  # east edge of the previous block's tiles
    for split, groups in _wanted(config).items():
        n = sum(c for c, _ in groups)
        if n == 0:
            continue
        rows, cols = grid_shape(n, config.grid_rows)
        width = (cols - 1) * s
        height = (rows - 1) * s
        if east_edge is None:
            n0 = config.grid_origin_ne_m[0] + height / 2  # north of the first row
            e0 = config.grid_origin_ne_m[1] - width / 2
        else:
            e0 = east_edge + config.split_gap_m + config.tile_size_m / 2
        east_edge = e0 + width + config.tile_size_m / 2
        cells = [(r, c) for r in range(rows) for c in range(cols)][:n]
        if accept is not None:
            bad = [(r, c) for r, c in cells if not accept(n0 - r * s, e0 + c * s)]
            if bad:
                raise ValueError(f"{len(bad)} of the {n} {split} grid cells (first at row/col {bad[0]}) lie off the map's "
                                 "coverage: move --grid-origin-north/--grid-origin-east or lower the counts")
        has = np.ones(n, bool)
        n_distractors = sum(c for c, d in groups if not d)
        if n_distractors:
            has[rng.choice(n, size=n_distractors, replace=False)] = False
        for (r, c), h in zip(cells, has):
            classes.append(PairClass(f"{next_id:04d}", split, (float(n0 - r * s), float(e0 + c * s)), bool(h), (r, c)))
            next_id += 1
    return classes


def spatial_order(classes: list[PairClass], block: int = 4) -> list[PairClass]:
    """Classes in a cache-friendly order: per split, 4 × 4 blocks of grid cells visited
    serpentine (row of blocks west→east, the next east→west), row-major inside a block.
    Sector layouts have no grid and keep their order."""
    out: list[PairClass] = []
    for split in SPLIT_NAMES:
        mine = [c for c in classes if c.split == split]
        if not mine or mine[0].grid_rc is None:
            out.extend(mine)
            continue

        def key(c: PairClass):
            br, bc = c.grid_rc[0] // block, c.grid_rc[1] // block
            return (br, bc if br % 2 == 0 else -bc, c.grid_rc[0], c.grid_rc[1])

        out.extend(sorted(mine, key=key))
    return out


def drone_poses(cls: PairClass, config: PairConfig, rng: np.random.Generator):
    """Camera poses of a class's drone frames (and their AGL, m, and the true target)."""
    stream = pose_stream(cls, config, rng)
    return [next(stream) for _ in range(config.frames_per_class)]


def pose_stream(cls: PairClass, config: PairConfig, rng: np.random.Generator, level=None):
    """Endless (pose, AGL m, target NE) draws of a class's drone views; with altitude
    levels, draw f flies at level ``level(f)`` (default: f-th level, cycled)."""
    from sim.camera.model import intrinsics_from_fov, look_at_pose

    k = intrinsics_from_fov(config.image_px, config.image_px, np.radians(config.hfov_deg))
    f = 0
    while True:
        alt = float(rng.uniform(*config.altitude_m))
        if config.altitude_levels_m is not None:
            i = f if level is None else level()
            alt = float(config.altitude_levels_m[i % len(config.altitude_levels_m)])
        pitch = np.radians(rng.uniform(*config.pitch_deg))
        heading = float(rng.uniform(0.0, 2 * np.pi))
        jitter = rng.uniform(-config.target_jitter_m, config.target_jitter_m, 2)
        target = (cls.centre_ne[0] + jitter[0], cls.centre_ne[1] + jitter[1])
        yield look_at_pose(target, alt, pitch, heading, k, t=float(f)), alt, target
        f += 1


def render_drone_frame(source, pose, config: PairConfig):
    """(rgb, depth) of one drone frame from the ``drone`` capture.

    Where a ray meets no surface within the march (sky, beyond ``max_range_m``) the depth
    is the farthest anything in view can be, ``max(max_range_m, deepest hit)``: every depth
    map stays finite and positive, which the (MGS)²-Net loaders require (a monocular depth
    model likewise puts the sky far away, not at zero)."""
    rgb, depth, _ = render_drone_frame_checked(source, pose, config)
    return rgb, depth


def render_drone_frame_checked(source, pose, config: PairConfig):
    """:func:`render_drone_frame` and the frame's no-data share (see
    :func:`sim.world.coverage.frame_nodata_fraction`)."""
    from sim.camera.render import render_view
    from sim.world.coverage import frame_nodata_fraction

    frame = render_view(source, pose, "drone", gsd_m=config.terrain_gsd_m, max_range_m=config.max_range_m)
    hit = np.isfinite(frame.depth_m)
    far = max(float(config.max_range_m), float(frame.depth_m[hit].max()) if hit.any() else 0.0)
    depth = np.where(hit, frame.depth_m, far).astype(np.float32)
    return frame.rgb, depth, frame_nodata_fraction(frame)


def _covered_views(source, cls: PairClass, config: PairConfig, rng: np.random.Generator, stats: dict, grid=None):
    """The class's drone views (pose, AGL, target, rgb, depth), each with no more than
    ``max_nodata`` off the map: drawn again where the footprint or the frame shows more
    (a redrawn view keeps its altitude level)."""
    from sim.world.coverage import view_nodata_fraction

    bounded = grid is not None
    views = []
    stream = pose_stream(cls, config, rng, level=lambda: len(views))
    for _ in range(config.view_attempts * config.frames_per_class):
        pose, alt, target = next(stream)
        if bounded and view_nodata_fraction(source, pose, config.max_range_m, grid=grid) > config.max_nodata:
            stats["views_redrawn"] += 1
            continue
        rgb, depth, nodata = render_drone_frame_checked(source, pose, config)
        if bounded and nodata > config.max_nodata:
            stats["views_redrawn"] += 1
            continue
        views.append((pose, alt, target, rgb, depth))
        if len(views) == config.frames_per_class:
            return views
    raise ValueError(
        f"class {cls.class_id} at N{cls.centre_ne[0]:.0f} E{cls.centre_ne[1]:.0f} m: only {len(views)} of {config.frames_per_class} "
        f"drone views in {config.view_attempts * config.frames_per_class} draws stay within the map ({100 * config.max_nodata:.0f} % "
        f"no-data at most): lower --altitude / --pitch or use a larger map"
    )


def estimated_pose_error(alt_m: float, config: PairConfig, rng: np.random.Generator):
    """A :class:`~sim.camera.ortho.PoseError` as a navigation estimate has it (see module doc)."""
    from sim.camera.ortho import PoseError

    sigma_p = rng.uniform(*config.position_sigma_m)
    dn, de = rng.normal(0.0, sigma_p, 2)
    dd = rng.normal(0.0, config.height_sigma_frac * alt_m)
    att = np.radians([config.attitude_sigma_deg, config.attitude_sigma_deg, config.yaw_sigma_deg])
    dtheta = rng.normal(0.0, 1.0, 3) * att
    return PoseError((float(dn), float(de), float(dd)), tuple(float(x) for x in dtheta)), float(sigma_p)


def ground_point_of_centre(pose) -> tuple[float, float]:
    """(north, east) where the optical axis meets the plane d = 0 (m)."""
    axis = pose.R_nc[:, 2]
    if axis[2] <= 1e-6:
        raise ValueError("the optical axis does not meet the ground")
    t = -pose.p_ned[2] / axis[2]
    p = pose.p_ned + t * axis
    return float(p[0]), float(p[1])


def rectified_footprint_ne(meta: dict) -> np.ndarray | None:
    """(5, 2) north/east points (m) whose convex hull holds all the ground a rectified query shows.

    ``meta``: the query's ``X.json``. The window's corners are traced to pixels through the
    pose the rectification used and back through the true camera pose to the plane d = 0
    (the first four points); a surface above the plane seen through a pixel lies on that
    pixel's ray between the camera and the plane point, i.e. towards the camera's nadir,
    which is the fifth point. None when a corner's true ray does not meet the plane.
    """
    from scipy.spatial.transform import Rotation

    R = np.asarray(meta["R_nc"], float)
    p = np.asarray(meta["p_ned_m"], float)
    rect = meta["rectification"]
    err = rect["pose_error"]
    R_used = Rotation.from_rotvec(np.asarray(err["dtheta_ned_rad"], float)).as_matrix() @ R
    p_used = p + np.asarray(err["dp_ned_m"], float)
    win = rect["window"]
    side_n, side_e = win["height"] * win["gsd_m"], win["width"] * win["gsd_m"]
    n1, e0 = win["north_max_m"], win["east_min_m"]
    out = []
    for n, e in ((n1, e0), (n1, e0 + side_e), (n1 - side_n, e0 + side_e), (n1 - side_n, e0)):
        ray = R @ (R_used.T @ (np.array([n, e, 0.0]) - p_used))  # the corner's pixel, through the true pose
        if ray[2] <= 1e-9:
            return None
        q = p + (-p[2] / ray[2]) * ray
        out.append((q[0], q[1]))
    out.append((p[0], p[1]))
    return np.array(out, float)


def rectify_frame(rgb, depth, pose, pose_error, config: PairConfig, origin):
    """(rgb, depth, meta) of the north-up ground view the estimator's pose gives."""
    import cv2

    from sim.camera.ortho import ground_homography, orthorectify

    used = pose_error.apply(pose)
    centre = ground_point_of_centre(used)
    window = GroundWindow.centred(origin, centre[0], centre[1], config.tile_size_m, config.tile_size_m / config.tile_px)
    ortho, valid = orthorectify(rgb, pose, window, pose_error=pose_error)
    H = ground_homography(used, window)
    warped = cv2.warpPerspective(depth, H, (window.width, window.height), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                                 borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    far = float(depth.max())
    warped = np.where(valid & (warped > 0), warped, far).astype(np.float32)
    meta = {"rectified": True, "window": window.georeference(), "estimated_centre_ne_m": list(centre),
            "valid_fraction": float(valid.mean())}
    return ortho, warped, meta


def write_pairs(source, config: PairConfig, root: str | Path, progress=None, workers: int = 1) -> dict:
    """Generate the dataset under ``root`` (storage layer); returns what ``dataset.json`` holds.

    ``progress``: optional callable ``(done, total)``. ``workers`` > 1 renders disjoint
    chunks of the classes in that many forked processes (same files as one worker).
    Classes already marked done by an earlier call with the same parameters are skipped.
    """
    from sim.world.coverage import CoverageGrid, has_coverage

    root = Path(root)
    rng = np.random.default_rng([config.seed, 6])
    accept = grid = None
    if has_coverage(source):  # a bounded map: tiles on covered ground only
        grid = CoverageGrid(source)
        # the tile, and the footprint of a nadir view from the lowest altitude around it
        nadir_side = 2 * config.altitude_m[0] * np.tan(np.radians(config.hfov_deg) / 2) + 2 * config.target_jitter_m

        def accept(n, e):  # 1 % stricter than asked: the grid's cells are coarser than the tile's pixels
            return (grid.square_fraction(n, e, config.tile_size_m) >= min(1.0, 1.01 - config.max_nodata)
                    and grid.square_fraction(n, e, nadir_side) >= 1.0 - config.max_nodata)

    classes = place_classes(config, rng, accept)
    manifest = _manifest(source, config, classes)
    manifest_path = root / "dataset.json"
    if manifest_path.exists():
        try:
            old = json.loads(manifest_path.read_text())
        except json.JSONDecodeError as err:
            raise ValueError(f"{manifest_path} is not valid JSON ({err}); remove the folder to regenerate") from err
        if old.get("params") != manifest["params"] or old.get("source") != manifest["source"]:
            raise ValueError(f"{root} holds a pair dataset with other parameters or another source; "
                             "remove it or write to another folder")
    root.mkdir(parents=True, exist_ok=True)
    manifest_path.write_text(json.dumps(manifest, indent=1))
    done_dir = root / DONE_DIR
    done_dir.mkdir(exist_ok=True)
    todo = [c for c in spatial_order(classes) if not (done_dir / c.class_id).exists()]
    total = len(classes)
    done = total - len(todo)
    if progress is not None:
        progress(done, total)
    if workers <= 1 or len(todo) < 2:
        for cls in todo:
            _write_class(source, cls, config, root, grid)
            done += 1
            if progress is not None:
                progress(done, total)
    else:
        _write_parallel(source, todo, config, root, workers, progress, done, total, grid)
    redrawn = [int((done_dir / c.class_id).read_text() or 0) for c in classes if (done_dir / c.class_id).exists()]
    manifest["views_redrawn"] = int(sum(redrawn))
    manifest_path.write_text(json.dumps(manifest, indent=1))
    manifest["rendered_frames"] = sum(config.frames_per_class for c in todo if c.has_drone)
    return manifest


def _write_parallel(source, todo, config, root, workers, progress, done, total, grid) -> None:
    import multiprocessing as mp

    ctx = mp.get_context("fork")
    queue = ctx.Queue()
    chunks = np.array_split(np.arange(len(todo)), workers)
    procs = [ctx.Process(target=_worker, args=(source, [todo[i] for i in chunk], config, root, queue, grid))
             for chunk in chunks if len(chunk)]
    for p in procs:
        p.start()
    try:
        finished = 0
        while finished < len(procs):
            msg = queue.get()
            if msg is None:
                finished += 1
            elif isinstance(msg, str):
                raise RuntimeError(f"pair generation failed in a worker: {msg}")
            else:
                done += 1
                if progress is not None:
                    progress(done, total)
    finally:
        for p in procs:
            p.join(timeout=5)
            if p.is_alive():
                p.terminate()


def _worker(source, classes, config, root, queue, grid=None) -> None:
    import traceback

    try:
        import torch

        torch.set_num_threads(1)
        for cls in classes:
            _write_class(source, cls, config, root, grid)
            queue.put(1)
        queue.put(None)
    except BaseException:  # report to the parent, which raises
        queue.put(traceback.format_exc())
        queue.put(None)


def _write_class(source, cls: PairClass, config: PairConfig, root: Path, grid=None) -> None:
    """Render and write one class, then mark it done."""
    from sim.camera.model import pose_to_json

    window = GroundWindow.centred(source.origin, cls.centre_ne[0], cls.centre_ne[1], config.tile_size_m, config.tile_size_m / config.tile_px)
    rgb, depth, georef = render_tile(source, window, "satellite", config.h_ref_m)
    georef["class_id"] = cls.class_id
    if cls.split == "train":
        sat_dirs = ["train/satellite"]
    else:
        sat_dirs = [f"{cls.split}/gallery_satellite"] + ([f"{cls.split}/query_satellite"] if cls.has_drone else [])
        if config.raw_copy and config.query == "rectified":
            sat_dirs += [d.replace(cls.split, cls.split + "_raw", 1) for d in sat_dirs]
    first = _write_sample(root / sat_dirs[0] / cls.class_id / f"{cls.class_id}.jpg", rgb, depth, georef, config.jpeg_quality)
    for d in sat_dirs[1:]:
        _copy_sample(first, root / d / cls.class_id)
    if cls.has_drone:
        frame_rng = np.random.default_rng([config.seed, 7, int(cls.class_id)])
        error_rng = np.random.default_rng([config.seed, 8, int(cls.class_id)])
        drone_dirs = ["train/drone"] if cls.split == "train" else [f"{cls.split}/query_drone", f"{cls.split}/gallery_drone"]
        raw_dirs = [] if cls.split == "train" or not (config.raw_copy and config.query == "rectified") else [
            d.replace(cls.split, cls.split + "_raw", 1) for d in drone_dirs]
        stats = {"views_redrawn": 0}
        for f, (pose, alt, target, rgb_d, depth_d) in enumerate(_covered_views(source, cls, config, frame_rng, stats, grid)):
            meta = pose_to_json(pose, alt)
            if config.exposure is not None:
                rgb_d, meta["exposure"] = _expose(rgb_d, pose, config, frame_rng)
            lat, lon, _ = source.origin.to_geodetic(np.array([target[0], target[1], 0.0]))
            meta.update({"class_id": cls.class_id, "target_ne_m": list(target), "target_lat_deg": float(lat), "target_lon_deg": float(lon),
                         "depth": "metric depth along the optical axis (m); where no surface, the farthest depth in view"})
            name = f"image-{f + 1:02d}.jpeg"
            if raw_dirs:
                path = _write_sample(root / raw_dirs[0] / cls.class_id / name, rgb_d, depth_d, meta, config.jpeg_quality)
                for d in raw_dirs[1:]:
                    _copy_sample(path, root / d / cls.class_id)
            if config.query == "rectified":
                err, sigma_p = estimated_pose_error(alt, config, error_rng)
                rgb_d, depth_d, rect = rectify_frame(rgb_d, depth_d, pose, err, config, source.origin)
                meta["rectification"] = {**rect, "pose_error": {"dp_ned_m": list(err.dp_ned_m), "dtheta_ned_rad": list(err.dtheta_ned_rad),
                                                                 "position_sigma_m": sigma_p}}
            path = _write_sample(root / drone_dirs[0] / cls.class_id / name, rgb_d, depth_d, meta, config.jpeg_quality)
            for d in drone_dirs[1:]:
                _copy_sample(path, root / d / cls.class_id)
    (root / DONE_DIR / cls.class_id).write_text(str(stats["views_redrawn"]) if cls.has_drone else "0")


def _manifest(source, config: PairConfig, classes: list[PairClass]) -> dict:
    params = json.loads(config.model_dump_json())
    if config.grid_rows is None:  # datasets written before the option keep resuming
        del params["grid_rows"]
    return {
        "generator": "navfuse sim.world.pairs",
        "seed": config.seed,
        "params": params,
        "source": source.fingerprint(),
        "origin": source.origin.as_dict(),
        "layout": config.layout,
        "grid_spacing_m": config.spacing_m if config.layout == "grid" else None,
        "regions_bearing_deg": REGIONS_DEG if config.layout == "sectors" else None,
        "h_ref_m": config.h_ref_m,
        "query": config.query,
        "satellite_depth": "H_ref - DSM (m)",
        "drone_depth": "metric depth along the optical axis (m); where no surface, the farthest depth in view"
                       + ("; rectified queries: warped to the ground view (nearest)" if config.query == "rectified" else ""),
        "classes": [{"class_id": c.class_id, "split": c.split, "centre_ne_m": list(c.centre_ne), "has_drone": c.has_drone,
                     **({"grid_rc": list(c.grid_rc)} if c.grid_rc is not None else {})} for c in classes],
    }


def _expose(rgb, pose, config: PairConfig, rng: np.random.Generator):
    """Apply the configured camera effects with body rates drawn from ``rng``."""
    from sim.camera.effects import apply_exposure

    omega_c = rng.normal(0.0, config.body_rate_sigma_rad_s, 3)
    out = apply_exposure(rgb, pose.intrinsics, omega_c, config.exposure, rng)
    return out, {"omega_c_rad_s": omega_c.tolist(), **config.exposure.model_dump()}


def _write_sample(path: Path, rgb, depth, meta: dict, quality: int) -> Path:
    write_image(path, rgb, quality)
    np.save(path.with_suffix(".depth.npy"), depth.astype(np.float32))
    path.with_suffix(".json").write_text(json.dumps(meta, indent=1))
    return path


def _copy_sample(path: Path, dest_dir: Path) -> None:
    dest_dir.mkdir(parents=True, exist_ok=True)
    for src in (path, path.with_suffix(".depth.npy"), path.with_suffix(".json")):
        dst = dest_dir / src.name
        try:
            if dst.exists():
                dst.unlink()
            os.link(src, dst)  # same bytes, no copy
        except OSError:
            shutil.copy2(src, dst)
