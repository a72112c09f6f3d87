"""Build a tile source from a kind name and paths (the CLI and scenario files use this)."""

from __future__ import annotations

from pathlib import Path

from navfuse.records import GeoOrigin
from sim.world.base import TileSource

SOURCE_KINDS = ("procedural", "osm", "geotiff", "xyz", "mbtiles")

#: The default scenario's origin: central Helsinki, ground at 0 m.
HELSINKI = GeoOrigin(60.1699, 24.9384, 0.0)


def make_source(kind: str, origin: GeoOrigin = HELSINKI, path: str | Path | None = None, dsm_path: str | Path | None = None,
                zoom: int | None = None, seed: int = 0) -> TileSource:
    """A tile source of ``kind`` anchored at ``origin`` (see :data:`SOURCE_KINDS`)."""
    if kind == "procedural":
        from sim.world.procedural import ProceduralCity, ProceduralCityConfig

        return ProceduralCity(origin, ProceduralCityConfig(seed=seed))
    if kind == "osm":
        from sim.world.osm import OsmSource, bundled_helsinki_pbf

        return OsmSource(origin, path if path is not None else bundled_helsinki_pbf(), seed=seed)
    if path is None:
        raise ValueError(f"tile source {kind!r} needs a path (--path)")
    if kind == "geotiff":
        from sim.world.raster_sources import GeoTiffSource

        return GeoTiffSource(path, origin, dsm_path)
    if kind == "xyz":
        from sim.world.raster_sources import XyzSource

        if zoom is None:
            raise ValueError("tile source 'xyz' needs a zoom level (--zoom)")
        return XyzSource(path, zoom, origin)
    if kind == "mbtiles":
        from sim.world.raster_sources import MbtilesSource

        return MbtilesSource(path, origin, zoom)
    raise ValueError(f"tile source kind {kind!r} is not one of {SOURCE_KINDS}")
