"""Procedural city: determinism, appearance variants, structure, seamless tiles."""

import numpy as np
import pytest

from sim.world.base import Material
from sim.world.georef import GroundWindow
from sim.world.procedural import ProceduralCity, ProceduralCityConfig


@pytest.fixture(scope="module")
def city():
    from navfuse.records import GeoOrigin

    return ProceduralCity(GeoOrigin(60.1699, 24.9384, 0.0), ProceduralCityConfig(seed=3))


def test_same_seed_gives_identical_tiles(origin):
    win = GroundWindow.centred(origin, 40.0, -60.0, 120.0, 0.5)
    a = ProceduralCity(origin, ProceduralCityConfig(seed=3)).read(win, "satellite")
    b = ProceduralCity(origin, ProceduralCityConfig(seed=3)).read(win, "satellite")
    assert np.array_equal(a.rgb, b.rgb)
    assert np.array_equal(a.dsm_m, b.dsm_m)


def test_other_seed_gives_other_city(origin, city):
    win = GroundWindow.centred(origin, 40.0, -60.0, 120.0, 0.5)
    other = ProceduralCity(origin, ProceduralCityConfig(seed=4)).read(win)
    assert np.mean(np.abs(other.dsm_m - city.read(win).dsm_m)) > 1.0  # metres


def test_drone_and_satellite_captures_differ_in_pixels_not_in_geometry(origin, city):
    win = GroundWindow.centred(origin, 0.0, 0.0, 200.0, 0.5)
    sat = city.read(win, "satellite")
    drone = city.read(win, "drone")
    assert np.array_equal(sat.dsm_m, drone.dsm_m)
    mad = np.mean(np.abs(sat.rgb.astype(float) - drone.rgb.astype(float)))
    assert mad > 15.0  # DN (of 255): other sun, season, cars, grain and colour response
    identical = np.mean(np.all(sat.rgb == drone.rgb, axis=-1))
    assert identical < 0.01


def test_tiles_meet_seamlessly(origin, city):
    t = city.config.tile_size_m
    across = GroundWindow(origin, t + 20.0, -20.0, 0.5, 80, 80)  # straddles four tiles
    whole = city.read(across)
    left = city.read(GroundWindow(origin, t + 20.0, -20.0, 0.5, 40, 80))
    right = city.read(GroundWindow(origin, t + 20.0, 0.0, 0.5, 40, 80))
    assert np.array_equal(whole.rgb[:, :40], left.rgb)
    assert np.array_equal(whole.rgb[:, 40:], right.rgb)
    assert np.array_equal(whole.dsm_m[:, 40:], right.dsm_m)


def test_city_centre_has_streets_towers_midrise_trees_and_parking(origin, city):
    layers, _ = city.read_layers(GroundWindow.centred(origin, 0.0, 0.0, 500.0, 0.5))
    share = {m.name: float(np.mean(layers.material == m)) for m in Material}
    assert share["ROAD"] > 0.1
    assert share["ROOF_FLAT"] > 0.1
    assert share["TREE"] > 0.005
    roofs = layers.height_m[layers.building_id > 0]
    assert roofs.max() > 40.0  # towers
    assert np.percentile(roofs, 25) < 25.0  # and mid-rise
    n_buildings = len(np.unique(layers.building_id)) - 1
    assert n_buildings > 30


def test_suburb_has_pitched_roof_houses(origin, city):
    layers, _ = city.read_layers(GroundWindow.centred(origin, 0.0, 1900.0, 400.0, 0.5))
    pitched = layers.material == Material.ROOF_PITCHED
    assert pitched.mean() > 0.02
    assert np.median(layers.height_m[pitched]) < 12.0


def test_streets_are_not_a_perfect_grid(city):
    nodes = np.array([city.node_ne(i, j) for i in range(5) for j in range(5)])
    spacing = city.config.block_spacing_m
    offsets = nodes - spacing * np.array([[i, j] for i in range(5) for j in range(5)])
    assert np.std(offsets) > 5.0  # metres of jitter


def test_point_info_reports_height_and_material(origin, city):
    layers, win = city.read_layers(GroundWindow.centred(origin, 0.0, 0.0, 300.0, 0.5))
    r, c = np.argwhere(layers.height_m == layers.height_m.max())[0]
    north, east = win.pixel_to_ne(c, r)
    info = city.point_info(float(north), float(east))
    assert info["height_m"] == pytest.approx(float(layers.height_m.max()))
    assert info["material"] in ("ROOF_FLAT", "ROOF_PITCHED")


def test_the_tile_cache_is_bounded_and_changes_neither_tiles_nor_fingerprint(origin):
    small = ProceduralCity(origin, ProceduralCityConfig(seed=3, cache_tiles=2))
    big = ProceduralCity(origin, ProceduralCityConfig(seed=3))
    assert small.fingerprint() == big.fingerprint()  # gallery and map caches keyed on it stay valid
    assert small.fingerprint() != ProceduralCity(origin, ProceduralCityConfig(seed=4, cache_tiles=2)).fingerprint()
    # a window over 3 × 2 tiles of 256 m, read twice: the second read regenerates what was evicted
    win = GroundWindow(origin, 256.0, -384.0, 2.0, 384, 256)
    first = small.read(win, "drone")
    assert len(small._tiles) <= 2 and len(small._colours) <= 2
    again = small.read(win, "drone")
    ref = big.read(win, "drone")
    np.testing.assert_array_equal(first.rgb, ref.rgb)
    np.testing.assert_array_equal(again.rgb, ref.rgb)
    np.testing.assert_array_equal(again.dsm_m, ref.dsm_m)
