"""The satellite gallery: an area cut into north-up tiles on a grid, with georeference.

:func:`gallery_grid` lays the tiles out (pure); :func:`render_tile` renders one (pure);
:func:`write_gallery` is the storage layer: it writes the images, depth (``H_ref − DSM``,
see :data:`DEFAULT_H_REF_M`) and georeference of every tile and an ``index.json`` to a
cache folder, and regenerates nothing when the index already names the same source
fingerprint and parameters.

Coverage: a tile is written only when at least ``min_coverage`` (default 95 %) of it is
real map ground (the source's ``valid`` mask); the others are listed in the index as
``skipped`` with their coverage. :func:`default_area` is the map's covered box (±500 m
for an unbounded world).

Crash safety: every file is written to a temporary name and renamed; a tile's ``.json``
(which carries the gallery key) is written after its image and depth, and ``index.json``
after every tile. An interrupted run therefore leaves no index, and the next run with the
same source and parameters keeps the finished tiles (and the skip markers) and renders
only the rest.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from sim.world.base import TileSource
from sim.world.georef import GroundWindow

#: Reference height (m above the origin) of the virtual nadir orthographic camera whose
#: depth a satellite tile carries: depth = H_ref − DSM.
DEFAULT_H_REF_M = 300.0
INDEX_NAME = "index.json"


class GalleryConfig(BaseModel):
    """Area (local NE metres) and tiling of a gallery."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    north_min_m: float
    north_max_m: float
    east_min_m: float
    east_max_m: float
    tile_size_m: float = Field(200.0, gt=1.0)
    overlap: float = Field(0.5, ge=0.0, lt=1.0)
    image_px: int = Field(256, ge=8)
    variant: str = "satellite"
    h_ref_m: float = DEFAULT_H_REF_M
    jpeg_quality: int = Field(92, ge=10, le=100)
    #: a tile is written when at least this share of it is real map ground
    min_coverage: float = Field(0.95, ge=0.0, le=1.0)
    #: Optional corridor: only tiles whose centre lies within ``corridor_radius_m`` of one of these
    #: (N, E) points are part of the gallery (a flight's path, sampled densely), not the whole box.
    corridor_ne_m: list[tuple[float, float]] | None = None
    corridor_radius_m: float = Field(0.0, ge=0.0)

    @model_validator(mode="after")
    def _check_area(self):
        if self.north_max_m <= self.north_min_m or self.east_max_m <= self.east_min_m:
            raise ValueError(
                f"gallery area N[{self.north_min_m}, {self.north_max_m}] E[{self.east_min_m}, {self.east_max_m}] m is empty"
            )
        return self

    @property
    def gsd_m(self) -> float:
        return self.tile_size_m / self.image_px

    @property
    def stride_m(self) -> float:
        return self.tile_size_m * (1.0 - self.overlap)


@dataclass(frozen=True)
class TileSpec:
    """One gallery tile: id (zero-padded), grid row/column (row 0 north), window."""

    tile_id: str
    row: int
    col: int
    window: GroundWindow


def gallery_grid(origin, config: GalleryConfig) -> list[TileSpec]:
    """Tile windows covering the area, row-major from the north-west corner."""
    stride = config.stride_m
    n_rows = max(1, int(np.ceil((config.north_max_m - config.north_min_m - config.tile_size_m) / stride)) + 1)
    n_cols = max(1, int(np.ceil((config.east_max_m - config.east_min_m - config.tile_size_m) / stride)) + 1)
    width = len(str(n_rows * n_cols))
    corridor = np.asarray(config.corridor_ne_m, float) if config.corridor_ne_m else None
    specs = []
    for r in range(n_rows):
        for c in range(n_cols):
            north_c = config.north_max_m - config.tile_size_m / 2 - r * stride
            east_c = config.east_min_m + config.tile_size_m / 2 + c * stride
            if corridor is not None and np.min(np.hypot(corridor[:, 0] - north_c, corridor[:, 1] - east_c)) > config.corridor_radius_m:
                continue
            win = GroundWindow.centred(origin, north_c, east_c, config.tile_size_m, config.gsd_m)
            specs.append(TileSpec(f"{r * n_cols + c:0{max(4, width)}d}", r, c, win))
    return specs


def render_tile(source: TileSource, window: GroundWindow, variant: str = "satellite", h_ref_m: float = DEFAULT_H_REF_M):
    """(rgb uint8, depth float32 = H_ref − DSM, georeference dict) of one tile window.

    The georeference holds ``coverage``: the share of the tile that is real map ground."""
    raster = source.read(window, variant)
    depth = (h_ref_m - raster.dsm_m).astype(np.float32)
    georef = window.georeference()
    georef["coverage"] = raster.coverage
    georef["h_ref_m"] = h_ref_m
    georef["depth"] = "H_ref - DSM (m): depth of a nadir orthographic view from H_ref above the origin"
    return raster.rgb, depth, georef


def gallery_key(source: TileSource, config: GalleryConfig) -> str:
    """Hash of the source fingerprint and the gallery parameters."""
    text = source.fingerprint() + "|" + config.model_dump_json()
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def default_area(source: TileSource, margin_m: float = 0.0) -> tuple[float, float, float, float]:
    """(north_min, north_max, east_min, east_max) m: the box of the map's covered cells
    (``margin_m`` inside it), or ±500 m around the origin for an unbounded world."""
    from sim.world.coverage import covered_area, has_coverage

    if not has_coverage(source):
        return (-500.0, 500.0, -500.0, 500.0)

    box = covered_area(source)["box_ne"]
    if box is None:
        raise ValueError(f"{source.describe()}: no covered ground anywhere (the whole map is no-data)")
    n0, n1, e0, e1 = box
    return (n0 + margin_m, n1 - margin_m, e0 + margin_m, e1 - margin_m)


def _atomic_write(path: Path, write) -> None:
    """Write through ``write(tmp_path)`` and rename onto ``path`` (never a half file)."""
    import os
    import threading

    path.parent.mkdir(parents=True, exist_ok=True)
    # One temporary name per process and thread: campaign workers building the same cached gallery
    # at once must not rename each other's half-written files.
    tmp = path.with_name(f".{path.stem}.{os.getpid()}-{threading.get_ident()}.tmp{path.suffix}")
    write(tmp)
    os.replace(tmp, path)


def write_image(path: Path, rgb: np.ndarray, jpeg_quality: int = 92) -> None:
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if path.suffix.lower() in (".jpg", ".jpeg") else []
    if not cv2.imwrite(str(path), np.ascontiguousarray(rgb[..., ::-1]), params):
        raise OSError(f"could not write image {path}")


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def write_gallery(source: TileSource, config: GalleryConfig, out_dir: str | Path, progress=None) -> dict:
    """Write (or reuse, or resume) the gallery in ``out_dir``; returns the index (see
    module doc): ``tiles`` (written), ``skipped`` (under ``min_coverage``), ``resumed``
    (tiles kept from an interrupted run), ``reused`` (the whole gallery was up to date).

    ``progress``: optional callable ``(done, total)`` for a progress bar. Raises
    ``ValueError`` when no tile of the area is covered enough (naming the map's extent).
    """
    out = Path(out_dir)
    key = gallery_key(source, config)
    index_path = out / INDEX_NAME
    if index_path.exists():
        try:
            index = json.loads(index_path.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"gallery index {index_path} is not valid JSON: {exc}") from exc
        if index.get("key") == key and all((out / t["image"]).exists() for t in index.get("tiles", [])):
            index["reused"] = True
            return index
        index_path.unlink()  # from here on the folder is a gallery in the making
    area = GroundWindow(source.origin, config.north_max_m, config.east_min_m, 1.0,
                        max(1, int(config.east_max_m - config.east_min_m)), max(1, int(config.north_max_m - config.north_min_m)))
    if not source.overlaps(area):
        ext = source.extent_ne()
        raise ValueError(
            f"gallery of {source.describe()}: the area N[{config.north_min_m:.0f}, {config.north_max_m:.0f}] "
            f"E[{config.east_min_m:.0f}, {config.east_max_m:.0f}] m lies wholly off the map, which covers "
            f"N[{ext[0]:.0f}, {ext[1]:.0f}] E[{ext[2]:.0f}, {ext[3]:.0f}] m around the origin {source.origin.lat_deg:.6f}, "
            f"{source.origin.lon_deg:.6f}: leave --lat/--lon and the area out (the map's centre) or move them"
        )
    specs = gallery_grid(source.origin, config)
    tiles, skipped, resumed = [], [], 0
    for k, spec in enumerate(specs):
        image = Path("tiles") / f"{spec.tile_id}.jpg"
        meta_path, skip_path = out / image.with_suffix(".json"), out / image.with_suffix(".skipped.json")
        done = _read_json(meta_path)
        if done is not None and done.get("gallery_key") == key and (out / image).exists() and (out / image.with_suffix(".depth.npy")).exists():
            tiles.append(done["entry"])
            resumed += 1
        elif (mark := _read_json(skip_path)) is not None and mark.get("gallery_key") == key:
            skipped.append(mark["entry"])
            resumed += 1
        elif not source.overlaps(spec.window):  # wholly off the map: nothing to read
            entry = {"tile_id": spec.tile_id, "row": spec.row, "col": spec.col, "coverage": 0.0,
                     "centre": spec.window.georeference()["centre"]}
            skipped.append(entry)
        else:
            rgb, depth, georef = render_tile(source, spec.window, config.variant, config.h_ref_m)
            entry = {"tile_id": spec.tile_id, "row": spec.row, "col": spec.col, "image": str(image), **georef}
            if georef["coverage"] < config.min_coverage:
                entry = {k2: entry[k2] for k2 in ("tile_id", "row", "col", "coverage", "centre")}
                _atomic_write(skip_path, lambda p, e=entry: p.write_text(json.dumps({"gallery_key": key, "entry": e})))
                skipped.append(entry)
            else:
                _atomic_write(out / image, lambda p: write_image(p, rgb, config.jpeg_quality))
                _atomic_write(out / image.with_suffix(".depth.npy"), lambda p: np.save(p, depth))
                _atomic_write(meta_path, lambda p, e=entry: p.write_text(json.dumps({**georef, "gallery_key": key, "entry": e}, indent=1)))
                tiles.append(entry)
        if progress is not None:
            progress(k + 1, len(specs))
    if not tiles:
        ext = source.extent_ne()
        where = "" if ext is None else f"; the map covers N[{ext[0]:.0f}, {ext[1]:.0f}] E[{ext[2]:.0f}, {ext[3]:.0f}] m"
        raise ValueError(
            f"gallery of {source.describe()}: none of the {len(specs)} tiles of N[{config.north_min_m:.0f}, {config.north_max_m:.0f}] "
            f"E[{config.east_min_m:.0f}, {config.east_max_m:.0f}] m is covered ≥ {100 * config.min_coverage:.0f} % "
            f"(best {100 * max((t['coverage'] for t in skipped), default=0):.0f} %){where}: move the area onto the map or lower --min-coverage"
        )
    keep = {t["tile_id"] for t in tiles} | {t["tile_id"] for t in skipped}
    for stale in (out / "tiles").glob("*"):
        if stale.name.split(".")[0] not in keep:
            stale.unlink()
    index = {
        "key": key,
        "source": source.fingerprint(),
        "params": config.model_dump(),
        "gsd_m": config.gsd_m,
        "origin": source.origin.as_dict(),
        "tiles": tiles,
        "skipped": skipped,
    }
    _atomic_write(index_path, lambda p: p.write_text(json.dumps(index, indent=1)))
    index["reused"] = False
    index["resumed"] = resumed
    return index
