"""Procedural city: a deterministic, unbounded world generated lazily tile by tile.

Geometry (all in local NED metres around the origin):

* Street network: a lattice of street nodes, each jittered by a hash of its index, so
  blocks are irregular quadrilaterals; some blocks are cut by a diagonal street. Every
  ``arterial_every``-th line is a wide arterial.
* Land use by distance from the centre (with hash noise): downtown (perimeter blocks
  with courtyards, towers on plazas), mixed (mid-rise, houses, parks, parking), suburb
  (houses with pitched roofs and gardens, parks, forests), rural (fields, forest,
  farmsteads). A river meanders through the world.
* Buildings come from a small set of templates per zone, so blocks repeat the way
  real cities do and retrieval is not trivial.

Everything is a pure function of ``(seed, block index)``; a tile rasterizes the blocks
that touch it, so tiles meet seamlessly, and tiles are cached (LRU).
"""

from __future__ import annotations

import os
import zipfile
from collections import OrderedDict
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from navfuse.records import GeoOrigin
from sim.world.appearance import colour_box, colourise
from sim.world.base import GeometryLayers, Material, OrthoRaster, TileSource
from sim.world.georef import GroundWindow
from sim.world.noise import hash_unit
from sim.world.resample import is_aligned_crop, resample


class ProceduralCityConfig(BaseModel):
    """Parameters of the procedural city (metres)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    seed: int = 0
    block_spacing_m: float = Field(100.0, gt=30.0)
    node_jitter_m: float = Field(18.0, ge=0.0)
    street_width_m: float = Field(10.0, gt=2.0)
    arterial_width_m: float = Field(18.0, gt=2.0)
    arterial_every: int = Field(4, ge=2)
    diagonal_split_prob: float = Field(0.18, ge=0.0, le=1.0)
    downtown_radius_m: float = Field(600.0, ge=0.0)
    mixed_radius_m: float = Field(1400.0, ge=0.0)
    suburb_radius_m: float = Field(2600.0, ge=0.0)
    river_width_m: float = Field(45.0, ge=0.0)
    tile_size_m: float = Field(256.0, gt=8.0)
    native_gsd_m: float = Field(0.5, gt=0.0)
    #: generated tiles kept in memory (geometry and each capture's colours counted separately); a
    #: drone view from 300 m touches ~9 tiles, neighbouring places share most of them
    cache_tiles: int = Field(256, ge=1)
    shadow_margin_m: float = Field(48.0, ge=0.0)


@dataclass(frozen=True)
class Feature:
    """One rasterizable thing: a polygon (or disc) with a material and a height rule."""

    material: int
    polygon: object | None  # shapely geometry; None for discs
    height_m: float = 0.0
    building_id: int = 0
    object_id: int = 0
    # pitched roof: eave height, ridge rise, ridge direction (rad from east), centre (n, e), half span
    pitch: tuple[float, float, float, float, float, float] | None = None
    disc: tuple[float, float, float] | None = None  # tree: (north, east, radius)


#: how far (m) beyond its street nodes' jitter box a block's features may reach (trees
#: overhang the block by at most 2.5 m; the rest is margin)
_BLOCK_REACH_M = 12.0

_LAYER_ORDER = {  # lower is painted first
    Material.SIDEWALK: 0,
    Material.GROUND: 1,
    Material.GRASS: 1,
    Material.PARKING: 1,
    Material.PLAZA: 1,
    Material.FIELD: 1,
    Material.WATER: 2,
    Material.ROAD: 2,
    Material.TREE: 3,
    Material.ROOF_FLAT: 4,
    Material.ROOF_PITCHED: 4,
}


class ProceduralCity(TileSource):
    """The embedded default world (see module doc)."""

    kind = "procedural"

    def __init__(self, origin: GeoOrigin, config: ProceduralCityConfig | None = None) -> None:
        self._origin = origin
        self.config = config or ProceduralCityConfig()
        self._tiles: OrderedDict[tuple[int, int], GeometryLayers] = OrderedDict()
        self._colours: OrderedDict[tuple[int, int, str], tuple[np.ndarray, np.ndarray]] = OrderedDict()
        self._block_cache = lru_cache(maxsize=4096)(self._block_features)
        #: a folder of tiles another process generated (:meth:`store_tile`), read before generating one
        self.tile_store: Path | None = None

    @property
    def origin(self) -> GeoOrigin:
        return self._origin

    def fingerprint(self) -> str:
        # what the tiles are made of; the in-memory cache's size changes none of them
        return f"procedural:{self._origin.as_dict()}:{self.config.model_dump_json(exclude={'cache_tiles'})}"

    def describe(self) -> str:
        return f"procedural(seed={self.config.seed})"

    # ---------------------------------------------------------------- street lattice
    def node_ne(self, i: int, j: int) -> tuple[float, float]:
        """Street node (i, j) position (north, east) in metres."""
        c = self.config
        jn = (hash_unit(c.seed, i, j, 1) - 0.5) * 2.0 * c.node_jitter_m
        je = (hash_unit(c.seed, i, j, 2) - 0.5) * 2.0 * c.node_jitter_m
        return float(i * c.block_spacing_m + jn), float(j * c.block_spacing_m + je)

    def _line_width(self, index: int, axis: int) -> float:
        c = self.config
        if index % c.arterial_every == 0:
            return c.arterial_width_m
        return c.street_width_m * (0.8 + 0.4 * float(hash_unit(c.seed, index, axis, 3)))

    def river_east_m(self, north_m) -> np.ndarray:
        """East coordinate (m) of the river centreline at ``north_m``."""
        c = self.config
        offset = c.block_spacing_m * (6.5 + 4.0 * float(hash_unit(c.seed, 99)))
        return offset + 140.0 * np.sin(2 * np.pi * np.asarray(north_m) / 1700.0) + 60.0 * np.sin(2 * np.pi * np.asarray(north_m) / 530.0)

    def zone(self, north_m: float, east_m: float) -> str:
        c = self.config
        r = float(np.hypot(north_m, east_m)) * (0.85 + 0.3 * float(hash_unit(c.seed, int(north_m // 150), int(east_m // 150), 4)))
        if r < c.downtown_radius_m:
            return "downtown"
        if r < c.mixed_radius_m:
            return "mixed"
        if r < c.suburb_radius_m:
            return "suburb"
        return "rural"

    # ---------------------------------------------------------------- blocks
    def block_polygons(self, i: int, j: int) -> list:
        """The block(s) of lattice cell (i, j) after insetting by half the street widths."""
        from shapely.geometry import LineString, Polygon

        corners = [self.node_ne(i, j), self.node_ne(i, j + 1), self.node_ne(i + 1, j + 1), self.node_ne(i + 1, j)]
        # inset per edge: edges 0 and 2 run along rows (constant i), 1 and 3 along columns
        widths = [self._line_width(i, 0), self._line_width(j + 1, 1), self._line_width(i + 1, 0), self._line_width(j, 1)]
        pts = [np.array([e, n]) for n, e in corners]  # (x=east, y=north)
        quad = Polygon(pts)
        if not quad.is_valid or quad.area < 100:
            return []
        inset = _inset_quad(pts, [w / 2 for w in widths])
        if inset is None:
            return []
        block = Polygon(inset)
        if not block.is_valid or block.area < 200:
            return []
        c = self.config
        if hash_unit(c.seed, i, j, 5) < c.diagonal_split_prob:
            a = (pts[0] + pts[1]) / 2 if hash_unit(c.seed, i, j, 6) < 0.5 else (pts[1] + pts[2]) / 2
            b = (pts[2] + pts[3]) / 2 if hash_unit(c.seed, i, j, 6) < 0.5 else (pts[3] + pts[0]) / 2
            cut = LineString([a, b]).buffer(c.street_width_m * 0.4, cap_style="flat")
            parts = block.difference(cut)
            return [g for g in getattr(parts, "geoms", [parts]) if g.area > 200]
        return [block]

    def _block_features(self, i: int, j: int) -> tuple[Feature, ...]:
        feats: list[Feature] = []
        for k, poly in enumerate(self.block_polygons(i, j)):
            feats.extend(self._fill_block(poly, i, j, k))
        return tuple(feats)

    def _fill_block(self, poly, i: int, j: int, k: int) -> list[Feature]:
        c = self.config
        centroid = poly.centroid
        north, east = centroid.y, centroid.x
        block_id = int(hash_unit(c.seed, i, j, k, 7) * 2**30) + 1
        feats = [Feature(Material.SIDEWALK, poly, object_id=block_id)]
        river_dist = abs(east - float(self.river_east_m(north)))
        zone = self.zone(north, east)
        u = float(hash_unit(c.seed, i, j, k, 8))
        if river_dist < c.river_width_m / 2 + c.block_spacing_m * 0.6:
            use = "park"
        elif zone == "downtown":
            use = "perimeter" if u < 0.62 else "towers" if u < 0.82 else "park" if u < 0.9 else "parking"
        elif zone == "mixed":
            use = "houses" if u < 0.4 else "perimeter" if u < 0.62 else "park" if u < 0.74 else "parking" if u < 0.86 else "towers" if u < 0.92 else "pond"
        elif zone == "suburb":
            use = "houses" if u < 0.74 else "park" if u < 0.84 else "forest" if u < 0.92 else "field" if u < 0.97 else "parking"
        else:
            use = "field" if u < 0.72 else "forest" if u < 0.9 else "farm"
        rng = np.random.default_rng([c.seed, i + 2**20, j + 2**20, k, 9])
        inner = poly.buffer(-3.0)
        if inner.is_empty:
            return feats
        builder = getattr(self, f"_use_{use}")
        feats.extend(builder(inner, rng, block_id))
        return feats

    # each use returns features inside the sidewalk ring
    def _use_park(self, inner, rng, block_id):
        feats = [Feature(Material.GRASS, inner, object_id=block_id)]
        feats.extend(_trees_in(inner, rng, density_per_m2=1 / 260.0, radius=(2.5, 5.5), height=(7.0, 17.0), salt=block_id))
        return feats

    def _use_forest(self, inner, rng, block_id):
        feats = [Feature(Material.GRASS, inner, object_id=block_id)]
        feats.extend(_trees_in(inner, rng, density_per_m2=1 / 45.0, radius=(2.5, 4.5), height=(12.0, 24.0), salt=block_id))
        return feats

    def _use_field(self, inner, rng, block_id):
        return [Feature(Material.FIELD, inner, object_id=block_id)]

    def _use_pond(self, inner, rng, block_id):
        feats = self._use_park(inner, rng, block_id)[:1]
        pond = inner.buffer(-12.0)
        if not pond.is_empty:
            feats.append(Feature(Material.WATER, pond.simplify(2.0), height_m=0.0, object_id=block_id))
        return feats

    def _use_parking(self, inner, rng, block_id):
        feats = [Feature(Material.PARKING, inner, object_id=block_id)]
        ring = inner.difference(inner.buffer(-4.0))
        feats.extend(_trees_in(ring, rng, density_per_m2=1 / 120.0, radius=(2.0, 3.5), height=(6.0, 11.0), salt=block_id))
        return feats

    def _use_farm(self, inner, rng, block_id):
        feats = [Feature(Material.FIELD, inner, object_id=block_id)]
        feats.extend(self._houses(inner, rng, block_id, lot_width=(35.0, 50.0), max_houses=3))
        return feats

    def _use_houses(self, inner, rng, block_id):
        feats = [Feature(Material.GRASS, inner, object_id=block_id)]
        feats.extend(_trees_in(inner, rng, density_per_m2=1 / 500.0, radius=(2.0, 4.0), height=(6.0, 13.0), salt=block_id))
        feats.extend(self._houses(inner, rng, block_id, lot_width=(15.0, 24.0), max_houses=40))
        return feats

    def _houses(self, inner, rng, block_id, lot_width, max_houses):
        """Rows of houses from a few templates along the block's long axis."""
        from shapely import affinity
        from shapely.geometry import box

        templates = [  # (width, depth, eave, pitch rise, pitched)
            (10.0, 8.0, 4.0, 3.0, True),
            (12.0, 9.0, 6.5, 3.5, True),
            (14.0, 10.0, 3.5, 2.5, True),
            (11.0, 11.0, 7.0, 0.0, False),
            (16.0, 8.0, 6.0, 4.0, True),
        ]
        angle, (u0, u1, v0, v1), to_world = _principal_frame(inner)
        feats = []
        depth = v1 - v0
        rows = [(v0, v1)] if depth < 42 else [(v0, (v0 + v1) / 2), ((v0 + v1) / 2, v1)]
        count = 0
        for r0, r1 in rows:
            u = u0 + 2.0
            while u < u1 - 8.0 and count < max_houses:
                lot_w = float(rng.uniform(*lot_width))
                w, d, eave, rise, pitched = templates[int(rng.integers(len(templates)))]
                w = min(w, lot_w - 4.0)
                d = min(d, (r1 - r0) - 8.0)
                if w > 5.0 and d > 5.0:
                    cu = u + lot_w / 2
                    # set the house near the street side of its row
                    cv = r0 + 4.0 + d / 2 if r0 == v0 else r1 - 4.0 - d / 2
                    local = box(cu - w / 2, cv - d / 2, cu + w / 2, cv + d / 2)
                    if rng.random() < 0.25:  # L-shaped annex
                        local = local.union(box(cu - w / 2, cv - d / 2 - 4.0, cu, cv + d / 2))
                    world = to_world(local)
                    if inner.contains(world):
                        count += 1
                        bid = int(rng.integers(1, 2**30))
                        if pitched:
                            centre = to_world(affinity.translate(box(-0.1, -0.1, 0.1, 0.1), cu, cv)).centroid
                            ridge_dir = angle if w >= d else angle + np.pi / 2
                            half_span = min(w, d) / 2
                            feats.append(
                                Feature(Material.ROOF_PITCHED, world, eave + rise, bid, pitch=(eave, rise, ridge_dir, centre.y, centre.x, half_span))
                            )
                        else:
                            feats.append(Feature(Material.ROOF_FLAT, world, eave, bid))
                u += lot_w
        return feats

    def _use_perimeter(self, inner, rng, block_id):
        """Mid-rise perimeter block: a ring of buildings around a courtyard, cut into sections."""
        from shapely.geometry import box

        depth = float(rng.choice([12.0, 14.0, 16.0]))
        court = inner.buffer(-depth)
        ring = inner.difference(court) if not court.is_empty else inner
        feats = [Feature(Material.PLAZA if rng.random() < 0.5 else Material.GRASS, inner, object_id=block_id)]
        if not court.is_empty:
            feats.extend(_trees_in(court, rng, density_per_m2=1 / 300.0, radius=(2.0, 4.0), height=(6.0, 12.0), salt=block_id))
        angle, (u0, u1, v0, v1), to_world = _principal_frame(inner)
        n_sections = int(rng.integers(2, 5))
        cuts = np.sort(rng.uniform(u0, u1, n_sections - 1))
        edges = [u0 - 1, *cuts, u1 + 1]
        floors_base = int(rng.choice([4, 5, 6, 7, 8]))
        for a, b in zip(edges[:-1], edges[1:]):
            section = ring.intersection(to_world(box(a, v0 - 1, b, v1 + 1)))
            if section.area < 60:
                continue
            floors = max(3, floors_base + int(rng.integers(-1, 2)))
            feats.append(Feature(Material.ROOF_FLAT, section, floors * 3.2 + 0.8, int(rng.integers(1, 2**30))))
        return feats

    def _use_towers(self, inner, rng, block_id):
        """1–3 towers with podiums on a plaza."""
        from shapely.geometry import box

        feats = [Feature(Material.PLAZA, inner, object_id=block_id)]
        angle, (u0, u1, v0, v1), to_world = _principal_frame(inner)
        n = int(rng.integers(1, 4))
        span = (u1 - u0) / n
        for t in range(n):
            side = float(rng.uniform(18.0, 30.0))
            cu = u0 + span * (t + 0.5)
            cv = (v0 + v1) / 2 + float(rng.uniform(-5, 5))
            podium = to_world(box(cu - side / 2 - 6, cv - side / 2 - 6, cu + side / 2 + 6, cv + side / 2 + 6)).intersection(inner)
            tower = to_world(box(cu - side / 2, cv - side / 2, cu + side / 2, cv + side / 2))
            if not inner.contains(tower):
                continue
            if rng.random() < 0.6 and podium.area > 100:
                feats.append(Feature(Material.ROOF_FLAT, podium, 7.0, int(rng.integers(1, 2**30))))
            floors = int(rng.integers(12, 30))
            feats.append(Feature(Material.ROOF_FLAT, tower, floors * 3.3, int(rng.integers(1, 2**30))))
        return feats

    # ---------------------------------------------------------------- tiles
    def tile_window(self, ti: int, tj: int) -> GroundWindow:
        """Native window of tile (ti, tj): tile rows run north, tile columns east."""
        c = self.config
        n_px = int(round(c.tile_size_m / c.native_gsd_m))
        return GroundWindow(self._origin, (ti + 1) * c.tile_size_m, tj * c.tile_size_m, c.native_gsd_m, n_px, n_px)

    def tile_layers(self, ti: int, tj: int) -> GeometryLayers:
        """Geometry layers of tile (ti, tj), generated on first use and cached."""
        key = (ti, tj)
        if key in self._tiles:
            self._tiles.move_to_end(key)
            return self._tiles[key]
        stored = self._stored_tile(ti, tj)
        layers = stored[0] if stored is not None else self._rasterize_tile(ti, tj)
        self._tiles[key] = layers
        if len(self._tiles) > self.config.cache_tiles:
            self._tiles.popitem(last=False)
        return layers

    def _rasterize_tile(self, ti: int, tj: int, part: tuple[int, int, int, int] | None = None) -> GeometryLayers:
        """Geometry layers of tile (ti, tj), or of its ``part`` = (row0, col0, rows, cols)
        only: the same cells as that crop of the whole tile (the blocks that touch the part
        are painted in the same order, on the tile's pixel grid)."""
        win = self.tile_window(ti, tj)
        pr, pc, ph, pw = part if part is not None else (0, 0, win.height, win.width)
        layers = GeometryLayers(
            material=np.empty((ph, pw), dtype=np.uint8),
            height_m=np.zeros((ph, pw), dtype=np.float32),
            building_id=np.zeros((ph, pw), dtype=np.int32),
            object_id=np.zeros((ph, pw), dtype=np.int32),
        )
        layers.material[:] = self.base_material
        g = win.gsd_m
        sub = GroundWindow(self._origin, win.north_max_m - pr * g, win.east_min_m + pc * g, g, pw, ph)
        features = self.features_for_window(sub if part is not None else win)
        features.sort(key=lambda f: _LAYER_ORDER[Material(f.material)])
        if self.raster_method == "reference" and part is None:
            for feat in features:
                _rasterize_feature_reference(layers, win, feat)
        else:
            k = 0
            while k < len(features):
                if features[k].disc is None:
                    _rasterize_feature(layers, win, features[k], (pr, pc))
                    k += 1
                    continue
                run = k  # a run of trees (one layer, contiguous after the sort): one compiled call
                while run < len(features) and features[run].disc is not None:
                    run += 1
                _paint_trees(layers, win, features[k:run], (pr, pc))
                k = run
        self._paint_river(layers, win, (pr, pc))
        return layers

    #: how tiles are coloured (:data:`sim.world.appearance.COLOURISE_METHODS`; the same pixels)
    colour_method = "fast"
    #: how polygons are rasterised: ``"fast"`` (on their bounding box) or ``"reference"``
    #: (a whole-tile mask each); the same pixels
    raster_method = "fast"

    #: what lies where no feature does (streets, in the procedural city)
    base_material = Material.ROAD

    def features_for_window(self, win: GroundWindow) -> list[Feature]:
        """The features of every block that may touch ``win``.

        Block (i, j) lies inside the quadrilateral of its four street nodes, each within
        ``node_jitter_m`` of its lattice point, and its trees reach at most 2.5 m beyond
        the block: it can touch ``win`` only if [i·s − jitter − reach, (i+1)·s + jitter + reach]
        meets the window's north range (the same for east), with a reach of 12 m."""
        s = self.config.block_spacing_m
        pad = self.config.node_jitter_m + _BLOCK_REACH_M
        i0 = int(np.ceil((win.north_min_m - pad) / s - 1.0))
        i1 = int(np.floor((win.north_max_m + pad) / s))
        j0 = int(np.ceil((win.east_min_m - pad) / s - 1.0))
        j1 = int(np.floor((win.east_max_m + pad) / s))
        features: list[Feature] = []
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                features.extend(self._block_cache(i, j))
        return features

    def _paint_river(self, layers: GeometryLayers, win: GroundWindow, part: tuple[int, int] = (0, 0)) -> None:
        c = self.config
        if c.river_width_m <= 0:
            return
        ph, pw = layers.material.shape
        # the values of win.pixel_grid_ne() on the part; the river's centreline depends on
        # north only, which is the same along a row: evaluate it once per row
        north, east = win.pixel_to_ne(np.arange(part[1], part[1] + pw)[None, :], np.arange(part[0], part[0] + ph)[:, None])
        dist = np.abs(east - self.river_east_m(north))
        water = dist < c.river_width_m / 2
        bank = (dist >= c.river_width_m / 2) & (dist < c.river_width_m / 2 + 4) & (layers.building_id == 0)
        layers.material[bank & (layers.material == Material.ROAD)] = Material.GRASS
        layers.material[water] = Material.WATER
        layers.height_m[water] = 0.0
        layers.building_id[water] = 0

    # ---------------------------------------------------------------- windows
    def native_window(self, window: GroundWindow) -> GroundWindow:
        """The window on the native grid that covers ``window``."""
        g = self.config.native_gsd_m
        e0 = np.floor(window.east_min_m / g + 1e-9) * g
        n1 = np.ceil(window.north_max_m / g - 1e-9) * g
        e1 = np.ceil(window.east_max_m / g - 1e-9) * g
        n0 = np.floor(window.north_min_m / g + 1e-9) * g
        return GroundWindow(self._origin, float(n1), float(e0), g, max(1, int(round((e1 - e0) / g))), max(1, int(round((n1 - n0) / g))))

    def _tile_overlaps(self, native: GroundWindow):
        """(ti, tj, dst slices in ``native``, src slices in the tile) for every tile touched."""
        g = self.config.native_gsd_m
        t = self.config.tile_size_m
        ti0, ti1 = int(np.floor(native.north_min_m / t)), int(np.floor((native.north_max_m - 1e-9) / t))
        tj0, tj1 = int(np.floor(native.east_min_m / t)), int(np.floor((native.east_max_m - 1e-9) / t))
        for ti in range(ti0, ti1 + 1):
            for tj in range(tj0, tj1 + 1):
                tw = self.tile_window(ti, tj)
                r0 = max(0, int(round((native.north_max_m - tw.north_max_m) / g)))
                c0 = max(0, int(round((tw.east_min_m - native.east_min_m) / g)))
                tr0 = max(0, int(round((tw.north_max_m - native.north_max_m) / g)))
                tc0 = max(0, int(round((native.east_min_m - tw.east_min_m) / g)))
                hh = min(native.height - r0, tw.height - tr0)
                ww = min(native.width - c0, tw.width - tc0)
                if hh > 0 and ww > 0:
                    yield ti, tj, (slice(r0, r0 + hh), slice(c0, c0 + ww)), (slice(tr0, tr0 + hh), slice(tc0, tc0 + ww))

    _LAYER_DTYPES = {"material": np.uint8, "height_m": np.float32, "building_id": np.int32, "object_id": np.int32}

    def _assemble_layers(self, window: GroundWindow, names=tuple(_LAYER_DTYPES)) -> tuple[GeometryLayers, GroundWindow]:
        """Geometry layers on the native-grid window that covers ``window`` (and that window).

        ``names``: the layers to fill (the others are left ``None``)."""
        native = self.native_window(window)
        shape = (native.height, native.width)
        out = GeometryLayers(*[np.empty(shape, dt) if n in names else None for n, dt in self._LAYER_DTYPES.items()])
        for ti, tj, dst, src in self._tile_overlaps(native):
            tl = self.tile_layers(ti, tj)
            for name in names:
                getattr(out, name)[dst] = getattr(tl, name)[src]
        return out, native

    read_layers = _assemble_layers

    def _assemble_box(self, native: GroundWindow, box: tuple[int, int, int, int], keep: tuple[int, int]) -> GeometryLayers:
        """Layers the size of ``native`` with only ``box`` (row0, col0, h, w) filled: tiles
        already generated (and tile ``keep``, generated and cached) are copied; of the
        others only the part inside the box is rasterised, not cached (a tile's strip
        along a shadow margin costs a fraction of the tile)."""
        shape = (native.height, native.width)
        out = GeometryLayers(*[np.empty(shape, dt) for dt in self._LAYER_DTYPES.values()])
        g = native.gsd_m
        br, bc, bh, bw = box
        sub = GroundWindow(self._origin, native.north_max_m - br * g, native.east_min_m + bc * g, g, bw, bh)
        for ti, tj, dst, src in self._tile_overlaps(sub):
            full = (ti, tj) == keep or (ti, tj) in self._tiles
            if full:
                tl = self.tile_layers(ti, tj)
            else:
                tl = self._rasterize_tile(ti, tj, (src[0].start, src[1].start, src[0].stop - src[0].start, src[1].stop - src[1].start))
                src = (slice(None), slice(None))
            dst = (slice(dst[0].start + br, dst[0].stop + br), slice(dst[1].start + bc, dst[1].stop + bc))
            for name in self._LAYER_DTYPES:
                getattr(out, name)[dst] = getattr(tl, name)[src]
        return out

    def tile_colours(self, ti: int, tj: int, variant: str) -> tuple[np.ndarray, np.ndarray]:
        """Orthophoto and facade colours of tile (ti, tj) in ``variant`` (cached).

        Coloured on the tile plus a margin so that shadows cast from neighbouring tiles
        fall across the border."""
        key = (ti, tj, variant)
        if key in self._colours:
            self._colours.move_to_end(key)
            return self._colours[key]
        stored = self._stored_tile(ti, tj, variant)
        if stored is not None and stored[1] is not None:
            return self._keep_colours(key, stored[1])
        tw = self.tile_window(ti, tj)
        m = self.config.shadow_margin_m
        padded = GroundWindow.covering(self._origin, tw.north_min_m - m, tw.north_max_m + m, tw.east_min_m - m, tw.east_max_m + m, tw.gsd_m)
        native = self.native_window(padded)
        r0 = int(round((native.north_max_m - tw.north_max_m) / tw.gsd_m))
        c0 = int(round((tw.east_min_m - native.east_min_m) / tw.gsd_m))
        crop = (r0, c0, tw.height, tw.width)
        if self.colour_method == "reference":
            layers, native = self._assemble_layers(padded)
            out = colourise(layers, native, variant, self.config.seed, crop=crop, method="reference")
        else:
            box = colour_box(variant, native, crop)
            layers = self._assemble_box(native, box, (ti, tj))
            out = colourise(layers, native, variant, self.config.seed, crop=crop, method="fast", box=box)
        return self._keep_colours(key, out)

    def _keep_colours(self, key, out):
        self._colours[key] = out
        if len(self._colours) > self.config.cache_tiles:
            self._colours.popitem(last=False)
        return out

    # ---------------------------------------------------------------- tiles shared between processes
    def _tile_path(self, folder: Path, ti: int, tj: int, variant: str) -> Path:
        return Path(folder) / f"tile_{ti}_{tj}_{variant}.npz"

    def store_tile(self, ti: int, tj: int, variant: str, folder: str | Path) -> Path:
        """Generate tile (ti, tj) — geometry and ``variant`` colours — and write it into ``folder``
        (atomically: a reader sees a whole file or none) for another process's :attr:`tile_store`."""
        layers = self.tile_layers(ti, tj)
        rgb, facade = self.tile_colours(ti, tj, variant)
        path = self._tile_path(folder, ti, tj, variant)
        part = path.with_name(f".{path.name}.{os.getpid()}.part")  # processes writing the same tile: one part each
        with open(part, "wb") as fh:
            np.savez(fh, material=layers.material, height_m=layers.height_m, building_id=layers.building_id,
                     object_id=layers.object_id, rgb=rgb, facade=facade)
        os.replace(part, path)
        return path

    def _stored_tile(self, ti: int, tj: int, variant: str | None = None):
        """(geometry, colours or None) of tile (ti, tj) from :attr:`tile_store`, or None. The geometry
        is a function of the indices and the seed, so any variant's file holds it."""
        if self.tile_store is None:
            return None
        folder = Path(self.tile_store)
        paths = [self._tile_path(folder, ti, tj, variant)] if variant else sorted(folder.glob(f"tile_{ti}_{tj}_*.npz"))
        for path in paths:
            try:
                with np.load(path) as z:
                    layers = GeometryLayers(z["material"], z["height_m"], z["building_id"], z["object_id"])
                    colours = (z["rgb"], z["facade"]) if variant else None
            except (OSError, KeyError, ValueError, zipfile.BadZipFile):
                continue
            if (ti, tj) not in self._tiles:  # the geometry too, while the file is open
                self._tiles[(ti, tj)] = layers
                if len(self._tiles) > self.config.cache_tiles:
                    self._tiles.popitem(last=False)
            return layers, colours
        return None

    def read(self, window: GroundWindow, variant: str = "satellite") -> OrthoRaster:
        """Ortho + DSM + facade colours of ``window`` in capture ``variant``."""
        self._check_variant(variant)
        layers, native = self._assemble_layers(window, ("material", "height_m"))
        rgb, facade = self._assemble_colours(native, variant)
        crop = is_aligned_crop(native, window)
        if crop is not None:
            r0, c0 = crop
            sl = (slice(r0, r0 + window.height), slice(c0, c0 + window.width))
            return OrthoRaster(window, rgb[sl].copy(), layers.height_m[sl].copy(), facade[sl].copy(), layers.material[sl].copy())
        from sim.lanes import submit

        rgb_job = submit(resample, rgb, native, window)  # the low-passed colours on another lane (sim.lanes)
        height = resample(layers.height_m, native, window, nearest=True)  # keep walls as steps
        facade_out = resample(facade, native, window, nearest=True)
        material = resample(layers.material, native, window, nearest=True)
        return OrthoRaster(window, rgb_job.result(), height, facade_out, material)

    def prefetch(self, window: GroundWindow, variant: str = "satellite") -> int:
        """Generate (and cache) the geometry and colour tiles :meth:`read` of ``window`` would use,
        without assembling the window; returns how many tiles it covers. A tile is a function of
        its indices and the seed, so a later read gives the same raster either way."""
        self._check_variant(variant)
        tiles = {(ti, tj) for ti, tj, _, _ in self._tile_overlaps(self.native_window(window))}
        for ti, tj in sorted(tiles):
            self.tile_layers(ti, tj)
            self.tile_colours(ti, tj, variant)
        return len(tiles)

    def _assemble_colours(self, native: GroundWindow, variant: str) -> tuple[np.ndarray, np.ndarray]:
        rgb = np.empty((native.height, native.width, 3), np.uint8)
        facade = np.empty((native.height, native.width, 3), np.uint8)
        for ti, tj, dst, src in self._tile_overlaps(native):
            t_rgb, t_facade = self.tile_colours(ti, tj, variant)
            rgb[dst] = t_rgb[src]
            facade[dst] = t_facade[src]
        return rgb, facade


# -------------------------------------------------------------------- geometry helpers
def _inset_quad(pts: list[np.ndarray], offsets: list[float]) -> list[np.ndarray] | None:
    """Move each edge k (pts[k] → pts[k+1]) inwards by offsets[k]; return the new corners."""
    n = len(pts)
    area = 0.5 * sum(pts[k][0] * pts[(k + 1) % n][1] - pts[(k + 1) % n][0] * pts[k][1] for k in range(n))
    sign = 1.0 if area > 0 else -1.0
    lines = []
    for k in range(n):
        a, b = pts[k], pts[(k + 1) % n]
        d = b - a
        length = float(np.hypot(*d))
        if length < 1e-6:
            return None
        normal = sign * np.array([-d[1], d[0]]) / length  # inward for counter-clockwise
        lines.append((a + normal * offsets[k], d))
    out = []
    for k in range(n):
        p1, d1 = lines[k - 1]
        p2, d2 = lines[k]
        det = d1[0] * (-d2[1]) - d1[1] * (-d2[0])
        if abs(det) < 1e-9:
            return None
        rhs = p2 - p1
        t = (rhs[0] * (-d2[1]) - rhs[1] * (-d2[0])) / det
        out.append(p1 + t * d1)
    return out


def _principal_frame(poly):
    """Angle of the polygon's long axis (rad from east), its extent (u0,u1,v0,v1) and a
    function taking local (u, v) geometries to world (east, north)."""
    from shapely import affinity

    rect = poly.minimum_rotated_rectangle
    xs, ys = rect.exterior.coords.xy
    e1 = np.array([xs[1] - xs[0], ys[1] - ys[0]])
    e2 = np.array([xs[2] - xs[1], ys[2] - ys[1]])
    long_edge = e1 if np.hypot(*e1) >= np.hypot(*e2) else e2
    angle = float(np.arctan2(long_edge[1], long_edge[0]))
    cx, cy = poly.centroid.x, poly.centroid.y
    local = affinity.rotate(affinity.translate(poly, -cx, -cy), -angle, origin=(0, 0), use_radians=True)
    u0, v0, u1, v1 = local.bounds

    def to_world(geom):
        return affinity.translate(affinity.rotate(geom, angle, origin=(0, 0), use_radians=True), cx, cy)

    return angle, (u0, u1, v0, v1), to_world


def _trees_in(area, rng, density_per_m2, radius, height, salt) -> list[Feature]:
    """Tree discs scattered uniformly inside ``area`` (shapely)."""
    from shapely import prepared
    from shapely.geometry import Point

    if area.is_empty:
        return []
    count = rng.poisson(area.area * density_per_m2)
    x0, y0, x1, y1 = area.bounds
    prep = prepared.prep(area)
    feats = []
    for _ in range(count):
        x = float(rng.uniform(x0, x1))
        y = float(rng.uniform(y0, y1))
        if prep.contains(Point(x, y)):
            r = float(rng.uniform(*radius))
            feats.append(Feature(Material.TREE, None, float(rng.uniform(*height)), 0, int(rng.integers(1, 2**30)), disc=(y, x, r)))
    return feats


def _to_pixel_poly(coords, win: GroundWindow, shift: int) -> np.ndarray:
    xy = np.asarray(coords, dtype=np.float64)
    col, row = win.ne_to_pixel(xy[:, 1], xy[:, 0])
    return np.round(np.stack([col, row], axis=1) * (1 << shift)).astype(np.int32)


def _polygon_mask(geom, win: GroundWindow) -> np.ndarray | None:
    """Boolean raster of ``geom`` on the whole of ``win`` (None if it does not touch the window)."""
    import cv2

    e0, n0, e1, n1 = geom.bounds
    if e1 < win.east_min_m or e0 > win.east_max_m or n1 < win.north_min_m or n0 > win.north_max_m:
        return None
    mask = np.zeros((win.height, win.width), dtype=np.uint8)
    shift = 3
    for g in getattr(geom, "geoms", [geom]):
        if g.geom_type != "Polygon" or g.is_empty:
            continue
        cv2.fillPoly(mask, [_to_pixel_poly(g.exterior.coords, win, shift)], 1, lineType=cv2.LINE_8, shift=shift)
        holes = [_to_pixel_poly(h.coords, win, shift) for h in g.interiors]
        if holes:
            cv2.fillPoly(mask, holes, 0, lineType=cv2.LINE_8, shift=shift)
    return mask.astype(bool)


_SHIFT = 3  # fillPoly's fractional bits: vertices at 1/8 pixel


def _polygon_patch(geom, win: GroundWindow, part: tuple[int, int, int, int] | None = None) -> tuple[np.ndarray, tuple[int, int]] | None:
    """(bool raster of ``geom`` on the part of ``win`` its bounding box covers, (row0, col0)
    of that part), or None if it does not touch the window.

    The vertices are placed on the whole window's 1/8-pixel grid and then moved by whole
    pixels to the patch, so the patch is the same crop of the whole window's raster (the
    filling is integer arithmetic, invariant under whole-pixel moves, as long as the
    patch cuts the polygon only where the window does: OpenCV clips edges at the image
    border, so the patch always spans the polygon's box within the whole window). ``part``
    = (row0, col0, rows, cols): None when the box misses that part of the window."""
    import cv2

    e0, n0, e1, n1 = geom.bounds
    if e1 < win.east_min_m or e0 > win.east_max_m or n1 < win.north_min_m or n0 > win.north_max_m:
        return None
    rings = []
    for g in getattr(geom, "geoms", [geom]):
        if g.geom_type != "Polygon" or g.is_empty:
            continue
        rings.append((_to_pixel_poly(g.exterior.coords, win, _SHIFT), [_to_pixel_poly(h.coords, win, _SHIFT) for h in g.interiors]))
    if not rings:
        return None
    allpts = np.concatenate([ext for ext, _ in rings])
    lo = allpts.min(axis=0) >> _SHIFT
    hi = (allpts.max(axis=0) >> _SHIFT) + 2
    c0, r0 = max(int(lo[0]) - 1, 0), max(int(lo[1]) - 1, 0)
    c1, r1 = min(int(hi[0]) + 1, win.width), min(int(hi[1]) + 1, win.height)
    if part is not None:
        pr, pc, ph, pw = part
        if max(c0, pc) >= min(c1, pc + pw) or max(r0, pr) >= min(r1, pr + ph):
            return None
    if c0 >= c1 or r0 >= r1:
        return None
    mask = np.zeros((r1 - r0, c1 - c0), dtype=np.uint8)
    move = np.array([c0 << _SHIFT, r0 << _SHIFT], np.int32)
    for ext, holes in rings:
        cv2.fillPoly(mask, [ext - move], 1, lineType=cv2.LINE_8, shift=_SHIFT)
        if holes:
            cv2.fillPoly(mask, [h - move for h in holes], 0, lineType=cv2.LINE_8, shift=_SHIFT)
    return mask.astype(bool), (r0, c0)


def _rasterize_feature_reference(layers: GeometryLayers, win: GroundWindow, feat: Feature) -> None:
    """:func:`_rasterize_feature` through a whole-window mask per polygon (the slower
    original, kept for tests and the benchmark's baseline)."""
    if feat.disc is not None:
        _rasterize_tree(layers, win, feat)
        return
    mask = _polygon_mask(feat.polygon, win)
    if mask is None or not mask.any():
        return
    whole = (slice(0, win.height), slice(0, win.width))
    _paint_feature(layers, win, feat, mask, whole, 0, 0)


def _rasterize_feature(layers: GeometryLayers, win: GroundWindow, feat: Feature, part: tuple[int, int] = (0, 0)) -> None:
    """Paint ``feat``; ``layers`` hold the part of ``win`` whose pixel (0, 0) is the
    window's pixel ``part`` = (row, col) (the whole window by default)."""
    if feat.disc is not None:
        _rasterize_tree(layers, win, feat, part)
        return
    pr, pc = part
    ph, pw = layers.material.shape
    found = _polygon_patch(feat.polygon, win, (pr, pc, ph, pw))
    if found is None:
        return
    mask, (r0, c0) = found
    # the patch's cells inside the part
    a0, a1 = max(r0, pr), min(r0 + mask.shape[0], pr + ph)
    b0, b1 = max(c0, pc), min(c0 + mask.shape[1], pc + pw)
    mask = mask[a0 - r0 : a1 - r0, b0 - c0 : b1 - c0]
    if not mask.any():
        return
    sl = (slice(a0 - pr, a1 - pr), slice(b0 - pc, b1 - pc))
    _paint_feature(layers, win, feat, mask, sl, a0, b0, part)


def _paint_feature(layers: GeometryLayers, win: GroundWindow, feat: Feature, mask, sl, r0: int, c0: int,
                   part: tuple[int, int] = (0, 0)) -> None:
    """Write ``feat`` into ``layers`` (the part of ``win`` from its pixel ``part``) where
    ``mask`` (the ``sl`` slice of ``layers``, whose pixel (0, 0) is the window's (r0, c0)) is set."""
    layers.material[sl][mask] = feat.material
    layers.object_id[sl][mask] = feat.object_id
    if feat.material in (Material.ROOF_FLAT, Material.ROOF_PITCHED):
        layers.building_id[sl][mask] = feat.building_id
        if feat.pitch is None:
            layers.height_m[sl][mask] = feat.height_m
        else:
            eave, rise, ridge_dir, cn, ce, half_span = feat.pitch
            rows, cols = np.nonzero(mask)
            rows, cols = rows + r0, cols + c0
            north, east = win.pixel_to_ne(cols, rows)
            # distance across the ridge line
            across = -(east - ce) * np.sin(ridge_dir) + (north - cn) * np.cos(ridge_dir)
            frac = np.clip(1.0 - np.abs(across) / max(half_span, 1e-3), 0.0, 1.0)
            layers.height_m[rows - part[0], cols - part[1]] = (eave + rise * frac).astype(np.float32)
    else:
        layers.building_id[sl][mask] = 0
        layers.height_m[sl][mask] = feat.height_m


def _paint_trees(layers: GeometryLayers, win: GroundWindow, feats: list[Feature], part: tuple[int, int]) -> None:
    """:func:`_rasterize_tree` of each of ``feats`` in order, in one compiled loop (same cells)."""
    from sim.world._kernels import trees_kernel

    disc = np.array([f.disc for f in feats], dtype=np.float64).reshape(-1, 3)
    trees_kernel(layers.material, layers.height_m, layers.building_id, layers.object_id, int(part[0]), int(part[1]),
                 win.height, win.width, float(win.north_max_m), float(win.east_min_m), float(win.gsd_m),
                 np.ascontiguousarray(disc[:, 0]), np.ascontiguousarray(disc[:, 1]), np.ascontiguousarray(disc[:, 2]),
                 np.array([f.height_m for f in feats], np.float64), np.array([f.object_id for f in feats], np.int32),
                 np.uint8(Material.TREE))


def _rasterize_tree(layers: GeometryLayers, win: GroundWindow, feat: Feature, part: tuple[int, int] = (0, 0)) -> None:
    """Paint a tree disc; ``layers`` hold the part of ``win`` whose pixel (0, 0) is the
    window's pixel ``part`` = (row, col) (the whole window by default)."""
    cn, ce, r = feat.disc
    col, row = win.ne_to_pixel(cn, ce)
    rp = r / win.gsd_m
    c0, c1 = int(np.floor(col - rp)), int(np.ceil(col + rp)) + 1
    r0, r1 = int(np.floor(row - rp)), int(np.ceil(row + rp)) + 1
    pr, pc = part
    ph, pw = layers.material.shape
    c0c, c1c = max(c0, 0, pc), min(c1, win.width, pc + pw)
    r0c, r1c = max(r0, 0, pr), min(r1, win.height, pr + ph)
    if c0c >= c1c or r0c >= r1c:
        return
    rr, cc = np.mgrid[r0c:r1c, c0c:c1c]
    d2 = ((cc - col) ** 2 + (rr - row) ** 2) / (rp * rp)
    inside = d2 < 1.0
    canopy = (feat.height_m * (0.55 + 0.45 * np.sqrt(np.clip(1.0 - d2, 0, 1)))).astype(np.float32)
    sl = (slice(r0c - pr, r1c - pr), slice(c0c - pc, c1c - pc))
    sub_h = layers.height_m[sl]
    sub_b = layers.building_id[sl]
    put = inside & (sub_b == 0) & (canopy > sub_h)
    layers.material[sl][put] = Material.TREE
    layers.object_id[sl][put] = feat.object_id
    sub_h[put] = canopy[put]
