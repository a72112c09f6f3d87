"""Camera model and renderer: projection, depth, occlusion and facades."""

import numpy as np
import pytest

from sim.camera.model import CameraConfig, camera_pose, intrinsics_from_fov, look_at_pose, pixel_rays_ned, project
from sim.camera.render import Terrain, cast, render, view_window
from sim.world.array_source import ArraySource
from sim.world.georef import GroundWindow



def _marker_world(origin, marker_ne, size_m=600.0, gsd=0.25):
    win = GroundWindow.centred(origin, 0.0, 0.0, size_m, gsd)
    north, east = win.pixel_grid_ne()
    rgb = np.full((win.height, win.width, 3), 40, np.uint8)
    spot = np.hypot(north - marker_ne[0], east - marker_ne[1]) < 3.0
    rgb[spot] = 255
    return ArraySource(win, rgb, None, name="marker")


@pytest.mark.parametrize("pitch_deg,heading_deg", [(0.0, 0.0), (30.0, 70.0), (45.0, 200.0)])
def test_ground_marker_renders_at_projected_pixel_within_half_pixel(origin, pitch_deg, heading_deg):
    marker = (25.0, -30.0)
    source = _marker_world(origin, marker)
    k = intrinsics_from_fov(256, 256, np.radians(60))
    pose = look_at_pose((0.0, 0.0), 200.0, np.radians(pitch_deg), np.radians(heading_deg), k)
    uv, _ = project(pose, np.array([marker[0], marker[1], 0.0]))
    terrain = Terrain(source.read(view_window(pose, origin, 0.25, max_range_m=700)))
    frame = render(terrain, pose)
    bright = frame.rgb[..., 0].astype(float) - 40.0
    bright[(bright < 0) | ~frame.valid] = 0  # beyond the 600 m map: no-data, not ground
    v, u = np.mgrid[0 : k.height, 0 : k.width]
    centroid = np.array([(u * bright).sum(), (v * bright).sum()]) / bright.sum()
    assert np.linalg.norm(centroid - uv) < 0.5


def test_optical_axis_target_projects_to_principal_point(origin):
    k = intrinsics_from_fov(320, 240, np.radians(70))
    pose = look_at_pose((12.0, -7.0), 180.0, np.radians(40), np.radians(123), k)
    uv, depth = project(pose, np.array([12.0, -7.0, 0.0]))
    assert abs(uv[0] - k.cx) < 1e-6 and abs(uv[1] - k.cy) < 1e-6
    assert depth == pytest.approx(180.0 / np.cos(np.radians(40)), rel=1e-9)


@pytest.mark.parametrize("pitch_deg", [0.0, 45.0])
def test_rendered_depth_equals_true_distance_within_one_percent(origin, pitch_deg):
    source = _marker_world(origin, (0.0, 0.0), size_m=1600.0, gsd=1.0)
    k = intrinsics_from_fov(128, 128, np.radians(60))
    pose = look_at_pose((0.0, 0.0), 200.0, np.radians(pitch_deg), np.radians(15), k)
    frame = render(Terrain(source.read(view_window(pose, origin, 1.0, max_range_m=800))), pose)
    rays = pixel_rays_ned(pose)
    true_depth = -pose.p_ned[2] / rays[..., 2]  # plane d = 0
    rel = np.abs(frame.depth_m - true_depth) / true_depth
    assert np.isfinite(frame.depth_m).all()
    assert rel.max() < 0.01


def test_oblique_view_of_tower_block_shows_facades_nadir_almost_none(origin, make_tower_world):
    source = make_tower_world(origin)
    k = intrinsics_from_fov(128, 128, np.radians(50))
    oblique = look_at_pose((0.0, 0.0), 200.0, np.radians(45), 0.0, k)
    nadir = look_at_pose((0.0, 0.0), 200.0, 0.0, 0.0, k)
    shares = {}
    for name, pose in (("oblique", oblique), ("nadir", nadir)):
        frame = render(Terrain(source.read(view_window(pose, origin, 0.5, max_range_m=190))), pose)
        horizontal_normal = np.abs(frame.normal_ned[..., 2]) < 0.2
        shares[name] = float(np.mean(horizontal_normal & frame.facade))
    # the south wall (40 m × 60 m, ~283 m away, seen at 45°; f = 137 px) spans about
    # 19 px × 21 px ≈ 2.4 % of the frame; perspective adds a little
    assert shares["oblique"] > 0.02
    # at nadir the walls of a tower under the image centre are seen edge-on
    assert shares["nadir"] < 0.002


def test_tower_hides_the_ground_behind_it(origin, make_tower_world):
    source = make_tower_world(origin)
    k = intrinsics_from_fov(64, 64, np.radians(40))
    pose = look_at_pose((0.0, 0.0), 200.0, np.radians(45), 0.0, k)  # looking north at the tower
    frame = render(Terrain(source.read(view_window(pose, origin, 0.5, max_range_m=190))), pose)
    # the centre ray aims at the tower's foot (0, 0): the tower's south wall at north=-20 m blocks it
    centre_depth = frame.depth_m[32, 32]
    ground_depth = 200.0 / np.cos(np.radians(45))
    assert centre_depth < ground_depth - 10.0
    assert frame.facade[32, 32]


def test_clearance_is_the_distance_to_the_nearest_coarse_cell_that_reaches_each_level(origin):
    """Brute force over every pair of coarse cells of an odd-sized DSM (the last coarse row and column
    are partial): a cell's clearance at a level is (the L2 distance, in cells, to the nearest coarse cell
    whose highest DSM cell reaches the level, − √2) × the coarse cell's size, never below 0."""
    rng = np.random.default_rng(11)
    h, w, f, gsd = 37, 29, 4, 0.5
    dsm = np.where(rng.random((h, w)) < 0.04, rng.uniform(5.0, 60.0, (h, w)), rng.uniform(0.0, 1.0, (h, w))).astype(np.float32)
    win = GroundWindow(origin, 0.0, 0.0, gsd, w, h)
    terrain = Terrain(ArraySource(win, np.zeros((h, w, 3), np.uint8), dsm).read(win), coarse_factor=f)
    hc, wc = -(-h // f), -(-w // f)
    assert terrain.coarse_shape == (hc, wc)
    block_max = np.array([[dsm[i * f:(i + 1) * f, j * f:(j + 1) * f].max() for j in range(wc)] for i in range(hc)])
    ii, jj = np.mgrid[0:hc, 0:wc]
    clearance = terrain.clearance_np.reshape(hc, wc, -1)
    for lv_index, level in enumerate(terrain.levels.tolist()):
        reach = np.argwhere(block_max >= np.float32(level))
        if len(reach) == 0:
            assert np.all(clearance[..., lv_index] >= 1e5)
            continue
        d = np.sqrt((ii[..., None] - reach[:, 0]) ** 2 + (jj[..., None] - reach[:, 1]) ** 2).min(axis=-1)
        expected = np.clip((d - np.sqrt(2.0)) * f * gsd, 0.0, None)
        np.testing.assert_allclose(clearance[..., lv_index], expected, atol=1e-3)


@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_accelerated_march_matches_brute_force_march(origin, backend):
    """The clearance-accelerated caster finds the same first hit as dense fine stepping."""
    import torch

    rng = np.random.default_rng(5)
    win = GroundWindow.centred(origin, 0.0, 0.0, 300.0, 1.0)
    dsm = np.zeros((win.height, win.width), np.float32)
    for _ in range(60):  # random boxes
        r, c = rng.integers(0, 280, 2)
        dsm[r : r + rng.integers(4, 20), c : c + rng.integers(4, 20)] = rng.uniform(3, 70)
    source = ArraySource(win, np.zeros((win.height, win.width, 3), np.uint8), dsm)
    terrain = Terrain(source.read(win))
    k = intrinsics_from_fov(48, 48, np.radians(60))
    pose = look_at_pose((0.0, 0.0), 150.0, np.radians(40), np.radians(30), k)
    rays = torch.from_numpy(pixel_rays_ned(pose).reshape(-1, 3).astype(np.float32))
    c = torch.from_numpy(pose.p_ned.astype(np.float32))
    t_fast, _, _ = cast(terrain, c, rays, backend=backend)
    # brute force: 0.05 m steps in t from the camera
    ts = torch.arange(0.0, 400.0, 0.05)
    p = c + ts[None, :, None] * rays[:, None, :]
    below = -p[..., 2] <= terrain.height_at(p[..., 0], p[..., 1])
    first = torch.argmax(below.to(torch.uint8), dim=1)
    t_brute = ts[first]
    ok = below.any(dim=1)
    err = (t_fast[ok] - t_brute[ok]).abs()
    assert float(torch.quantile(err, 0.99)) < 0.1
    assert float(err.max()) < 0.5


def test_stabilised_mount_ignores_roll_and_pitch_rigid_mount_follows_them():
    from sim.camera.model import euler_to_rot, yaw_of
    from scipy.spatial.transform import Rotation

    R_nb = euler_to_rot(np.radians(10), np.radians(-5), np.radians(60))
    q_xyzw = Rotation.from_matrix(R_nb).as_quat()
    q_nb = np.array([q_xyzw[3], q_xyzw[0], q_xyzw[1], q_xyzw[2]])
    level = camera_pose(np.zeros(3), q_nb, CameraConfig(gimbal_pitch_deg=0.0, stabilized=True))
    rigid = camera_pose(np.zeros(3), q_nb, CameraConfig(gimbal_pitch_deg=0.0, stabilized=False))
    assert np.allclose(level.R_nc[:, 2], [0, 0, 1], atol=1e-12)  # optical axis straight down
    tilt = np.degrees(np.arccos(rigid.R_nc[2, 2]))
    assert tilt == pytest.approx(np.degrees(np.arccos(np.cos(np.radians(10)) * np.cos(np.radians(5)))), abs=1e-6)
    assert np.degrees(yaw_of(R_nb)) == pytest.approx(60.0)


def test_camera_pose_from_flight_truth_interpolates_position_at_exposure():
    from navfuse.records import TRUTH_DTYPE
    from sim.camera.model import camera_pose_at

    truth = np.zeros(3, dtype=TRUTH_DTYPE)
    truth["t"] = [0.0, 0.01, 0.02]
    truth["p_ned"] = [[0.0, 0.0, -200.0], [0.3, 0.0, -200.0], [0.6, 0.0, -200.0]]
    truth["q_nb"] = [1.0, 0.0, 0.0, 0.0]
    pose = camera_pose_at(truth, 0.015, CameraConfig(gimbal_pitch_deg=30.0))
    assert pose.p_ned == pytest.approx([0.45, 0.0, -200.0])
    assert pose.t == 0.015
    # heading north, 30° forward of nadir: the optical axis points north and down
    assert pose.R_nc[:, 2] == pytest.approx([np.sin(np.radians(30)), 0.0, np.cos(np.radians(30))])
    with pytest.raises(ValueError, match="outside the truth stream"):
        camera_pose_at(truth, 0.5, CameraConfig())


def test_numba_and_torch_renderers_give_the_same_frame(origin, make_tower_world):
    source = make_tower_world(origin)
    k = intrinsics_from_fov(96, 96, np.radians(60))
    pose = look_at_pose((10.0, 5.0), 180.0, np.radians(40), np.radians(20), k)
    terrain = Terrain(source.read(view_window(pose, origin, 0.5, max_range_m=200)))
    a = render(terrain, pose, backend="numba")
    b = render(terrain, pose, backend="torch")
    assert np.mean(a.facade == b.facade) > 0.999
    assert np.max(np.abs(a.depth_m - b.depth_m)) < 0.05  # m (float32 vs float64 rays)
    assert np.mean(np.abs(a.rgb.astype(float) - b.rgb.astype(float))) < 0.5  # DN


@pytest.fixture(scope="module")
def city_oblique_view():
    """A 45° view at 200 m over the procedural city's centre (1 m DSM, 300 m range)."""
    from navfuse.records import GeoOrigin
    from sim.world.procedural import ProceduralCity, ProceduralCityConfig

    origin = GeoOrigin(60.1699, 24.9384, 0.0)
    city = ProceduralCity(origin, ProceduralCityConfig(seed=3))
    k = intrinsics_from_fov(64, 64, np.radians(60))
    pose = look_at_pose((0.0, 0.0), 200.0, np.radians(45), np.radians(30), k)
    return Terrain(city.read(view_window(pose, origin, 1.0, max_range_m=300.0), "drone")), pose


def test_compiled_renderer_matches_torch_reference_over_city(city_oblique_view):
    """The compiled march + shading (the fast path) gives the torch path's frame: same
    facade pixels and normals, depth within 1e-4 relative (float32 torch), RGB within 1 DN."""
    import torch

    torch.set_num_threads(1)
    terrain, pose = city_oblique_view
    fast = render(terrain, pose, backend="numba")
    ref = render(terrain, pose, backend="torch")
    assert fast.facade.mean() > 0.05  # the view does contain facades
    assert np.array_equal(fast.facade, ref.facade)
    assert np.array_equal(np.isfinite(fast.depth_m), np.isfinite(ref.depth_m))
    hit = np.isfinite(ref.depth_m)
    assert np.max(np.abs(fast.depth_m[hit] - ref.depth_m[hit]) / ref.depth_m[hit]) < 1e-4
    assert np.max(np.abs(fast.normal_ned - ref.normal_ned)) < 1e-6
    assert np.max(np.abs(fast.rgb.astype(int) - ref.rgb.astype(int))) <= 1


def test_compiled_renderer_frame_does_not_depend_on_thread_count(city_oblique_view):
    """Rays are dealt to the threads in interleaved blocks: 1 and 2 threads give the same bits."""
    import numba

    terrain, pose = city_oblique_view
    before = numba.get_num_threads()
    frames = []
    try:
        for n in (1, min(2, numba.config.NUMBA_NUM_THREADS)):
            numba.set_num_threads(n)
            frames.append(render(terrain, pose, backend="numba"))
    finally:
        numba.set_num_threads(before)
    a, b = frames
    assert np.array_equal(a.depth_m, b.depth_m) and np.array_equal(a.rgb, b.rgb)
    assert np.array_equal(a.normal_ned, b.normal_ned) and np.array_equal(a.facade, b.facade)


def test_block_march_takes_the_one_ray_march_steps(city_oblique_view):
    """The block-interleaved kernel gives every ray the hit of the plain one-ray loop
    (``_cast_ray``, the reference): same facade flags, t within 1e-9 m."""
    from sim.camera._cast_numba import _cast_ray

    terrain, pose = city_oblique_view
    rays = np.ascontiguousarray(pixel_rays_ned(pose).reshape(-1, 3))
    c = pose.p_ned.astype(np.float64)
    from sim.camera.render import _cast_numba_np

    t_hit, facade, t_above = _cast_numba_np(terrain, c, rays, 7, 0.3)
    f = terrain.coarse_factor
    hc, wc = terrain.coarse_shape
    ref = np.array([_cast_ray(c[0], c[1], c[2], r[0], r[1], r[2], terrain.dsm_np.reshape(-1), terrain.height_px,
                              terrain.width_px, 1.0 / terrain.gsd, terrain.north_max, terrain.east_min,
                              terrain.clearance_np, terrain.level_tops_np, 1.0 / (f * terrain.gsd), hc, wc,
                              terrain.h_max, terrain.h_min, 0.3, 7) for r in rays])
    assert np.array_equal(facade, ref[:, 2].astype(bool))
    assert np.array_equal(np.isfinite(t_hit), np.isfinite(ref[:, 0]))
    hit = np.isfinite(t_hit)
    assert hit.mean() > 0.99
    assert np.max(np.abs(t_hit[hit] - ref[hit, 0])) < 1e-9
    assert np.max(np.abs(t_above[hit] - ref[hit, 1])) < 1e-9
