"""The satellite gallery: an area cut into north-up tiles on a grid, with georeference.

:func:`gallery_grid` lays the tiles out (pure); :func:`render_tile` renders one (pure);
:func:`write_gallery` is the storage layer: it writes the images, depth (``H_ref − DSM``,
see :data:`DEFAULT_H_REF_M`) and georeference of every tile and an ``index.json`` to a
cache folder, and regenerates nothing when the index already names the same source
fingerprint and parameters.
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
    specs = []
    for r in range(n_rows):
        for c in range(n_cols):
            north_c = config.north_max_m - config.tile_size_m / 2 - r * stride
            east_c = config.east_min_m + config.tile_size_m / 2 + c * stride
            win = GroundWindow.centred(origin, north_c, east_c, config.tile_size_m, config.gsd_m)
            specs.append(TileSpec(f"{r * n_cols + c:0{max(4, width)}d}", r, c, win))
    return specs


def render_tile(source: TileSource, window: GroundWindow, variant: str = "satellite", h_ref_m: float = DEFAULT_H_REF_M):
    """(rgb uint8, depth float32 = H_ref − DSM, georeference dict) of one tile window."""
    raster = source.read(window, variant)
    depth = (h_ref_m - raster.dsm_m).astype(np.float32)
    georef = window.georeference()
    georef["h_ref_m"] = h_ref_m
    georef["depth"] = "H_ref - DSM (m): depth of a nadir orthographic view from H_ref above the origin"
    return raster.rgb, depth, georef


def gallery_key(source: TileSource, config: GalleryConfig) -> str:
    """Hash of the source fingerprint and the gallery parameters."""
    text = source.fingerprint() + "|" + config.model_dump_json()
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def write_image(path: Path, rgb: np.ndarray, jpeg_quality: int = 92) -> None:
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if path.suffix.lower() in (".jpg", ".jpeg") else []
    if not cv2.imwrite(str(path), np.ascontiguousarray(rgb[..., ::-1]), params):
        raise OSError(f"could not write image {path}")


def write_gallery(source: TileSource, config: GalleryConfig, out_dir: str | Path, progress=None) -> dict:
    """Write (or reuse) the gallery in ``out_dir``; returns the index (see module doc).

    ``progress``: optional callable ``(done, total)`` for a progress bar.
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
    specs = gallery_grid(source.origin, config)
    tiles = []
    for k, spec in enumerate(specs):
        rgb, depth, georef = render_tile(source, spec.window, config.variant, config.h_ref_m)
        image = Path("tiles") / f"{spec.tile_id}.jpg"
        write_image(out / image, rgb, config.jpeg_quality)
        np.save(out / image.with_suffix(".depth.npy"), depth)
        (out / image.with_suffix(".json")).write_text(json.dumps(georef, indent=1))
        tiles.append({"tile_id": spec.tile_id, "row": spec.row, "col": spec.col, "image": str(image), **georef})
        if progress is not None:
            progress(k + 1, len(specs))
    index = {
        "key": key,
        "source": source.fingerprint(),
        "params": config.model_dump(),
        "gsd_m": config.gsd_m,
        "origin": source.origin.as_dict(),
        "tiles": tiles,
    }
    out.mkdir(parents=True, exist_ok=True)
    index_path.write_text(json.dumps(index, indent=1))
    index["reused"] = False
    return index
