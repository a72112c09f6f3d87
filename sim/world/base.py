"""The one interface every tile source answers, and the rasters it returns.

A tile source gives, for any :class:`~sim.world.georef.GroundWindow` (local NED metres,
north-up, a requested GSD), an :class:`OrthoRaster`: the orthophoto (RGB, uint8), the
digital surface model (DSM, metres *above the origin's height*, positive up — the NED
``d`` of the surface is ``-dsm_m``) and, where the source knows buildings, a facade
colour per cell (what a camera sees on the wall of the building that stands on that
cell). Sources that know the geometry (procedural city, OpenStreetMap) render two
appearance variants of the same geometry: ``"satellite"`` and ``"drone"``.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from sim.world.georef import GroundWindow

VARIANTS = ("satellite", "drone")


class Material(IntEnum):
    """Surface classes of the geometry layers (uint8 raster values)."""

    GROUND = 0  # bare ground / unknown
    ROAD = 1
    SIDEWALK = 2
    PARKING = 3
    GRASS = 4
    TREE = 5
    WATER = 6
    FIELD = 7
    ROOF_FLAT = 8
    ROOF_PITCHED = 9
    PLAZA = 10


BUILDING_MATERIALS = (Material.ROOF_FLAT, Material.ROOF_PITCHED)


class TileSourceError(ValueError):
    """A tile source could not answer: missing tile, corrupt file, bad georeference …

    The message names the tile or the file and what was expected.
    """


class WindowOutsideSourceError(TileSourceError):
    """The requested window does not overlap the data the source holds."""


@dataclass
class GeometryLayers:
    """What stands on the ground, per cell (all ``[H, W]``).

    ``material``: :class:`Material` ids. ``height_m``: surface height above the origin
    (m, up). ``building_id``: a stable integer per building (0 = none), used to pick
    roof and facade colours. ``object_id``: stable id of a smaller object (tree, lot) for
    colour jitter.
    """

    material: np.ndarray
    height_m: np.ndarray
    building_id: np.ndarray
    object_id: np.ndarray


@dataclass
class OrthoRaster:
    """One window's orthophoto, DSM and facade colours (see module doc)."""

    window: GroundWindow
    rgb: np.ndarray  # uint8 [H, W, 3]
    dsm_m: np.ndarray  # float32 [H, W], m above origin height (up)
    facade_rgb: np.ndarray | None = None  # uint8 [H, W, 3], colour of the wall of the building on the cell
    material: np.ndarray | None = None  # uint8 [H, W], Material ids where known

    def __post_init__(self) -> None:
        h, w = self.window.height, self.window.width
        if self.rgb.shape != (h, w, 3):
            raise ValueError(f"OrthoRaster.rgb has shape {self.rgb.shape}, expected {(h, w, 3)}")
        if self.dsm_m.shape != (h, w):
            raise ValueError(f"OrthoRaster.dsm_m has shape {self.dsm_m.shape}, expected {(h, w)}")


class TileSource(abc.ABC):
    """Orthophoto + DSM for any window of the local frame (see module doc)."""

    #: short name for logs and index files
    kind: str = "source"

    @property
    @abc.abstractmethod
    def origin(self):
        """The :class:`~navfuse.records.GeoOrigin` the windows are anchored at."""

    @abc.abstractmethod
    def fingerprint(self) -> str:
        """A string that changes whenever the data or parameters behind the source change."""

    @abc.abstractmethod
    def read(self, window: GroundWindow, variant: str = "satellite") -> OrthoRaster:
        """The orthophoto and DSM of ``window`` in the appearance ``variant``."""

    def extent_ne(self) -> tuple[float, float, float, float] | None:
        """(north_min, north_max, east_min, east_max) in metres, or ``None`` if unbounded."""
        return None

    def point_info(self, north_m: float, east_m: float) -> dict:
        """What is at a point: at least ``height_m``; ``material`` where known."""
        win = GroundWindow(self.origin, north_m + 0.25, east_m - 0.25, 0.5, 1, 1)
        raster = self.read(win)
        info = {"height_m": float(raster.dsm_m[0, 0]), "rgb": raster.rgb[0, 0].tolist()}
        if raster.material is not None:
            info["material"] = Material(int(raster.material[0, 0])).name
        return info

    def _check_variant(self, variant: str) -> None:
        if variant not in VARIANTS:
            raise ValueError(f"appearance variant {variant!r} is not one of {VARIANTS}")

    def _check_overlap(self, window: GroundWindow) -> None:
        ext = self.extent_ne()
        if ext is None:
            return
        n0, n1, e0, e1 = ext
        if window.north_min_m >= n1 or window.north_max_m <= n0 or window.east_max_m <= e0 or window.east_min_m >= e1:
            raise WindowOutsideSourceError(
                f"{self.kind} source {self.describe()}: window N[{window.north_min_m:.1f}, {window.north_max_m:.1f}] "
                f"E[{window.east_min_m:.1f}, {window.east_max_m:.1f}] m lies outside its extent "
                f"N[{n0:.1f}, {n1:.1f}] E[{e0:.1f}, {e1:.1f}] m"
            )

    def describe(self) -> str:
        return self.kind
