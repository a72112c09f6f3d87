"""Frame → :class:`~navfuse.records.Fix`: describe the query frame, search the gallery of
georeferenced satellite tiles, report the best tile's centre.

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

from dataclasses import dataclass

import numpy as np

from mgs2net.calibration import ConfidenceCalibration, raw_confidence
from mgs2net.index import GalleryIndex
from navfuse.records import Fix, FixProvenance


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
