"""Camera footprint, rectification mask, terrain normals and map clipping against hand geometry.

Found by mutation testing (``benchmarks/mutation.py --modules sim/camera --sample 60
--sample-seed 2``): the rectification's ground height and its horizontal bound, the view
window's horizontal reach, the numpy fallback of the terrain normals and facade mask, and the
clipping of a view to a bounded map were pinned by no selected test.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from navfuse.records import GeoOrigin

ORIGIN = GeoOrigin(60.17, 24.94, 20.0)


def _nadir(altitude_m=100.0, width=64, height=48, hfov_deg=60.0, ground_d_m=0.0):
    from sim.camera.model import intrinsics_from_fov, look_at_pose

    k = intrinsics_from_fov(width, height, math.radians(hfov_deg))
    return look_at_pose((0.0, 0.0), altitude_m, 0.0, 0.0, k, ground_d_m=ground_d_m)


def test_a_nadir_frame_rectifies_onto_its_footprint_and_nowhere_else():
    """Nadir at 100 m, 60° horizontal FOV, 64 × 48 px, heading north: the image edges (±32 px and
    ±24 px from the centre, fx = 32/tan 30°) meet the ground 100·tan 30° = 57.7 m east/west and
    57.7·24/32 = 43.3 m north/south of the nadir. On a 1 m grid of ±100 m only that rectangle is valid."""
    from sim.camera.ortho import orthorectify
    from sim.world.georef import GroundWindow

    pose = _nadir()
    window = GroundWindow(ORIGIN, 100.0, -100.0, 1.0, 200, 200)
    _, valid = orthorectify(np.full((48, 64, 3), 200, np.uint8), pose, window)
    north = 100.0 - (np.arange(200) + 0.5)  # pixel-centre coordinates of the window
    east = -100.0 + (np.arange(200) + 0.5)
    half_e, half_n = 100.0 * math.tan(math.radians(30.0)), 100.0 * math.tan(math.radians(30.0)) * 24.0 / 32.0
    expect = (np.abs(north)[:, None] < half_n - 0.6) & (np.abs(east)[None, :] < half_e - 0.6)
    outside = (np.abs(north)[:, None] > half_n + 0.6) | (np.abs(east)[None, :] > half_e + 0.6)
    assert valid[expect].all()
    assert not valid[outside].any()


def test_rectification_onto_raised_ground_shrinks_the_footprint_by_the_height():
    """The same camera 100 m above the origin, ground 20 m higher (d = −20 m): 80·tan 30° = 46.2 m."""
    from sim.camera.ortho import orthorectify
    from sim.world.georef import GroundWindow

    pose = _nadir()
    window = GroundWindow(ORIGIN, 1.0, -100.0, 1.0, 200, 2)  # a 2-row strip along the east axis
    _, valid = orthorectify(np.full((48, 64, 3), 200, np.uint8), pose, window, ground_d_m=-20.0)
    east = -100.0 + (np.arange(200) + 0.5)
    half = 80.0 * math.tan(math.radians(30.0))
    assert valid[:, np.abs(east) < half - 0.6].all()
    assert not valid[:, np.abs(east) > half + 0.6].any()


def test_the_view_window_of_a_nadir_frame_is_its_footprint_plus_the_margin():
    """Nadir at 100 m over (0, 0), 90° FOV, square image: the ground footprint is ±100 m
    (tan 45°) to the outer edges of the border pixels; the window adds the 10 m margin: [−110, 110] m
    both ways (to a 1 m grid). (The border rays were once taken half a pixel *inside* the image,
    ±96.9 m here: the outer half pixel was left to the margin.)"""
    from sim.camera.render import view_window

    pose = _nadir(width=64, height=64, hfov_deg=90.0)
    w = view_window(pose, ORIGIN, 1.0)
    assert w.north_max_m == pytest.approx(110.0, abs=1.01)
    assert w.north_min_m == pytest.approx(-110.0, abs=1.01)
    assert w.east_min_m == pytest.approx(-110.0, abs=1.01)
    assert w.east_max_m == pytest.approx(110.0, abs=1.01)


def test_rays_above_the_horizon_reach_max_range_horizontally():
    """Heading north, axis 80° from nadir, 60° FOV: the top half of the image looks above the
    horizon. Those rays stop at max_range_m = 500 m *horizontally*: the window's north edge is
    500 + 10 m north of the camera (the top-centre ray points due north), whatever their climb."""
    from sim.camera.model import intrinsics_from_fov, look_at_pose
    from sim.camera.render import view_window

    k = intrinsics_from_fov(65, 65, math.radians(60.0))
    pose = look_at_pose((0.0, 0.0), 100.0, math.radians(80.0), 0.0, k)
    w = view_window(pose, ORIGIN, 1.0, max_range_m=500.0)
    assert w.north_max_m - pose.p_ned[0] == pytest.approx(510.0, abs=1.01)


def test_no_side_of_the_view_window_lies_beyond_max_range_and_margin():
    """A 120° wide-angle frame 80° from nadir, heading north, max_range 500 m: its side rays near
    the horizon point 60°+ off north; each reaches at most 500 m horizontally, so the window extends
    at most 510 m (+ a pixel) east and west of the camera — and does reach the full range north."""
    from sim.camera.model import intrinsics_from_fov, look_at_pose
    from sim.camera.render import view_window

    k = intrinsics_from_fov(65, 49, math.radians(120.0))
    pose = look_at_pose((0.0, 0.0), 100.0, math.radians(80.0), 0.0, k)
    w = view_window(pose, ORIGIN, 1.0, max_range_m=500.0)
    c = pose.p_ned
    assert w.east_max_m - c[1] <= 511.0 and c[1] - w.east_min_m <= 511.0
    assert w.east_max_m - c[1] > 400.0  # the side rays do reach far east
    assert w.north_max_m - c[0] <= 511.0


def _terrain(dsm, facade=None, gsd=2.0):
    from sim.camera.render import Terrain
    from sim.world.base import OrthoRaster
    from sim.world.georef import GroundWindow

    h, w = dsm.shape
    raster = OrthoRaster(GroundWindow(ORIGIN, 0.0, 0.0, gsd, w, h), np.zeros((h, w, 3), np.uint8),
                         dsm.astype(np.float32), facade)
    return Terrain(raster)


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("gsd", [0.5, 2.0])
def test_terrain_normals_of_a_plane_and_the_facade_mask(compiled, gsd, monkeypatch):
    """A plane rising 0.5 m per metre east and 0.25 m per metre south (0.5 and 2 m cells): upward normal
    (−∂h/∂n, −∂h/∂e, −1)/‖·‖ = (0.25, −0.5, −1)/1.1456 inside; on the last row and column the
    smaller one-sided difference is the 0 of the repeated edge. A facade colour of DN 1 in one
    channel is a facade. The same with the compiled kernels and with the numpy fallback."""
    import sim.camera.render as render

    if not compiled:
        monkeypatch.setattr(render, "_numba_available", lambda: False)
    rows, cols = np.mgrid[0:6, 0:7].astype(float)
    dsm = 0.5 * cols * gsd + 0.25 * rows * gsd
    facade = np.zeros((6, 7, 3), np.uint8)
    facade[2, 3, 1] = 1
    t = _terrain(dsm, facade, gsd)
    n = np.array([0.25, -0.5, -1.0]) / math.sqrt(0.25**2 + 0.5**2 + 1.0)
    assert t.normal_np[1:5, 1:6] == pytest.approx(np.broadcast_to(n, (4, 5, 3)), abs=1e-6)
    edge = np.array([0.25, 0.0, -1.0]) / math.sqrt(0.25**2 + 1.0)
    assert t.normal_np[2, 6] == pytest.approx(edge, abs=1e-6)
    assert t.has_facade_np[2, 3] and t.has_facade_np.sum() == 1


def test_a_view_larger_than_a_bounded_map_is_cut_to_the_map_plus_the_margin(tmp_path):
    """A 600 × 900 m GeoTIFF map; a 3 km window over it is cut to the map's extent + 10 m, on the
    window's own pixel grid (whole pixels), never less; a window wholly off the map becomes a
    2 × 2 token window at the map's nearest corner."""
    from sim.camera.render import _clip_to_map
    from sim.world import example_map as em
    from sim.world.georef import GroundWindow
    from sim.world.sources import make_source

    ortho, dsm = em.write_geotiffs(tmp_path, gsd_m=3.0)
    src = make_source("geotiff", None, ortho, dsm)
    n0, n1, e0, e1 = src.extent_ne()
    assert 900.0 <= n1 - n0 < 950.0 and 600.0 <= e1 - e0 < 650.0  # the map's UTM rectangle, turned by the grid convergence
    g = 2.0
    big = GroundWindow(src.origin, n1 + 1000.3, e0 - 1000.7, g, 1500, 1500)  # 3 km, well around the map
    cut = _clip_to_map(big, src)
    # on the big window's grid
    assert (big.north_max_m - cut.north_max_m) / g == pytest.approx(round((big.north_max_m - cut.north_max_m) / g), abs=1e-9)
    assert (cut.east_min_m - big.east_min_m) / g == pytest.approx(round((cut.east_min_m - big.east_min_m) / g), abs=1e-9)
    # covering the map + 10 m, by less than a pixel more
    for got, want, outward in ((cut.north_max_m, n1 + 10.0, 1), (cut.north_min_m, n0 - 10.0, -1),
                               (cut.east_min_m, e0 - 10.0, -1), (cut.east_max_m, e1 + 10.0, 1)):
        assert 0.0 <= outward * (got - want) < g + 1e-9
    off = GroundWindow(src.origin, n1 + 3000.0, e1 + 2000.0, g, 100, 100)  # 2 km north-east of the map
    token = _clip_to_map(off, src)
    assert (token.width, token.height) == (2, 2)
    assert token.north_max_m == pytest.approx(n1) and token.east_min_m == pytest.approx(e1)


def test_render_view_of_a_bounded_map_sees_map_ground_inside_no_data_outside_and_sky_beyond_range(tmp_path):
    """The 600 × 900 m GeoTIFF map (3 m pixels, its north-east quarter no-data). A nadir frame from
    100 m over the centre of its south-west quarter sees only map ground; 2 km east of the map, none (the token window: no-data grey, never ground); a
    frame tilted 75° from nadir with max_range 150 m: pixels whose ground point lies more than
    150 + 10 m away horizontally are sky (infinite depth, no normal), the nearer ones ground."""
    from sim.camera.model import intrinsics_from_fov, look_at_pose, pixel_rays_ned
    from sim.camera.render import render_view
    from sim.world import example_map as em
    from sim.world.sources import make_source

    ortho, dsm = em.write_geotiffs(tmp_path, gsd_m=3.0)
    src = make_source("geotiff", None, ortho, dsm)
    n0, n1, e0, e1 = src.extent_ne()
    centre = (n0 + 0.25 * (n1 - n0), e0 + 0.25 * (e1 - e0))
    k = intrinsics_from_fov(48, 24, math.radians(100.0))
    inside = render_view(src, look_at_pose(centre, 100.0, 0.0, 0.0, k), gsd_m=3.0)
    assert inside.valid.all() and np.isfinite(inside.depth_m).all()
    off = render_view(src, look_at_pose((centre[0], e1 + 2000.0), 100.0, 0.0, 0.0, k), gsd_m=3.0)
    assert not off.valid.any()
    pose = look_at_pose(centre, 30.0, math.radians(70.0), 0.0, k)
    far = render_view(src, pose, gsd_m=3.0, max_range_m=150.0)
    rays = pixel_rays_ned(pose)
    reach = np.hypot(rays[..., 0], rays[..., 1]) * np.where(np.isfinite(far.depth_m), far.depth_m, 0.0)
    sky = ~np.isfinite(far.depth_m)
    assert sky[0].all() and not sky[-1, 24].any()  # the top row looks above the horizon, the bottom centre ≈ 40 m away
    assert 0.1 < sky.mean() < 0.9
    assert reach.max() <= 160.0 + 1e-6
    assert np.all(far.normal_ned[sky] == 0.0) and not far.valid[sky].any()


def _boxes(gsd, size_m=60.0, seed=5):
    from sim.world.array_source import ArraySource
    from sim.world.georef import GroundWindow

    rng = np.random.default_rng(seed)
    win = GroundWindow.centred(ORIGIN, 0.0, 0.0, size_m, gsd)
    dsm = np.zeros((win.height, win.width), np.float32)
    n = win.height
    for _ in range(25):  # boxes 1-4 m across, 1-15 m high
        r, c = rng.integers(0, n - 20, 2)
        dsm[r : r + rng.integers(5, 20), c : c + rng.integers(5, 20)] = rng.uniform(1, 15)
    return ArraySource(win, np.zeros((win.height, win.width, 3), np.uint8), dsm)


def test_the_accelerated_march_on_a_fine_20_cm_dsm_finds_the_brute_force_first_hit():
    """Boxes on a 0.2 m DSM (the clearance cells are 0.8 m: a clearance in metres, not in cells),
    viewed 40° from nadir from 40 m: the first hit of each ray equals dense 2 cm stepping."""
    import torch

    from sim.camera.model import intrinsics_from_fov, look_at_pose, pixel_rays_ned
    from sim.camera.render import Terrain, cast

    from sim.world.georef import GroundWindow

    source = _boxes(0.2)

    terrain = Terrain(source.read(GroundWindow.centred(ORIGIN, 0.0, 0.0, 60.0, 0.2)))
    k = intrinsics_from_fov(24, 24, math.radians(50.0))
    pose = look_at_pose((0.0, 0.0), 40.0, math.radians(40.0), math.radians(30.0), k)
    rays = torch.from_numpy(pixel_rays_ned(pose).reshape(-1, 3).astype(np.float32))
    c = torch.from_numpy(pose.p_ned.astype(np.float32))
    ts = torch.arange(0.0, 80.0, 0.02)
    p = c + ts[None, :, None] * rays[:, None, :]
    below = -p[..., 2] <= terrain.height_at(p[..., 0], p[..., 1])
    ok = below.any(dim=1)
    t_brute = ts[torch.argmax(below.to(torch.uint8), dim=1)]
    for backend in ("auto", "torch"):
        t_fast, _, _ = cast(terrain, c, rays, backend=backend)
        err = (t_fast[ok] - t_brute[ok]).abs()
        assert float(torch.quantile(err, 0.99)) < 0.05, backend
        assert float(err.max()) < 0.2, backend


def test_without_numba_render_uses_the_torch_caster_and_gives_the_same_frame(monkeypatch):
    """``backend="auto"`` where numba is not installed: the torch caster, the same frame as asked for by name."""
    import sim.camera.render as render_mod
    from sim.camera.model import intrinsics_from_fov, look_at_pose
    from sim.world.georef import GroundWindow

    source = _boxes(0.5)
    terrain = render_mod.Terrain(source.read(GroundWindow.centred(ORIGIN, 0.0, 0.0, 60.0, 0.5)))
    pose = look_at_pose((0.0, 0.0), 40.0, math.radians(30.0), 0.0, intrinsics_from_fov(16, 16, math.radians(50.0)))
    named = render_mod.render(terrain, pose, backend="torch")
    monkeypatch.setattr(render_mod, "_numba_available", lambda: False)
    auto = render_mod.render(terrain, pose)
    assert np.array_equal(auto.depth_m, named.depth_m) and np.array_equal(auto.rgb, named.rgb)
