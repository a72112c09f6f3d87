"""The fast world build (compiled grain, shadows, trees and normals; bounding-box and
part-tile rasterising; neighbour strips) gives the same pixels as the NumPy reference,
and the shadows and normals it computes match hand geometry."""

import numpy as np
import pytest

from sim.world.appearance import CAPTURES, cast_shadows, colour_box, colourise, grain_texture, shadow_steps
from sim.world.base import GeometryLayers, Material
from sim.world.georef import GroundWindow
from sim.world.procedural import ProceduralCity, ProceduralCityConfig

# small tiles keep the reference (whole padded window in NumPy) quick
SMALL = dict(seed=5, tile_size_m=96.0)


def _city(origin, method="fast", **kw):
    city = ProceduralCity(origin, ProceduralCityConfig(**{**SMALL, **kw}))
    city.colour_method = city.raster_method = method
    return city


@pytest.mark.parametrize("tile", [(0, 0), (-3, 2)])
def test_fast_tile_equals_reference_tile(origin, tile):
    fast, ref = _city(origin), _city(origin, "reference")
    for name in ("material", "height_m", "building_id", "object_id"):
        assert np.array_equal(getattr(fast.tile_layers(*tile), name), getattr(ref.tile_layers(*tile), name)), name
    for variant in ("drone", "satellite"):
        rgb_f, fac_f = fast.tile_colours(*tile, variant)
        rgb_r, fac_r = ref.tile_colours(*tile, variant)
        assert np.array_equal(rgb_f, rgb_r), variant
        assert np.array_equal(fac_f, fac_r), variant
    # the fast build generated no neighbour in full: their shadow strips only
    assert set(fast._tiles) == {tile}


def test_tile_part_equals_crop_of_whole_tile(origin):
    city = _city(origin, seed=3, tile_size_m=256.0)
    whole = city.tile_layers(0, 0)
    for part in [(0, 416, 512, 96), (200, 220, 50, 60), (511, 0, 1, 512)]:
        r0, c0, h, w = part
        got = city._rasterize_tile(0, 0, part)
        for name in ("material", "height_m", "building_id", "object_id"):
            assert np.array_equal(getattr(got, name), getattr(whole, name)[r0 : r0 + h, c0 : c0 + w]), (part, name)


def test_blocks_left_out_of_a_window_do_not_touch_it(origin):
    """Brute force: every block of a wide ring around the window that features_for_window
    leaves out has no feature whose bounding box (tree: disc) reaches the window."""
    city = _city(origin, seed=3, tile_size_m=256.0)
    win = city.tile_window(1, -2)
    s = city.config.block_spacing_m
    kept = {f for f in city.features_for_window(win)}
    i_c, j_c = int(win.north_min_m // s), int(win.east_min_m // s)
    for i in range(i_c - 3, i_c + 7):
        for j in range(j_c - 3, j_c + 7):
            for f in city._block_cache(i, j):
                if f in kept:
                    continue
                if f.disc is not None:
                    n, e, r = f.disc
                    e0, n0, e1, n1 = e - r, n - r, e + r, n + r
                else:
                    e0, n0, e1, n1 = f.polygon.bounds
                assert e1 < win.east_min_m or e0 > win.east_max_m or n1 < win.north_min_m or n0 > win.north_max_m, (i, j)


def test_grain_kernel_equals_numpy_reference(origin):
    from sim.world._kernels import texture_kernel

    win = GroundWindow(origin, 130.25, -411.5, 0.5, 83, 61)  # negative coordinates, odd size
    mat = np.full((win.height, win.width), Material.GRASS, np.uint8)
    mat[10:20, 5:40] = Material.WATER
    north, east = win.pixel_grid_ne()
    for variant in ("drone", "satellite"):
        style = CAPTURES[variant]
        ref = grain_texture(north, east, mat, style, seed=7)
        got = texture_kernel(win.north_max_m, win.east_min_m, win.gsd_m, 0, 0, win.height, win.width, mat,
                             int(Material.WATER), 6.0, 7 * 7 + style.salt, 7, style.salt, 3)
        assert np.array_equal(got, ref)


def test_shadow_of_a_tower_has_the_length_of_hand_geometry(origin):
    """A 30 m tower on flat ground, sun at 27° elevation: the shadow runs 30 / tan 27° ≈ 58.9 m
    away from the sun; fast (crop, chunked) and reference masks are equal."""
    gsd = 0.5
    win = GroundWindow(origin, 100.0, -100.0, gsd, 400, 400)
    dsm = np.zeros((400, 400), np.float32)
    dsm[190:210, 190:210] = 30.0  # 10 m square tower at the centre
    layers = GeometryLayers(np.full(dsm.shape, Material.ROAD, np.uint8), dsm, np.zeros(dsm.shape, np.int32), np.zeros(dsm.shape, np.int32))
    style = CAPTURES["drone"]  # sun from azimuth 245°: the shadow falls towards 65° (north-east)
    ref = cast_shadows(dsm, gsd, style)
    crop = (100, 100, 200, 200)
    d_rows, d_cols, rises = shadow_steps(style, gsd, dsm.shape, 30.0)
    from sim.world._kernels import cast_shadows_crop

    got = cast_shadows_crop(dsm, *crop, d_rows, d_cols, rises)
    assert np.array_equal(got, ref[100:300, 100:300])
    # walk from the tower's north-east corner along the shadow direction on the ground
    az = np.radians(style.sun_azimuth_deg + 180.0)
    step_r, step_c = -np.cos(az), np.sin(az)  # rows run south
    lengths = []
    for off in (-3, 0, 3):  # a few parallel lines through the tower
        r, c = 199.5 + off, 199.5 + off
        n = 0
        while 0 <= r < 400 and 0 <= c < 400 and (dsm[int(r), int(c)] > 0 or ref[int(r), int(c)]):
            r, c, n = r + step_r, c + step_c, n + 1
        lengths.append(n * gsd)
    expect = 30.0 / np.tan(np.radians(style.sun_elevation_deg))  # ≈ 58.9 m from the foot of the wall
    # the line starts inside the tower: add its run through the tower (≤ 10 m · √2)
    assert expect < max(lengths) < expect + 10.0 * np.sqrt(2) + 2.0
    # the colours of a crop with its box equal the reference crop
    box = colour_box("drone", win, crop)
    fast, _ = colourise(layers, win, "drone", 0, crop=crop, box=box)
    slow, _ = colourise(layers, win, "drone", 0, crop=crop, method="reference")
    assert np.array_equal(fast, slow)


def test_normals_kernel_matches_numpy_and_a_tilted_plane():
    from sim.camera._cast_numba import dsm_normals_kernel
    from sim.camera.render import _dsm_normals

    rng = np.random.default_rng(1)
    dsm = np.where(rng.random((57, 91)) < 0.1, rng.uniform(0, 40, (57, 91)), 0).astype(np.float32)
    assert np.array_equal(dsm_normals_kernel(dsm, 0.7), _dsm_normals(dsm, 0.7))
    # plane rising 0.25 m per m towards the east: normal (0, −0.25, −1)/√1.0625 in NED
    cols = np.arange(40, dtype=np.float32)
    plane = np.tile(0.25 * cols * 1.0, (30, 1)).astype(np.float32)
    n = dsm_normals_kernel(plane, 1.0)
    assert np.allclose(n[5:-5, 5:-5], np.array([0.0, -0.25, -1.0]) / np.sqrt(1.0625), atol=1e-6)
