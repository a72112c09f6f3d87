"""Frame → :class:`~navfuse.records.Fix`.

:class:`FrameLocalizer` is the navigation sensor (issue "CVGL as a navigation sensor"):
rectify the frame with the *estimated* pose to a north-up ground view at the gallery's
GSD → (MGS)²-Net descriptor → FAISS search restricted to the tiles within k·σ of the
predicted ground point (or global) → register the view against each candidate's
neighbourhood of the map (:mod:`mgs2net.register`) → re-rank by registration → the
georeferenced ground point seen along the frame-centre ray, the heading, a covariance
from the registration, a calibrated confidence; wrong matches rejected on registration
evidence and prior consistency. See :meth:`FrameLocalizer.localize`.

:class:`CvglLocalizer` (below) is the earlier whole-gallery, tile-centre localizer: the
best tile's centre with the footprint as covariance.

Covariance: the true position lies somewhere in the retrieved tile's footprint; with a
uniform prior over a W×H m tile, σ²_N = H²/12, σ²_E = W²/12 (m²). The confidence is
reported beside it, not folded in: the estimator owns the confidence → covariance
mapping (``navfuse.estimators.base.fix_covariance_from_confidence``), so folding it in
here as well would count it twice.
Confidence: from the top-1/top-2 cosine similarities. With a
:class:`~mgs2net.calibration.ConfidenceCalibration` (fitted on labelled queries,
``navfuse cvgl calibrate``) it is ``P(top-1 tile right | s₁ − s₂)`` — what the estimator
reads it as. Without one it is the raw score ``clip((s₁ − s₂) / margin_ref, 0, 1)``:
monotone, *not* a probability (``margin_ref`` default 0.1).

Tile georeference (the simulator's satellite ``X.json``): ``centre.lat_deg``,
``centre.lon_deg``, ``gsd_m``, ``width``, ``height`` (pixels).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from mgs2net.calibration import ConfidenceCalibration, RegistrationAwareCalibration, raw_confidence  # noqa: F401 (re-exported)
from mgs2net.index import GalleryIndex
from mgs2net.register import QueryFeatures, Registration, RegistrationConfig, RegistrationError, register, to_grey
from navfuse.records import CameraPose, Fix, FixProvenance, GeoOrigin


@dataclass(frozen=True)
class TileGeoref:
    """Centre (deg, WGS-84) and footprint (m) of a gallery tile."""

    lat_deg: float
    lon_deg: float
    width_m: float
    height_m: float

    @classmethod
    def from_json(cls, data: dict, source: str = "tile json") -> "TileGeoref":
        try:
            centre = data["centre"]
            gsd = float(data["gsd_m"])
            return cls(float(centre["lat_deg"]), float(centre["lon_deg"]), gsd * float(data["width"]), gsd * float(data["height"]))
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(
                f"{source}: expected centre.lat_deg, centre.lon_deg, gsd_m, width, height ({err!r})"
            ) from err


class CvglLocalizer:
    """Model + gallery index + tile georeferences → fixes."""

    def __init__(self, model, index: GalleryIndex, tiles: dict[str, TileGeoref], margin_ref: float = 0.1,
                 calibration: ConfidenceCalibration | None = None) -> None:
        missing = [k for k in index.keys if k not in tiles]
        if missing:
            raise ValueError(f"{len(missing)} gallery keys have no georeference, e.g. {missing[:3]}")
        self.model = model
        self.index = index
        self.tiles = tiles
        self.margin_ref = margin_ref
        self.calibration = calibration

    def confidence(self, s1: float, s2: float) -> float:
        """Calibrated P(top-1 right) when a calibration is set, else the raw margin score."""
        if self.calibration is not None:
            return float(self.calibration(s1 - s2))
        return float(raw_confidence(s1 - s2, self.margin_ref))

    def localize(self, image, depth, t: float, t_arrival: float | None = None) -> Fix:
        """One frame (``image`` [3,S,S] normalised, ``depth`` [1,S,S] or None) → :class:`Fix`."""
        desc = self.model.describe(image.unsqueeze(0), None if depth is None else depth.unsqueeze(0))
        sims, keys = self.index.search(desc.numpy(), k=2)
        s1 = float(sims[0, 0])
        s2 = float(sims[0, 1]) if sims.shape[1] > 1 else -1.0
        tile = self.tiles[keys[0][0]]
        confidence = self.confidence(s1, s2)
        cov_ne = np.diag([tile.height_m**2 / 12.0, tile.width_m**2 / 12.0])
        return Fix(
            t=t, t_arrival=t if t_arrival is None else t_arrival, lat_deg=tile.lat_deg, lon_deg=tile.lon_deg,
            cov_ne=cov_ne, confidence=confidence,
            provenance=FixProvenance(source="cvgl", tile_id=keys[0][0], top1_similarity=s1, top2_similarity=s2),
        )


def build_gallery(model, tile_items, image_size: int, depth_source=None, batch_size: int = 32,
                  progress: bool = False) -> tuple[GalleryIndex, dict[str, TileGeoref]]:
    """Describe georeferenced satellite tiles (:class:`~mgs2net.data.common.ViewItem` whose
    ``X.json`` holds the tile georeference) into a gallery index keyed by class id."""
    import json

    from mgs2net.data.views import ViewDataset
    from mgs2net.evaluate import compute_descriptors

    source = depth_source if model.config.uses_depth else None
    desc, _ = compute_descriptors(model, ViewDataset(tile_items, image_size, source), batch_size, progress, "gallery")
    tiles = {}
    for item in tile_items:
        meta_path = item.path.with_suffix(".json")
        if not meta_path.is_file():
            raise FileNotFoundError(f"tile {item.path} has no georeference {meta_path}")
        tiles[item.class_id] = TileGeoref.from_json(json.loads(meta_path.read_text()), str(meta_path))
    return GalleryIndex(desc.numpy(), [i.class_id for i in tile_items]), tiles


# ======================================================================================
# The navigation sensor: frame + estimated pose → ground point, heading, confidence
# ======================================================================================


class GeoMap:
    """The operating area's orthophoto (and DSM) at the gallery GSD: what registration
    aligns the rectified frame with. ``window``: its :class:`~sim.world.georef.GroundWindow`;
    ``rgb`` uint8 ``[H, W, 3]``; ``dsm_m`` float ``[H, W]`` (m above the origin, up) or None
    (flat ground at 0); ``valid`` bool ``[H, W]`` (coverage) or None (all covered).

    :meth:`load` with ``derived_dir`` keeps what the map is turned into — the grey image, the
    float32 DSM, the coverage and the orientation fields — uncompressed in that folder and
    memory-maps it on later loads: the arrays are then read-only, and a fix reads only the pages
    of the windows it crops."""

    #: bumps the folder of derived arrays when their layout changes
    DERIVED_FORMAT = 1
    #: derived folders kept in one ``derived_dir``: the most recently loaded (≈ 275 MB for the
    #: default CVGL flight's 4352 × 5502 map); older ones are removed when a new one is written
    DERIVED_KEEP = 4

    def __init__(self, window, rgb: np.ndarray | None, dsm_m: np.ndarray | None = None, valid: np.ndarray | None = None,
                 *, grey: np.ndarray | None = None, derived: Path | None = None, rgb_file: Path | None = None) -> None:
        if rgb is None and (grey is None or rgb_file is None):
            raise ValueError("GeoMap needs its image: rgb, or the grey image and the file that holds the rgb")
        shape = (rgb if rgb is not None else grey).shape[:2]
        if shape != (window.height, window.width):
            raise ValueError(f"map image {shape} does not match its window {(window.height, window.width)}")
        self.window = window
        self._rgb, self._rgb_file = rgb, rgb_file
        self.grey = to_grey(rgb) if grey is None else grey
        self.dsm_m = None if dsm_m is None else np.asarray(dsm_m, dtype=np.float32)
        self.valid = None if valid is None else np.asarray(valid, dtype=bool)
        self._derived = derived
        self._orientation: dict[tuple[int, float], np.ndarray] = {}

    @property
    def rgb(self) -> np.ndarray:
        """uint8 ``[H, W, 3]`` (read from the map file on first use when the map came from its derived arrays)."""
        if self._rgb is None:
            with np.load(self._rgb_file, allow_pickle=False) as f:
                self._rgb = f["rgb"]
        return self._rgb

    def orientation(self, factor: int, sigma_px: float) -> np.ndarray:
        """The whole map's orientation field at 1/``factor`` resolution (computed once, and kept
        with the derived arrays when the map has them)."""
        from mgs2net.register import _shrink, orientation_field

        key = (int(factor), float(sigma_px))
        if key not in self._orientation:
            path = None if self._derived is None else self._derived / f"orientation-{key[0]}-{key[1]!r}.npy"
            if path is not None and path.is_file():
                self._orientation[key] = np.asarray(np.load(path, mmap_mode="r"))
            else:
                field = orientation_field(_shrink(self.grey, factor), sigma_px)
                if path is not None:
                    _save_npy_atomic(path, field)
                self._orientation[key] = field
        return self._orientation[key]

    @classmethod
    def from_source(cls, source, window, variant: str = "satellite") -> "GeoMap":
        raster = source.read(window, variant)
        valid = getattr(raster, "valid", None)
        return cls(window, raster.rgb, raster.dsm_m, valid)

    def save(self, path: str | Path) -> Path:
        path = Path(path).with_suffix(".npz")
        w = self.window
        arrays = dict(rgb=self.rgb, window=np.array([w.north_max_m, w.east_min_m, w.gsd_m, w.width, w.height], float),
                      origin=np.array([w.origin.lat_deg, w.origin.lon_deg, w.origin.h_m]))
        if self.dsm_m is not None:
            arrays["dsm_m"] = self.dsm_m.astype(np.float16)
        if self.valid is not None:
            arrays["valid"] = self.valid
        np.savez_compressed(path, **arrays)
        return path

    @classmethod
    def load(cls, path: str | Path, derived_dir: str | Path | None = None) -> "GeoMap":
        """The map saved by :meth:`save`. ``derived_dir``: where its derived arrays are kept
        (``geomap-<key>/``, the key hashing the file's path, size and modification time and the
        code that derives them); they are written on the first load and memory-mapped after.
        Measured for the 4352 × 5502 map of the default CVGL flight: 1.3 s to load and derive (and
        0.4 s of orientation fields at the first fix), 4 ms memory-mapped."""
        from sim.world.georef import GroundWindow

        path = Path(path)
        folder = None
        if derived_dir is not None:
            try:
                folder = Path(derived_dir) / f"geomap-{_derived_key(path)}"
            except OSError as err:
                raise ValueError(f"map {path}: cannot read ({err})") from err
            if (folder / "window.json").is_file():
                try:
                    return cls._load_derived(folder, path)
                except (OSError, KeyError, ValueError):  # damaged (a full disk, a killed writer): derived again below
                    import shutil

                    shutil.rmtree(folder, ignore_errors=True)
        try:
            with np.load(path, allow_pickle=False) as f:
                n, e, g, wd, ht = f["window"]
                origin = GeoOrigin(*map(float, f["origin"]))
                win = GroundWindow(origin, float(n), float(e), float(g), int(wd), int(ht))
                geomap = cls(win, f["rgb"], f["dsm_m"].astype(np.float32) if "dsm_m" in f else None,
                             f["valid"] if "valid" in f else None)
        except (OSError, KeyError, ValueError) as err:
            raise ValueError(f"map {path}: cannot read ({err})") from err
        if folder is not None:
            geomap._write_derived(folder)
        return geomap

    @classmethod
    def _load_derived(cls, folder: Path, path: Path) -> "GeoMap":
        import json

        from sim.world.georef import GroundWindow

        os.utime(folder / "window.json")  # most recently used: the last to be trimmed
        meta = json.loads((folder / "window.json").read_text())
        win = GroundWindow(GeoOrigin(*meta["origin"]), *meta["window"][:3], *map(int, meta["window"][3:]))
        arrays = {name: np.asarray(np.load(folder / f"{name}.npy", mmap_mode="r")) for name in meta["arrays"]}
        return cls(win, None, arrays.get("dsm_m"), arrays.get("valid"), grey=arrays["grey"], derived=folder, rgb_file=path)

    def _write_derived(self, folder: Path) -> None:
        """Write the derived arrays into ``folder`` (through a temporary folder renamed into place,
        so that a concurrent load sees all of them or none); a failure leaves the map in memory."""
        import json
        import shutil

        tmp = folder.with_name(f"{folder.name}.part-{os.getpid()}")
        try:
            tmp.mkdir(parents=True, exist_ok=True)
            arrays = {name: arr for name, arr in (("grey", self.grey), ("dsm_m", self.dsm_m), ("valid", self.valid))
                      if arr is not None}
            for name, arr in arrays.items():
                np.save(tmp / f"{name}.npy", arr)
            w = self.window
            (tmp / "window.json").write_text(json.dumps(
                {"arrays": sorted(arrays), "origin": [float(w.origin.lat_deg), float(w.origin.lon_deg), float(w.origin.h_m)],
                 "window": [float(w.north_max_m), float(w.east_min_m), float(w.gsd_m), int(w.width), int(w.height)]}))
            os.rename(tmp, folder)
            self._derived = folder
            _trim_derived(folder.parent, self.DERIVED_KEEP)
        except OSError:  # another process put it there first, or the disk is full: this load goes on in memory
            shutil.rmtree(tmp, ignore_errors=True)
            if (folder / "window.json").is_file():
                self._derived = folder

    def crop(self, north_max_m: float, east_min_m: float, width: int, height: int, snap: int = 1):
        """(grey, valid, window) of a sub-window on the map's pixel grid (its corner snapped
        to a multiple of ``snap`` px), clipped to the map; ``None`` when it does not overlap."""
        from sim.world.georef import GroundWindow

        w = self.window
        c0 = snap * int(round((east_min_m - w.east_min_m) / w.gsd_m / snap))
        r0 = snap * int(round((w.north_max_m - north_max_m) / w.gsd_m / snap))
        c1, r1 = min(w.width, c0 + width), min(w.height, r0 + height)
        c0, r0 = max(0, c0), max(0, r0)
        if c1 - c0 < 8 or r1 - r0 < 8:
            return None
        win = GroundWindow(w.origin, w.north_max_m - r0 * w.gsd_m, w.east_min_m + c0 * w.gsd_m, w.gsd_m, c1 - c0, r1 - r0)
        valid = None if self.valid is None else self.valid[r0:r1, c0:c1]
        return self.grey[r0:r1, c0:c1], valid, win

    def ground_height_m(self, north_m: float, east_m: float, radius_m: float = 40.0) -> float:
        """Terrain height (m above the origin) near a point: the 10th percentile of the DSM
        within ``radius_m`` (roofs and trees stand above it); 0 without a DSM."""
        if self.dsm_m is None:
            return 0.0
        w = self.window
        col, row = w.ne_to_pixel(north_m, east_m)
        r = int(np.ceil(radius_m / w.gsd_m))
        c0, c1 = int(max(0, col - r)), int(min(w.width, col + r + 1))
        r0, r1 = int(max(0, row - r)), int(min(w.height, row + r + 1))
        if c1 <= c0 or r1 <= r0:
            return 0.0
        return float(np.percentile(self.dsm_m[r0:r1, c0:c1], 10))


def _derived_key(path: Path) -> str:
    """Key of a map file's derived arrays: the file (resolved path, size, modification time), the
    format, and the source of the code that derives them (``to_grey``, the orientation fields)."""
    import hashlib

    import mgs2net.register

    st = path.stat()
    h = hashlib.sha256(f"{path.resolve()}|{st.st_size}|{st.st_mtime_ns}|{GeoMap.DERIVED_FORMAT}".encode())
    h.update(Path(mgs2net.register.__file__).read_bytes())
    return h.hexdigest()[:20]


def _trim_derived(root: Path, keep: int) -> None:
    """Remove all but the ``keep`` most recently loaded ``geomap-*`` folders under ``root``."""
    from mgs2net.compiled import trim_cache_folders

    trim_cache_folders(root, "geomap-*", "window.json", keep)


def _save_npy_atomic(path: Path, array: np.ndarray) -> None:
    tmp = path.with_name(f"{path.stem}.part-{os.getpid()}.npy")
    try:
        np.save(tmp, array)
        os.replace(tmp, path)
    except OSError:
        tmp.unlink(missing_ok=True)


class LocalizerConfig(BaseModel):
    """Parameters of :class:`FrameLocalizer` (m, deg at this boundary)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    top_k: int = Field(10, ge=1)
    refine_k: int = Field(1, ge=1, description="distinct places (by sweep peak) that get the fine sweep + ECC; the highest ECC "
                                                "coefficient wins (on 80 validation frames, 60 % of legs searched globally, 2 "
                                                "gave 5 wrong fixes where 1 gave 1: a wrong place can out-score the right one in ECC)")
    decisive_sweep_peak: float | None = Field(
        0.6, description="candidates are swept in descriptor order and the sweep stops at the first whose peak is at least "
                          "this (and sharpness at least decisive_sweep_sharpness); None: every candidate is swept")
    decisive_sweep_sharpness: float = Field(
        0.1, description="see decisive_sweep_peak (0.6 / 0.1: no wrong match on the validation frames had a sweep sharper than 0.07)")
    prior_sigma_k: float = Field(3.0, gt=0.0, description="search radius = k·σ of the predicted ground point")
    min_search_radius_m: float = Field(60.0, ge=0.0, description="floor of the prior search radius")
    global_when_sigma_above_m: float = Field(500.0, gt=0.0, description="σ above this → global search")
    query_size_m: float = Field(128.0, gt=10.0, description="side of the rectified view registered against the map")
    margin_m: float = Field(64.0, ge=0.0, description="map neighbourhood = tile + this margin on each side")
    min_valid_fraction: float = Field(0.6, gt=0.0, le=1.0, description="of the registered view; less → outside_coverage")
    min_registration_score: float = Field(0.25, description="ECC coefficient (or sweep peak) below → registration_failed")
    min_sharpness: float = Field(0.03, description="sweep peak − second peak below → registration_failed (ambiguous)")
    prior_gate_chi2: float = Field(13.8, gt=0.0, description="2-dof Mahalanobis² of the ground point against the prior (99.9 %)")
    heading_sigma_deg: float = Field(0.4, gt=0.0)
    sweep_sigma_k: float | None = Field(
        3.0, gt=0.0, description="the registration's rotation sweep covers ± (k·σ + one coarse step), σ the estimate's attitude "
                                 "σ (largest axis), at most the registration's sweep_deg; None: always ± sweep_deg")
    map_sigma_m: float = Field(0.0, ge=0.0, description="1σ georeference error of the map, added to the ground point")
    margin_ref: float = Field(0.1, gt=0.0, description="raw (uncalibrated) confidence scale of the margin")
    confidence_margin: Literal["top2", "non_neighbour"] = Field(
        "top2", description="margin the confidence is calibrated on: top-1 − top-2 (separated right from wrong fixes better "
                            "in benchmarks/cvgl_fixes.py: AUC 0.75 vs 0.43) or top-1 − best non-neighbour tile")


@dataclass
class LocalizeResult:
    """What :meth:`FrameLocalizer.localize` gives: ``reason`` "" with a measurement.

    Ground point (``ground_ne_m``, ``ground_h_m``: NE metres and height above the origin)
    seen along the ray ``ray_c`` (camera frame: the optical axis, (0, 0, 1)); ``cov_ne_m2``
    its 2×2 covariance; ``yaw_correction_rad`` what the registration's rotation adds to
    the estimate's yaw (true yaw ≈ estimated yaw + correction); ``drone_ne_m`` /
    ``drone_cov_ne_m2`` the pseudo-position with the estimate's attitude;
    ``confidence`` (calibrated when a calibration is set); ``details`` JSON-safe."""

    reason: str
    ground_ne_m: np.ndarray | None = None
    ground_h_m: float = 0.0
    cov_ne_m2: np.ndarray | None = None
    ray_c: np.ndarray | None = None
    yaw_correction_rad: float | None = None
    yaw_sigma_rad: float | None = None
    drone_ne_m: np.ndarray | None = None
    drone_cov_ne_m2: np.ndarray | None = None
    confidence: float = 0.0
    tile_id: str | None = None
    search_mode: str = ""
    top1_similarity: float | None = None
    top2_similarity: float | None = None
    registration: Registration | None = None
    descriptor: np.ndarray | None = None
    details: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.reason == ""


def image_tensor(rgb: np.ndarray, size: int):
    """uint8 RGB ``[H, W, 3]`` → ``[3, size, size]`` ImageNet-normalised (bicubic), as
    :func:`mgs2net.data.common.load_image` does for files."""
    import torch
    from PIL import Image

    from mgs2net.data.common import IMAGENET_MEAN, IMAGENET_STD

    img = Image.fromarray(np.ascontiguousarray(rgb, dtype=np.uint8)).resize((size, size), Image.BICUBIC)
    t = torch.from_numpy(np.asarray(img, dtype=np.float32) / 255.0).permute(2, 0, 1)
    return (t - torch.tensor(IMAGENET_MEAN).view(3, 1, 1)) / torch.tensor(IMAGENET_STD).view(3, 1, 1)


def _trace_descriptor(model, image, depth, expected):
    """A TorchScript trace of ``model``'s descriptor for inputs shaped as ``image``/``depth``,
    or None when tracing fails or the trace's descriptor differs from ``expected`` at all."""
    import warnings

    import torch

    class _Descriptor(torch.nn.Module):
        def __init__(self, net) -> None:
            super().__init__()
            self.net = net

        def forward(self, image, depth=None):
            return self.net(image, depth).descriptor

    try:
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # tracer warnings about shape-derived Python ints
            wrapper = _Descriptor(model).eval()
            traced = torch.jit.trace(wrapper, (image,) if depth is None else (image, depth), check_trace=False)
        with torch.inference_mode():
            for _ in range(3):  # the profiling executor re-plans during its first runs
                got = traced(image) if depth is None else traced(image, depth)
                if not torch.equal(got, expected):
                    return None
    except Exception:  # noqa: BLE001  (any model the tracer cannot follow runs eagerly)
        return None
    return traced


def centre_ground_point(pose: CameraPose, ground_d_m: float) -> np.ndarray | None:
    """Where the optical axis of ``pose`` meets the plane ``d = ground_d_m`` (NE, m), or None."""
    axis = pose.R_nc[:, 2]
    if axis[2] <= 0.05:
        return None
    t = (ground_d_m - pose.p_ned[2]) / axis[2]
    if t <= 0:
        return None
    return pose.p_ned[:2] + t * axis[:2]


def rectify(rgb: np.ndarray, depth_m: np.ndarray | None, pose_est: CameraPose, window, ground_d_m: float):
    """North-up ground view of the frame through the plane ``d = ground_d_m`` with the
    estimated pose: (rgb, valid mask, depth or None). The depth map (along the optical
    axis, m) is warped with the same homography (nearest); pixels outside the frame get
    RGB 0 and the farthest depth in view — the training pairs' rectified-query protocol
    (``sim.world.pairs.rectify_frame``)."""
    import cv2

    from sim.camera.ortho import ground_homography, orthorectify

    ortho, valid = orthorectify(rgb, pose_est, window, ground_d_m)
    depth_view = None
    if depth_m is not None:
        H = ground_homography(pose_est, window, ground_d_m)
        warped = cv2.warpPerspective(np.ascontiguousarray(depth_m, dtype=np.float32), H, (window.width, window.height),
                                     flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        far = float(np.max(depth_m))
        depth_view = np.where(valid & (warped > 0), warped, far).astype(np.float32)
    return ortho, valid, depth_view


class FrameLocalizer:
    """Model + gallery + map → measurements from camera frames (see module doc).

    ``model``: an :class:`~mgs2net.model.net.MGS2Net` (or anything with ``describe``,
    ``config.img_size_test``, ``config.uses_depth``); ``gallery`` a
    :class:`~mgs2net.index.Gallery` whose ``model_hash`` must be the model's (checked
    here unless ``model_hash`` is given as ``None`` by a caller that checked it);
    ``calibration``: margin → P(fix correct); ``registration_calibration`` optional
    (margin, registration) → P(fix correct)."""

    def __init__(self, model, gallery, geomap: GeoMap, config: LocalizerConfig = LocalizerConfig(),
                 registration: RegistrationConfig = RegistrationConfig(), calibration: ConfidenceCalibration | None = None,
                 registration_calibration=None, model_hash: str | None = "compute") -> None:
        from mgs2net.index import GalleryError, model_fingerprint

        if len(gallery) == 0:
            raise GalleryError("the gallery is empty")
        if model_hash == "compute":
            model_hash = model_fingerprint(model)
        if model_hash is not None:
            gallery.check_model(model_hash)
        self.model = model
        self.gallery = gallery
        self.geomap = geomap
        self.config = config
        self.registration = registration
        self.calibration = calibration
        self.registration_calibration = registration_calibration
        #: (image shape, depth shape) → the forward pass's trace, or None where it runs eagerly (:meth:`_forward`)
        self._traced: dict = {}
        #: called as ``(trace, image, depth, eager descriptor)`` once a trace reproduced the eager pass
        #: (:func:`mgs2net.compiled.store_descriptor` keeps it for later runs); None: not kept
        self.trace_store = None
        self.gsd_m = float(gallery.gsd_m)
        if abs(geomap.window.gsd_m - self.gsd_m) > 1e-6:
            raise ValueError(f"map GSD {geomap.window.gsd_m} m differs from the gallery's {self.gsd_m} m")

    # -- pieces (the benchmark uses them one by one) ------------------------------------
    def describe(self, view_rgb: np.ndarray, view_depth: np.ndarray | None) -> np.ndarray:
        import torch

        size = self.model.config.img_size_test
        image = image_tensor(view_rgb, size)[None]
        depth = None
        if getattr(self.model.config, "uses_depth", False):
            from mgs2net.data.common import resize_depth

            depth = resize_depth(np.ascontiguousarray(view_depth, dtype=np.float32), size)[None]
        if getattr(self.model, "stored_fingerprint", None) is not None:  # a stored trace (mgs2net.compiled)
            with torch.inference_mode():
                desc = self.model.descriptor(image, depth)
        elif isinstance(self.model, torch.nn.Module) and not self.model.training:
            # already in eval mode: the forward pass alone (``describe`` switches the whole
            # module tree to eval and back on every call)
            with torch.inference_mode():
                desc = self._forward(image, depth)
        else:
            with torch.no_grad():
                desc = self.model.describe(image, depth)
        return desc[0].numpy().astype(np.float32)

    def _forward(self, image, depth):
        """The model's descriptor of one frame, through a TorchScript trace of the forward pass
        made at the first frame: the same operations, run without the interpreter between them
        (≈ 1.5× faster for the shipped model on one thread) and without holding the GIL, which the
        registration's lanes (:mod:`sim.lanes`) need meanwhile. The trace is kept only when it
        gives the eager pass's descriptor bit for bit on that frame; otherwise (or when the model
        cannot be traced) the eager pass runs."""
        key = (tuple(image.shape), None if depth is None else tuple(depth.shape))
        traced = self._traced.get(key, False)
        if traced is False:
            eager = self.model(image, depth).descriptor
            self._traced[key] = traced = _trace_descriptor(self.model, image, depth, eager)
            if traced is not None and self.trace_store is not None:
                try:
                    self.trace_store(traced, image, depth, eager)
                except Exception:  # noqa: BLE001  (a cache for later runs: this one goes on without it)
                    pass
            return eager
        if traced is None:
            return self.model(image, depth).descriptor
        return traced(image) if depth is None else traced(image, depth)

    def candidates(self, desc: np.ndarray, prior_ne, prior_sigma_m: float | None) -> tuple[str, np.ndarray, np.ndarray]:
        """(search mode, similarities, gallery rows) of the top-k candidates."""
        c = self.config
        if prior_ne is None or prior_sigma_m is None or prior_sigma_m > c.global_when_sigma_above_m:
            sims, ids = self.gallery.index.search_ids(desc, c.top_k)
            keep = ids[0] >= 0
            return "global", sims[0][keep], ids[0][keep]
        # never below the grid's half-diagonal: a point between four tile centres lies stride/√2 from each
        radius = max(c.prior_sigma_k * prior_sigma_m, c.min_search_radius_m, 0.75 * float(self.gallery.stride_m))
        rows = self.gallery.tiles_within(prior_ne, radius)
        if rows.size == 0:
            return "prior", np.zeros(0, np.float32), rows
        sims, ids = self.gallery.index.search_subset(desc, rows, c.top_k)
        return "prior", sims, ids

    def margins(self, desc: np.ndarray, row: int, sim: float, second_sim: float) -> dict:
        """Descriptor margins of the chosen tile: against the best tile that is not its
        neighbour (searched over the whole gallery) and the plain top-1/top-2."""
        sims, ids = self.gallery.index.search_ids(desc, min(len(self.gallery), 64))
        centre = self.gallery.centres_ne_m[row]
        far = np.hypot(*(self.gallery.centres_ne_m[ids[0][ids[0] >= 0]] - centre).T) > self.gallery.neighbour_radius_m()
        best_far = float(sims[0][ids[0] >= 0][far][0]) if far.any() else -1.0
        return {"margin_non_neighbour": float(sim - best_far), "margin_top2": float(sim - second_sim), "best_non_neighbour_similarity": best_far}

    def confidence(self, margin: float, registration: Registration | None, margins: dict | None = None) -> tuple[float, float]:
        """(confidence used, margin-only confidence). ``margin``: the configured margin
        (``LocalizerConfig.confidence_margin``); ``margins``: every margin of the fix
        (:meth:`margins`), from which the registration-aware calibration takes the one it
        was fitted on."""
        margin_only = float(self.calibration(margin)) if self.calibration is not None else float(raw_confidence(margin, self.config.margin_ref))
        if self.registration_calibration is not None and registration is not None:
            kind = getattr(self.registration_calibration, "margin", None)
            m = margins["margin_" + kind] if margins and kind and ("margin_" + kind) in margins else margin
            return float(self.registration_calibration(m, registration)), margin_only
        return margin_only, margin_only

    # -- the whole frame --------------------------------------------------------------------
    def localize(self, rgb: np.ndarray, depth_m: np.ndarray | None, pose_est: CameraPose, prior_cov_ne: np.ndarray | None,
                 attitude_cov_ned: np.ndarray | None = None, global_search: bool = False) -> LocalizeResult:
        """One frame → :class:`LocalizeResult` (never raises for bad data: ``reason`` says why).

        ``pose_est``: the camera pose from the *estimate* (position with its height error,
        attitude). ``prior_cov_ne``: 2×2 horizontal covariance of the estimate (m²), or None
        / ``global_search`` for a global search. ``attitude_cov_ned``: 3×3 attitude
        covariance (rad²) — only for the pseudo-position's covariance."""
        ms: dict[str, float] = {}
        t0, cpu0 = time.perf_counter(), time.process_time()
        c = self.config
        k = pose_est.intrinsics
        if rgb is None or rgb.ndim != 3 or rgb.shape[:2] != (k.height, k.width) or rgb.shape[2] != 3:
            got = None if rgb is None else tuple(rgb.shape)
            return LocalizeResult("bad_input", details={"error": f"frame shape {got}, expected {(k.height, k.width, 3)}"})
        if depth_m is not None and (depth_m.shape != (k.height, k.width) or not np.all(np.isfinite(depth_m)) or depth_m.min() <= 0):
            return LocalizeResult("bad_input", details={"error": f"depth map of shape {depth_m.shape} must be {(k.height, k.width)}, "
                                                                  f"finite and positive ({int((~np.isfinite(depth_m)).sum())} non-finite)"})
        if not (np.all(np.isfinite(pose_est.p_ned)) and np.all(np.isfinite(pose_est.R_nc))):
            return LocalizeResult("bad_input", details={"error": "estimated pose is not finite"})
        prior_sigma = None
        if prior_cov_ne is not None and not global_search:
            cov = np.asarray(prior_cov_ne, float)
            if cov.shape != (2, 2) or not np.all(np.isfinite(cov)) or np.linalg.eigvalsh(0.5 * (cov + cov.T)).min() < 0:
                return LocalizeResult("bad_input", details={"error": f"prior covariance is not a finite PSD 2x2 matrix: {cov.tolist()}"})
            prior_sigma = float(np.sqrt(max(np.linalg.eigvalsh(0.5 * (cov + cov.T)).max(), 0.0)))
        # --- rectify ---------------------------------------------------------------------
        ground_h = 0.0
        centre = centre_ground_point(pose_est, 0.0)
        if centre is None:
            return LocalizeResult("bad_input", details={"error": "the optical axis does not meet the ground"})
        ground_h = self.geomap.ground_height_m(*centre)
        centre = centre_ground_point(pose_est, -ground_h)
        if centre is None:
            return LocalizeResult("bad_input", details={"error": "the optical axis does not meet the ground"})
        from sim.world.georef import GroundWindow

        view_win = GroundWindow.centred(self.geomap.window.origin, centre[0], centre[1], self.gallery.tile_size_m, self.gsd_m)
        view, valid, view_depth = rectify(rgb, depth_m, pose_est, view_win, -ground_h)
        ms["rectify"] = 1e3 * (time.perf_counter() - t0)
        ms["rectify_cpu"] = 1e3 * (time.process_time() - cpu0)
        # the registered part: the central query_size_m square (at most the whole view: a gallery of
        # tiles smaller than query_size_m registers the whole tile-sized view)
        n_q = min(int(round(c.query_size_m / self.gsd_m)), view_win.width, view_win.height)
        o = (view_win.width - n_q) // 2
        q_grey, q_valid = to_grey(view[o : o + n_q, o : o + n_q]), valid[o : o + n_q, o : o + n_q]
        q_win = GroundWindow(view_win.origin, view_win.north_max_m - o * self.gsd_m, view_win.east_min_m + o * self.gsd_m, self.gsd_m, n_q, n_q)
        details = {"ground_h_m": ground_h, "predicted_ground_ne_m": centre.tolist(), "view_valid_fraction": float(q_valid.mean())}
        if q_valid.mean() < c.min_valid_fraction:
            return LocalizeResult("bad_input", details={**details, "error": "the rectified view is mostly outside the frame"})
        if self.geomap.valid is not None:
            cov_crop = self.geomap.crop(q_win.north_max_m, q_win.east_min_m, n_q, n_q)
            covered = 0.0 if cov_crop is None or cov_crop[1] is None else float(cov_crop[1].mean()) * cov_crop[1].size / (n_q * n_q)
            if cov_crop is not None and cov_crop[1] is None:
                covered = 1.0
            details["map_coverage_fraction"] = covered
            if covered < c.min_valid_fraction:
                return LocalizeResult("outside_coverage", details=details)
        # the registration's rotation sweep, bounded by the estimate's attitude σ (prior-constrained: the
        # view is rotated by the estimate's yaw error, which its covariance bounds)
        rc = self.registration
        P_att = None if attitude_cov_ned is None else np.asarray(attitude_cov_ned, float)
        if c.sweep_sigma_k is not None and P_att is not None and P_att.shape == (3, 3) and np.all(np.isfinite(P_att)):
            sigma_deg = float(np.degrees(np.sqrt(max(np.linalg.eigvalsh(0.5 * (P_att + P_att.T)).max(), 0.0))))
            sweep = c.sweep_sigma_k * sigma_deg + rc.coarse_step_deg
            if sweep < rc.sweep_deg:
                rc = rc.model_copy(update={"sweep_deg": sweep})
        try:
            qfeat, qfeat_error = QueryFeatures(q_grey, q_valid, rc), None
        except RegistrationError as err:
            qfeat, qfeat_error = None, err
        # while the descriptor is computed, another lane (sim.lanes) sweeps the candidates a prior search
        # will hold, nearest first: a coarse sweep depends on the view and the tile, not on the ranking
        early = _EarlySweeps(self, q_grey, q_valid, rc, qfeat, None if global_search else centre, prior_sigma)
        # --- describe + retrieve -------------------------------------------------------------
        t1, cpu1 = time.perf_counter(), time.process_time()
        try:
            desc = self.describe(view, view_depth)
        except (ValueError, RuntimeError) as err:
            early.stop()
            return LocalizeResult("bad_input", details={**details, "error": f"descriptor: {err}"})
        early_sweeps = early.stop()
        ms["descriptor"] = 1e3 * (time.perf_counter() - t1)
        ms["descriptor_cpu"] = 1e3 * (time.process_time() - cpu1)
        t2, cpu2 = time.perf_counter(), time.process_time()
        mode, sims, rows = self.candidates(desc, None if global_search else centre, prior_sigma)
        ms["search"] = 1e3 * (time.perf_counter() - t2)
        ms["search_cpu"] = 1e3 * (time.process_time() - cpu2)
        details.update(search_mode=mode, candidates=[self.gallery.tile_ids[r] for r in rows], similarities=[float(s) for s in sims])
        if rows.size == 0:
            return LocalizeResult("no_candidate", search_mode=mode, descriptor=desc, details={**details, "ms": ms})
        # --- register: sweep every candidate, refine the best -------------------------------
        t3, cpu3 = time.perf_counter(), time.process_time()
        sweeps, sweep_regs = [], {}
        details["sweep_deg"] = rc.sweep_deg
        if qfeat_error is not None:
            return LocalizeResult("registration_failed", search_mode=mode, descriptor=desc,
                                  details={**details, "error": str(qfeat_error), "ms": ms})
        for rank, row in enumerate(rows):
            crop = self._neighbourhood(row)
            if crop is None:
                continue
            m_grey, m_valid, m_win = crop
            feats = self._map_features(m_win, m_grey.shape)
            reg = early_sweeps.get(int(row))
            if reg is None:
                try:
                    reg = register(q_grey, q_valid, m_grey, self.gsd_m, rc, m_valid, feats, coarse_only=True, query_features=qfeat)
                except RegistrationError as err:
                    reg = err
            if isinstance(reg, RegistrationError):
                continue
            sweeps.append((reg.sweep_peak, rank, row, m_win, crop, feats, reg.sharpness))
            sweep_regs[row] = reg
            if (c.decisive_sweep_peak is not None and reg.sweep_peak >= c.decisive_sweep_peak
                    and reg.sharpness >= c.decisive_sweep_sharpness):
                break  # this candidate's evidence is decisive: the rest are not swept
        sweeps.sort(key=lambda x: -x[0])
        best, refined = None, []
        for peak, rank, row, m_win, (m_grey, m_valid, _), feats, _ in sweeps:
            if len(refined) >= c.refine_k:
                break
            # overlapping neighbourhoods find the same place: refine each place once
            qc0, qr0 = (n_q - 1) / 2.0, (n_q - 1) / 2.0
            place = np.array(m_win.pixel_to_ne(*sweep_regs[row].map_pixel(qc0, qr0)), float)
            if any(np.hypot(*(place - p)) < 2.0 * rc.coarse_factor * self.gsd_m for p in refined):
                continue
            refined.append(place)
            try:
                reg = register(q_grey, q_valid, m_grey, self.gsd_m, rc, m_valid, feats, query_features=qfeat,
                               coarse=sweep_regs[row])
            except RegistrationError:
                continue
            if best is None or reg.score > best[0].score:
                best = (reg, rank, row, m_win)
        ms["registration"] = 1e3 * (time.perf_counter() - t3)
        ms["registration_cpu"] = 1e3 * (time.process_time() - cpu3)
        details["sweep_peaks"] = {self.gallery.tile_ids[r]: float(p) for p, _, r, _, _, _, _ in sweeps}
        details["sweeps"] = [[int(k), float(p), float(sh)] for p, k, _, _, _, _, sh in sweeps]  # [descriptor rank, peak, sharpness]
        if best is None:
            return LocalizeResult("registration_failed", search_mode=mode, descriptor=desc, details={**details, "ms": ms})
        reg, rank, row, m_win = best
        # --- measure -----------------------------------------------------------------------------
        qc, qr = q_win.ne_to_pixel(centre[0], centre[1])
        mc, mr = reg.map_pixel(qc, qr)
        gn, ge = m_win.pixel_to_ne(mc, mr)
        ground = np.array([float(gn), float(ge)])
        g2 = self.gsd_m**2
        cov_px = reg.cov_px  # (col = east, row = south)
        cov_ne = g2 * np.array([[cov_px[1, 1], -cov_px[0, 1]], [-cov_px[1, 0], cov_px[0, 0]]]) + c.map_sigma_m**2 * np.eye(2)
        second_sim = float(sims[1]) if sims.size > 1 else -1.0
        m = self.margins(desc, int(row), float(sims[rank]), second_sim if rank == 0 else float(sims[0]))
        confidence, margin_conf = self.confidence(m["margin_" + c.confidence_margin], reg, m)
        # pseudo-position: the estimate's camera moved by the ground point's correction
        shift = ground - centre
        drone = pose_est.p_ned[:2] + shift
        h = float(-ground_h - pose_est.p_ned[2])
        drone_cov = cov_ne.copy()
        if attitude_cov_ned is not None and np.all(np.isfinite(attitude_cov_ned)):
            P = np.asarray(attitude_cov_ned, float)
            drone_cov = drone_cov + h * h * np.array([[P[1, 1], -P[1, 0]], [-P[0, 1], P[0, 0]]])
        details.update(
            tile_id=self.gallery.tile_ids[row], rank_by_descriptor=int(rank), registration_score=reg.score,
            registration_sweep_peak=reg.sweep_peak, registration_second_peak=reg.second_peak,
            registration_sharpness=reg.sharpness, registration_rotation_deg=float(np.degrees(reg.rotation_rad)),
            registration_scale=reg.scale, ecc_converged=reg.ecc_converged, margin_confidence=margin_conf, **m,
            measured_ground_ne_m=ground.tolist(), correction_m=float(np.hypot(*shift)))
        ms["total"] = 1e3 * (time.perf_counter() - t0)
        ms["total_cpu"] = 1e3 * (time.process_time() - cpu0)  # this process's CPU time: less sensitive to other load
        details["ms"] = ms
        result = LocalizeResult(
            reason="", ground_ne_m=ground, ground_h_m=ground_h, cov_ne_m2=cov_ne, ray_c=np.array([0.0, 0.0, 1.0]),
            yaw_correction_rad=reg.rotation_rad, yaw_sigma_rad=float(np.radians(c.heading_sigma_deg)), drone_ne_m=drone,
            drone_cov_ne_m2=drone_cov, confidence=confidence, tile_id=self.gallery.tile_ids[row], search_mode=mode,
            top1_similarity=float(sims[0]), top2_similarity=second_sim, registration=reg, descriptor=desc, details=details)
        # reject wrong matches before any estimator sees them
        if reg.score < c.min_registration_score or reg.sharpness < c.min_sharpness:
            result.reason = "registration_failed"
        elif mode == "prior" and prior_cov_ne is not None:
            S = np.asarray(prior_cov_ne, float) + cov_ne
            d2 = float(shift @ np.linalg.solve(S, shift))
            details["prior_mahalanobis2"] = d2
            if d2 > c.prior_gate_chi2:
                result.reason = "inconsistent_with_prior"
        return result

    def _neighbourhood(self, row: int):
        g = self.gallery
        n, e = g.centres_ne_m[row]
        half = g.tile_size_m / 2 + self.config.margin_m
        size = int(round(2 * half / self.gsd_m))
        return self.geomap.crop(n + half, e - half, size, size, snap=self._snap())

    def _snap(self) -> int:
        return int(np.lcm(self.registration.coarse_factor, self.registration.fine_factor))

    def _map_features(self, m_win, shape) -> dict:
        """The neighbourhood's orientation fields cut from the whole map's (aligned by the snap)."""
        w = self.geomap.window
        c0 = int(round((m_win.east_min_m - w.east_min_m) / w.gsd_m))
        r0 = int(round((w.north_max_m - m_win.north_max_m) / w.gsd_m))
        out = {}
        for f in (self.registration.coarse_factor, self.registration.fine_factor):
            full = self.geomap.orientation(f, self.registration.orientation_sigma_px)
            out[f] = np.ascontiguousarray(full[r0 // f : r0 // f + shape[0] // f, c0 // f : c0 // f + shape[1] // f])
        return out


class _EarlySweeps:
    """Coarse sweeps of the tiles a prior search will consider, computed on another lane
    (:mod:`sim.lanes`) while the frame's descriptor is computed on this one.

    The rows are those :meth:`FrameLocalizer.candidates` takes in a prior search
    (:meth:`~mgs2net.index.Gallery.tiles_within` the same radius), nearest to the predicted ground
    point first; the lane stops at the row it is on once :meth:`stop` is called. A coarse sweep
    is a function of the view and the tile alone, so the localiser uses one found here exactly
    where it would have computed it. Nothing runs with one lane, a global search or no usable
    query."""

    #: at most this many rows are swept ahead (a wide prior holds many tiles; the nearest are the likely ones)
    MAX_ROWS = 4

    def __init__(self, loc: "FrameLocalizer", q_grey, q_valid, rc, qfeat, prior_ne, prior_sigma_m) -> None:
        import threading

        from sim.lanes import lanes, submit

        self._done = threading.Event()
        self._future = None
        self.results: dict[int, object] = {}
        c = loc.config
        if (lanes() < 2 or qfeat is None or prior_ne is None or prior_sigma_m is None
                or prior_sigma_m > c.global_when_sigma_above_m):
            return
        g = loc.gallery
        radius = max(c.prior_sigma_k * prior_sigma_m, c.min_search_radius_m, 0.75 * float(g.stride_m))
        rows = g.tiles_within(prior_ne, radius)
        if rows.size == 0:
            return
        d = np.hypot(*(g.centres_ne_m[rows] - np.asarray(prior_ne, float)).T)
        rows = rows[np.argsort(d, kind="stable")][: self.MAX_ROWS]

        def sweep_rows():
            for row in rows:
                if self._done.is_set():
                    return
                crop = loc._neighbourhood(int(row))
                if crop is None:
                    continue
                m_grey, m_valid, m_win = crop
                feats = loc._map_features(m_win, m_grey.shape)
                try:
                    self.results[int(row)] = register(q_grey, q_valid, m_grey, loc.gsd_m, rc, m_valid, feats,
                                                      coarse_only=True, query_features=qfeat)
                except RegistrationError as err:
                    self.results[int(row)] = err

        self._future = submit(sweep_rows)

    def stop(self) -> dict[int, object]:
        """Stop after the row in progress; the rows swept: Registration or the RegistrationError raised."""
        self._done.set()
        if self._future is not None:
            self._future.result()
        return self.results


def _wrap(angle: float) -> float:
    return float((angle + np.pi) % (2 * np.pi) - np.pi)


def build_area_gallery(model, source, gallery_config, cache_dir: str | Path, map_margin_m: float = 100.0,
                       batch_size: int = 16, progress=None) -> tuple["Gallery", GeoMap]:  # noqa: F821
    """Gallery descriptors and the map of an operating area, computed once and cached.

    ``gallery_config``: :class:`sim.world.gallery.GalleryConfig` (area, tile size, overlap,
    pixels). Tiles are written (or reused) by :func:`sim.world.gallery.write_gallery` under
    ``cache_dir/tiles-<key>``; descriptors are cached as ``cache_dir/gallery-<key>-<model
    hash>.npz`` (+ ``.json``) and the map (orthophoto + DSM of the area plus
    ``map_margin_m``, at the tiles' GSD) as ``cache_dir/map-<key>.npz``. A cached gallery
    is reused only when its tile key and model fingerprint match."""
    import json as _json

    from mgs2net.data.common import ViewItem
    from mgs2net.data.depth_sources import StoredDepth
    from mgs2net.data.views import ViewDataset
    from mgs2net.evaluate import compute_descriptors
    from mgs2net.index import Gallery, GalleryError, model_fingerprint
    from sim.world.gallery import gallery_key, write_gallery
    from sim.world.georef import GroundWindow

    cache = Path(cache_dir)
    key = gallery_key(source, gallery_config)
    model_hash = model_fingerprint(model)
    gallery_path = cache / f"gallery-{key}-{model_hash}.npz"
    map_path = cache / f"map-{key}.npz"
    tiles_dir = cache / f"tiles-{key}"
    index = write_gallery(source, gallery_config, tiles_dir, progress)
    if not index["tiles"]:
        raise GalleryError(f"gallery {tiles_dir} has no tiles")
    if gallery_path.is_file() and gallery_path.with_suffix(".json").is_file():
        gallery = Gallery.load(gallery_path, expected_model_hash=model_hash)
    else:
        items = [ViewItem(tiles_dir / t["image"], t["tile_id"], i) for i, t in enumerate(index["tiles"])]
        source_depth = StoredDepth() if model.config.uses_depth else None
        desc, _ = compute_descriptors(model, ViewDataset(items, model.config.img_size_test, source_depth), batch_size, False, "gallery")
        centres = np.array([[t["centre"]["north_m"], t["centre"]["east_m"]] for t in index["tiles"]])
        gallery = Gallery(desc.numpy(), [t["tile_id"] for t in index["tiles"]], centres, gallery_config.tile_size_m,
                          gallery_config.gsd_m, gallery_config.stride_m, source.origin.as_dict(), model_hash,
                          metadata={"tiles_key": key, "source": source.fingerprint(), "params": _json.loads(gallery_config.model_dump_json())})
        gallery.save(gallery_path)
    if map_path.is_file():
        geomap = GeoMap.load(map_path)
    else:
        c = gallery_config
        win = GroundWindow.covering(source.origin, c.north_min_m - map_margin_m, c.north_max_m + map_margin_m,
                                    c.east_min_m - map_margin_m, c.east_max_m + map_margin_m, c.gsd_m)
        geomap = GeoMap.from_source(source, win, c.variant)
        cache.mkdir(parents=True, exist_ok=True)
        geomap.save(map_path)
    return gallery, geomap
