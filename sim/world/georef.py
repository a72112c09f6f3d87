"""Georeferenced ground windows in the local NED frame.

A :class:`GroundWindow` is a north-up raster grid on the local tangent plane of a
:class:`~navfuse.records.GeoOrigin`: ``width``×``height`` pixels of ``gsd_m`` metres,
whose top-left pixel *corner* is at (``north_max_m``, ``east_min_m``). Pixel
coordinates follow OpenCV: integer (col, row) is the centre of a pixel, so the centre
of pixel (0, 0) lies at (north_max − gsd/2, east_min + gsd/2).

Everything outside the tile sources works in these local metres; only the sources
convert to Web Mercator or to a GeoTIFF's CRS.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from navfuse.records import GeoOrigin


@dataclass(frozen=True)
class GroundWindow:
    """North-up raster window on the local NED plane (metres, see module doc)."""

    origin: GeoOrigin
    north_max_m: float
    east_min_m: float
    gsd_m: float
    width: int
    height: int

    def __post_init__(self) -> None:
        if not self.gsd_m > 0:
            raise ValueError(f"GroundWindow.gsd_m={self.gsd_m} must be > 0")
        if self.width < 1 or self.height < 1:
            raise ValueError(f"GroundWindow size {self.width}x{self.height} must be at least 1x1 px")

    @classmethod
    def centred(cls, origin: GeoOrigin, north_m: float, east_m: float, size_m: float, gsd_m: float) -> "GroundWindow":
        """Square window of side ``size_m`` centred on (north_m, east_m)."""
        n_px = max(1, int(round(size_m / gsd_m)))
        half = n_px * gsd_m / 2.0
        return cls(origin, north_m + half, east_m - half, gsd_m, n_px, n_px)

    @classmethod
    def covering(cls, origin: GeoOrigin, north_min: float, north_max: float, east_min: float, east_max: float, gsd_m: float) -> "GroundWindow":
        """Smallest window of pixel size ``gsd_m`` covering the given NE box (m)."""
        width = max(1, int(np.ceil((east_max - east_min) / gsd_m)))
        height = max(1, int(np.ceil((north_max - north_min) / gsd_m)))
        return cls(origin, float(north_max), float(east_min), gsd_m, width, height)

    # -- extents -------------------------------------------------------------------
    @property
    def north_min_m(self) -> float:
        return self.north_max_m - self.height * self.gsd_m

    @property
    def east_max_m(self) -> float:
        return self.east_min_m + self.width * self.gsd_m

    @property
    def centre_ne(self) -> tuple[float, float]:
        return (self.north_max_m - self.height * self.gsd_m / 2.0, self.east_min_m + self.width * self.gsd_m / 2.0)

    # -- pixel <-> local metres ----------------------------------------------------
    def pixel_to_ne(self, col, row) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (centre convention) → (north, east) metres."""
        north = self.north_max_m - (np.asarray(row, dtype=float) + 0.5) * self.gsd_m
        east = self.east_min_m + (np.asarray(col, dtype=float) + 0.5) * self.gsd_m
        return north, east

    def ne_to_pixel(self, north, east) -> tuple[np.ndarray, np.ndarray]:
        """(north, east) metres → pixel (col, row), centre convention."""
        col = (np.asarray(east, dtype=float) - self.east_min_m) / self.gsd_m - 0.5
        row = (self.north_max_m - np.asarray(north, dtype=float)) / self.gsd_m - 0.5
        return col, row

    def pixel_grid_ne(self) -> tuple[np.ndarray, np.ndarray]:
        """(north, east) of every pixel centre, each ``[height, width]``."""
        cols, rows = np.meshgrid(np.arange(self.width), np.arange(self.height))
        return self.pixel_to_ne(cols, rows)

    # -- pixel <-> geodetic --------------------------------------------------------
    def pixel_to_latlon(self, col, row) -> tuple[np.ndarray, np.ndarray]:
        """Pixel → (lat_deg, lon_deg) of the ground point (local plane, d = 0)."""
        north, east = self.pixel_to_ne(col, row)
        lat, lon, _ = self.origin.to_geodetic(np.stack(np.broadcast_arrays(north, east, np.zeros_like(north)), axis=-1))
        return lat, lon

    def latlon_to_pixel(self, lat_deg, lon_deg) -> tuple[np.ndarray, np.ndarray]:
        """(lat_deg, lon_deg) → pixel (col, row) through the local NED plane."""
        p = self.origin.to_ned(lat_deg, lon_deg, np.zeros_like(np.asarray(lat_deg, dtype=float)))
        return self.ne_to_pixel(p[..., 0], p[..., 1])

    def georeference(self) -> dict:
        """Centre and corner lat/lon (deg), GSD (m) and size — for index files and JSON."""
        corners_px = {
            "top_left": (-0.5, -0.5),
            "top_right": (self.width - 0.5, -0.5),
            "bottom_right": (self.width - 0.5, self.height - 0.5),
            "bottom_left": (-0.5, self.height - 0.5),
        }
        corners = {}
        for name, (c, r) in corners_px.items():
            lat, lon = self.pixel_to_latlon(c, r)
            corners[name] = {"lat_deg": float(lat), "lon_deg": float(lon)}
        c_lat, c_lon = self.pixel_to_latlon((self.width - 1) / 2.0, (self.height - 1) / 2.0)
        n_c, e_c = self.centre_ne
        return {
            "centre": {"lat_deg": float(c_lat), "lon_deg": float(c_lon), "north_m": n_c, "east_m": e_c},
            "corners": corners,
            "gsd_m": self.gsd_m,
            "width": self.width,
            "height": self.height,
            "north_max_m": self.north_max_m,
            "east_min_m": self.east_min_m,
            "origin": self.origin.as_dict(),
        }
