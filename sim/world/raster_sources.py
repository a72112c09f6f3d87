"""User data as tile sources: GeoTIFF (any CRS) with optional GeoTIFF DSM, an XYZ tile
folder (``z/x/y.png|jpg``, Web Mercator) and an MBTiles file (sqlite, TMS rows).

A window of the local frame is filled by computing the geodetic position of every window
pixel, converting it to the source's own pixel grid and resampling (bilinear for the
orthophoto, nearest for the DSM). Without a DSM the ground is flat at the origin height
— a documented consequence: no facades, no parallax.
"""

from __future__ import annotations

import abc
import sqlite3
from pathlib import Path

import numpy as np

from navfuse.records import GeoOrigin
from sim.world.base import OrthoRaster, TileSource, TileSourceError, WindowOutsideSourceError
from sim.world.georef import GroundWindow

WEB_MERCATOR_R = 6378137.0


def _window_lonlat(window: GroundWindow) -> tuple[np.ndarray, np.ndarray]:
    cols, rows = np.meshgrid(np.arange(window.width), np.arange(window.height))
    lat, lon = window.pixel_to_latlon(cols, rows)
    return np.asarray(lon), np.asarray(lat)


def _remap(image: np.ndarray, col: np.ndarray, row: np.ndarray, nearest: bool) -> np.ndarray:
    import cv2

    interp = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
    return cv2.remap(image, col.astype(np.float32), row.astype(np.float32), interp, borderMode=cv2.BORDER_REPLICATE)


def _apply_affine(tf, x, y):
    return tf.a * x + tf.b * y + tf.c, tf.d * x + tf.e * y + tf.f


# ------------------------------------------------------------------------------ GeoTIFF
class GeoTiffSource(TileSource):
    """A GeoTIFF orthophoto (1 or ≥3 bands, any CRS) and an optional GeoTIFF DSM (m)."""

    kind = "geotiff"

    def __init__(self, ortho_path: str | Path, origin: GeoOrigin, dsm_path: str | Path | None = None) -> None:
        self.ortho_path = Path(ortho_path)
        self.dsm_path = Path(dsm_path) if dsm_path is not None else None
        self._origin = origin
        self._ortho = _GeoRaster(self.ortho_path, "orthophoto")
        self._dsm = _GeoRaster(self.dsm_path, "DSM") if self.dsm_path is not None else None

    @property
    def origin(self) -> GeoOrigin:
        return self._origin

    def describe(self) -> str:
        return str(self.ortho_path)

    def fingerprint(self) -> str:
        parts = [f"geotiff:{self.ortho_path.resolve()}:{self.ortho_path.stat().st_mtime_ns}"]
        if self.dsm_path is not None:
            parts.append(f"{self.dsm_path.resolve()}:{self.dsm_path.stat().st_mtime_ns}")
        return "|".join(parts) + f"|{self._origin.as_dict()}"

    def native_pixel_to_lonlat(self, col, row):
        return self._ortho.pixel_to_lonlat(col, row)

    def lonlat_to_native_pixel(self, lon, lat):
        return self._ortho.lonlat_to_pixel(lon, lat)

    def read(self, window: GroundWindow, variant: str = "satellite") -> OrthoRaster:
        self._check_variant(variant)
        lon, lat = _window_lonlat(window)
        rgb = self._ortho.sample(lon, lat, nearest=False)
        if rgb.ndim == 2:
            rgb = np.repeat(rgb[..., None], 3, axis=2)
        rgb = np.clip(rgb[..., :3], 0, 255).astype(np.uint8)
        if self._dsm is not None:
            dsm = self._dsm.sample(lon, lat, nearest=True).astype(np.float32)
            if dsm.ndim == 3:
                dsm = dsm[..., 0]
            dsm = dsm - np.float32(self._origin.h_m)
        else:
            dsm = np.zeros((window.height, window.width), np.float32)
        return OrthoRaster(window, rgb, dsm)


class _GeoRaster:
    """One georeferenced raster file, read window by window."""

    def __init__(self, path: Path, role: str) -> None:
        import rasterio
        from rasterio.errors import RasterioIOError

        if not path.exists():
            raise TileSourceError(f"{role} GeoTIFF {path} does not exist")
        try:
            with rasterio.open(path) as src:
                self.crs = src.crs
                self.transform = src.transform
                self.width, self.height, self.count = src.width, src.height, src.count
                self.bounds = src.bounds
                self.nodata = src.nodata
        except RasterioIOError as exc:
            raise TileSourceError(f"{role} GeoTIFF {path} cannot be read: {exc}") from exc
        if self.crs is None:
            raise TileSourceError(f"{role} GeoTIFF {path} has no CRS: georeference it (e.g. gdal_edit.py -a_srs EPSG:XXXX)")
        if self.transform.is_identity:
            raise TileSourceError(f"{role} GeoTIFF {path} has no geotransform (identity): it is not georeferenced")
        self.path = path
        self.role = role

    def lonlat_to_pixel(self, lon, lat):
        """(lon, lat) deg → (col, row) pixel centre convention in this raster."""
        from rasterio.warp import transform

        lon = np.asarray(lon, dtype=float)
        xs, ys = transform("EPSG:4326", self.crs, lon.ravel().tolist(), np.asarray(lat, dtype=float).ravel().tolist())
        col, row = _apply_affine(~self.transform, np.asarray(xs), np.asarray(ys))
        return (np.asarray(col) - 0.5).reshape(lon.shape), (np.asarray(row) - 0.5).reshape(lon.shape)

    def pixel_to_lonlat(self, col, row):
        from rasterio.warp import transform

        col = np.asarray(col, dtype=float)
        xs, ys = _apply_affine(self.transform, col.ravel() + 0.5, np.asarray(row, dtype=float).ravel() + 0.5)
        lon, lat = transform(self.crs, "EPSG:4326", np.asarray(xs).tolist(), np.asarray(ys).tolist())
        return np.asarray(lon).reshape(col.shape), np.asarray(lat).reshape(col.shape)

    def sample(self, lon: np.ndarray, lat: np.ndarray, nearest: bool) -> np.ndarray:
        """The raster at each (lon, lat), ``[H, W]`` or ``[H, W, bands]``."""
        import rasterio
        from rasterio.errors import RasterioIOError
        from rasterio.windows import Window

        # sample the lon/lat grid sparsely to find the pixel box, then convert all points
        col, row = self.lonlat_to_pixel(lon, lat)
        c0, c1 = int(np.floor(col.min())) - 1, int(np.ceil(col.max())) + 2
        r0, r1 = int(np.floor(row.min())) - 1, int(np.ceil(row.max())) + 2
        if c1 <= 0 or r1 <= 0 or c0 >= self.width or r0 >= self.height:
            raise WindowOutsideSourceError(
                f"{self.role} GeoTIFF {self.path}: the window (pixels cols {c0}..{c1}, rows {r0}..{r1}) lies outside "
                f"the raster ({self.width}×{self.height} px, bounds {tuple(round(b, 3) for b in self.bounds)} in {self.crs})"
            )
        c0, r0 = max(c0, 0), max(r0, 0)
        c1, r1 = min(c1, self.width), min(r1, self.height)
        try:
            with rasterio.open(self.path) as src:
                data = src.read(window=Window(c0, r0, c1 - c0, r1 - r0))
        except RasterioIOError as exc:
            raise TileSourceError(f"{self.role} GeoTIFF {self.path} cannot be read: {exc}") from exc
        data = np.moveaxis(data, 0, -1).astype(np.float32)
        if data.shape[-1] == 1:
            data = data[..., 0]
        return _remap(data, col - c0, row - r0, nearest)


# ------------------------------------------------------------------------------ Web Mercator tiles
def lonlat_to_global_pixel(lon, lat, zoom: int, tile_px: int) -> tuple[np.ndarray, np.ndarray]:
    """(lon, lat) deg → global pixel (x, y) at ``zoom`` (pixel centres at integers),
    the same projection as ``mercantile.xy``/``mercantile.tile``."""
    lat = np.clip(np.asarray(lat, dtype=float), -85.05112878, 85.05112878)
    n = tile_px * 2.0**zoom
    x = (np.asarray(lon, dtype=float) + 180.0) / 360.0 * n
    y = (1.0 - np.log(np.tan(np.radians(lat)) + 1.0 / np.cos(np.radians(lat))) / np.pi) / 2.0 * n
    return x - 0.5, y - 0.5


def global_pixel_to_lonlat(x, y, zoom: int, tile_px: int) -> tuple[np.ndarray, np.ndarray]:
    n = tile_px * 2.0**zoom
    xf = (np.asarray(x, dtype=float) + 0.5) / n
    yf = (np.asarray(y, dtype=float) + 0.5) / n
    lon = xf * 360.0 - 180.0
    lat = np.degrees(np.arctan(np.sinh(np.pi * (1.0 - 2.0 * yf))))
    return lon, lat


class _WebMercatorTiles(TileSource):
    """Common window sampling over Web-Mercator tiles (XYZ scheme: y from the north)."""

    zoom: int
    tile_px: int

    @property
    def origin(self) -> GeoOrigin:
        return self._origin

    def native_pixel_to_lonlat(self, x, y):
        return global_pixel_to_lonlat(x, y, self.zoom, self.tile_px)

    def lonlat_to_native_pixel(self, lon, lat):
        return lonlat_to_global_pixel(lon, lat, self.zoom, self.tile_px)

    @abc.abstractmethod
    def _load_tile(self, x: int, y: int) -> np.ndarray | None:
        """Tile (x, y) at ``self.zoom`` as RGB uint8, or None where the source has no tile."""

    @abc.abstractmethod
    def _tile_name(self, x: int, y: int) -> str:
        """How the tile is named in error messages (a path, or an MBTiles row)."""

    def read(self, window: GroundWindow, variant: str = "satellite") -> OrthoRaster:
        self._check_variant(variant)
        lon, lat = _window_lonlat(window)
        gx, gy = lonlat_to_global_pixel(lon, lat, self.zoom, self.tile_px)
        tp = self.tile_px
        tx0, tx1 = int(np.floor((gx.min() - 1) / tp)), int(np.floor((gx.max() + 1) / tp))
        ty0, ty1 = int(np.floor((gy.min() - 1) / tp)), int(np.floor((gy.max() + 1) / tp))
        mosaic = np.zeros(((ty1 - ty0 + 1) * tp, (tx1 - tx0 + 1) * tp, 3), np.uint8)
        missing = []
        found = 0
        for ty in range(ty0, ty1 + 1):
            for tx in range(tx0, tx1 + 1):
                tile = self._load_tile(tx, ty)
                if tile is None:
                    missing.append(self._tile_name(tx, ty))
                    continue
                found += 1
                mosaic[(ty - ty0) * tp : (ty - ty0 + 1) * tp, (tx - tx0) * tp : (tx - tx0 + 1) * tp] = tile
        if found == 0:
            raise WindowOutsideSourceError(f"{self.kind} source {self.describe()}: no tile covers the window (looked for {missing[:4]}…)")
        if missing:
            raise TileSourceError(f"{self.kind} source {self.describe()}: missing tile(s) {missing[:6]} needed for the window")
        rgb = _remap(mosaic, gx - tx0 * tp, gy - ty0 * tp, nearest=False)
        return OrthoRaster(window, rgb, np.zeros((window.height, window.width), np.float32))

    def _decode(self, data: bytes, name: str) -> np.ndarray:
        import cv2

        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise TileSourceError(f"{self.kind} source {self.describe()}: tile {name} is not a readable image (corrupt?)")
        if img.shape[:2] != (self.tile_px, self.tile_px):
            raise TileSourceError(f"{self.kind} source {self.describe()}: tile {name} is {img.shape[1]}×{img.shape[0]} px, expected {self.tile_px}")
        return img[..., ::-1]


class XyzSource(_WebMercatorTiles):
    """A folder ``ROOT/z/x/y.(png|jpg|jpeg)`` of Web-Mercator tiles at one zoom."""

    kind = "xyz"

    def __init__(self, root: str | Path, zoom: int, origin: GeoOrigin, tile_px: int = 256) -> None:
        self.root = Path(root)
        if not (self.root / str(zoom)).is_dir():
            raise TileSourceError(f"XYZ folder {self.root} has no zoom level directory {self.root / str(zoom)}")
        self.zoom, self.tile_px, self._origin = int(zoom), int(tile_px), origin

    def describe(self) -> str:
        return str(self.root)

    def fingerprint(self) -> str:
        return f"xyz:{self.root.resolve()}:z{self.zoom}:{self._origin.as_dict()}"

    def _tile_name(self, x: int, y: int) -> str:
        return str(self.root / str(self.zoom) / str(x) / f"{y}.png|jpg")

    def _load_tile(self, x: int, y: int):
        for ext in (".png", ".jpg", ".jpeg"):
            path = self.root / str(self.zoom) / str(x) / f"{y}{ext}"
            if path.exists():
                return self._decode(path.read_bytes(), str(path))
        return None


class MbtilesSource(_WebMercatorTiles):
    """An MBTiles file (sqlite ``tiles`` table, TMS row order) at one zoom (default: its highest)."""

    kind = "mbtiles"

    def __init__(self, path: str | Path, origin: GeoOrigin, zoom: int | None = None, tile_px: int = 256) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise TileSourceError(f"MBTiles file {self.path} does not exist")
        try:
            with sqlite3.connect(f"file:{self.path}?mode=ro", uri=True) as db:
                zooms = [r[0] for r in db.execute("SELECT DISTINCT zoom_level FROM tiles")]
        except sqlite3.DatabaseError as exc:
            raise TileSourceError(f"MBTiles file {self.path} is not a readable MBTiles database: {exc}") from exc
        if not zooms:
            raise TileSourceError(f"MBTiles file {self.path} holds no tiles")
        if zoom is not None and zoom not in zooms:
            raise TileSourceError(f"MBTiles file {self.path} has no zoom {zoom} (has {sorted(zooms)})")
        self.zoom = int(zoom if zoom is not None else max(zooms))
        self.tile_px, self._origin = int(tile_px), origin

    def describe(self) -> str:
        return str(self.path)

    def fingerprint(self) -> str:
        return f"mbtiles:{self.path.resolve()}:{self.path.stat().st_mtime_ns}:z{self.zoom}:{self._origin.as_dict()}"

    def _tile_name(self, x: int, y: int) -> str:
        return f"z{self.zoom}/x{x}/y{y} (TMS row {2**self.zoom - 1 - y}) in {self.path}"

    def _load_tile(self, x: int, y: int):
        with sqlite3.connect(f"file:{self.path}?mode=ro", uri=True) as db:
            row = db.execute(
                "SELECT tile_data FROM tiles WHERE zoom_level=? AND tile_column=? AND tile_row=?",
                (self.zoom, x, 2**self.zoom - 1 - y),
            ).fetchone()
        if row is None:
            return None
        return self._decode(bytes(row[0]), self._tile_name(x, y))
