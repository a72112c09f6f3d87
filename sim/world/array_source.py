"""A tile source over in-memory arrays already on the local grid (tests, user rasters)."""

from __future__ import annotations

import numpy as np

from navfuse.records import GeoOrigin
from sim.world.base import OrthoRaster, TileSource, TileSourceError
from sim.world.georef import GroundWindow
from sim.world.resample import is_aligned_crop, resample


class ArraySource(TileSource):
    """Ortho (uint8 ``[H, W, 3]``) and DSM (m, up; ``None`` → flat 0 m) on ``window``.

    ``facade_rgb`` optionally gives wall colours per cell. Outside the arrays the source
    refuses to answer (:class:`WindowOutsideSourceError`). Both variants return the same
    pixels: an array source has one capture.
    """

    kind = "array"

    def __init__(self, window: GroundWindow, rgb: np.ndarray, dsm_m: np.ndarray | None = None,
                 facade_rgb: np.ndarray | None = None, name: str = "arrays") -> None:
        if rgb.shape != (window.height, window.width, 3):
            raise TileSourceError(f"array source {name}: rgb shape {rgb.shape} does not match the window {(window.height, window.width, 3)}")
        self.window = window
        self.rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
        self.dsm_m = np.zeros((window.height, window.width), np.float32) if dsm_m is None else np.asarray(dsm_m, np.float32)
        self.facade_rgb = facade_rgb
        self.name = name

    @property
    def origin(self) -> GeoOrigin:
        return self.window.origin

    def fingerprint(self) -> str:
        import hashlib

        digest = hashlib.sha1(self.rgb.tobytes() + self.dsm_m.tobytes()).hexdigest()[:16]
        return f"array:{self.name}:{digest}"

    def describe(self) -> str:
        return f"array({self.name})"

    def extent_ne(self):
        w = self.window
        return (w.north_min_m, w.north_max_m, w.east_min_m, w.east_max_m)

    def read(self, window: GroundWindow, variant: str = "satellite") -> OrthoRaster:
        self._check_variant(variant)
        self._check_overlap(window)
        crop = is_aligned_crop(self.window, window)
        if crop is not None:
            r0, c0 = crop
            sl = (slice(r0, r0 + window.height), slice(c0, c0 + window.width))
            facade = None if self.facade_rgb is None else self.facade_rgb[sl].copy()
            return OrthoRaster(window, self.rgb[sl].copy(), self.dsm_m[sl].copy(), facade)
        facade = None if self.facade_rgb is None else resample(self.facade_rgb, self.window, window, nearest=True)
        return OrthoRaster(
            window,
            resample(self.rgb, self.window, window),
            resample(self.dsm_m, self.window, window, nearest=True),
            facade,
        )
