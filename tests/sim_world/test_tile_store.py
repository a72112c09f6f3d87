"""The procedural city's tiles shared between processes (``store_tile`` / ``tile_store``).

A tile is a function of its indices and the world's seed: a world that reads the tiles
another world generated — in another order, with other tiles cached around them — must
give the same raster as a world that generates everything itself, to the last bit.
"""

from __future__ import annotations

import numpy as np

from navfuse.records import GeoOrigin
from sim.world.georef import GroundWindow
from sim.world.procedural import ProceduralCity

ORIGIN = GeoOrigin(60.0, 25.0, 0.0)


def test_a_read_from_stored_tiles_equals_a_read_that_generates_them(tmp_path):
    # 200 × 200 m inside tile rows 1–2 and columns −1–0 of the 256 m tile grid (row i covers
    # north 256·i … 256·(i + 1) m, column j east 256·j … 256·(j + 1) m)
    win = GroundWindow.covering(ORIGIN, 400.0, 600.0, -100.0, 100.0, 1.0)
    ref = ProceduralCity(ORIGIN).read(win, "drone")
    maker = ProceduralCity(ORIGIN)
    for ti, tj in [(2, 0), (1, -1), (2, -1), (1, 0)]:  # not the order a read takes them
        maker.store_tile(ti, tj, "drone", tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "tile_1_-1_drone.npz", "tile_1_0_drone.npz", "tile_2_-1_drone.npz", "tile_2_0_drone.npz"]
    reader = ProceduralCity(ORIGIN)
    reader.tile_store = tmp_path
    got = reader.read(win, "drone")
    for name in ("rgb", "dsm_m", "facade_rgb", "material"):
        assert np.array_equal(getattr(got, name), getattr(ref, name)), name
    # the reader generated nothing: its four geometry tiles are the stored ones
    assert sorted(reader._tiles) == [(1, -1), (1, 0), (2, -1), (2, 0)]


def test_a_missing_or_partial_file_is_generated_instead(tmp_path):
    win = GroundWindow.covering(ORIGIN, 10.0, 60.0, 10.0, 60.0, 1.0)  # inside tile (0, 0) alone
    (tmp_path / "tile_0_0_drone.npz").write_bytes(b"not a tile")  # e.g. another process's crash
    reader = ProceduralCity(ORIGIN)
    reader.tile_store = tmp_path
    got = reader.read(win, "drone")
    ref = ProceduralCity(ORIGIN).read(win, "drone")
    assert np.array_equal(got.rgb, ref.rgb) and np.array_equal(got.dsm_m, ref.dsm_m)
