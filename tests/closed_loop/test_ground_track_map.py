"""The ground track is drawn over the world's imagery (read once, then from the cache)."""

from __future__ import annotations

import numpy as np

from navfuse.closed_loop import ESTIMATE_DTYPE
from navfuse.records import GeoOrigin
from sim.world.array_source import ArraySource
from sim.world.georef import GroundWindow

ORIGIN = GeoOrigin(60.1699, 24.9384, 0.0)


def _world():
    # 2 km × 2 km at 10 m: pure red west of east = 0, pure blue east of it
    win = GroundWindow(ORIGIN, north_max_m=1000.0, east_min_m=-1000.0, gsd_m=10.0, width=200, height=200)
    rgb = np.zeros((200, 200, 3), np.uint8)
    rgb[:, :100, 0] = 255
    rgb[:, 100:, 2] = 255
    return ArraySource(win, rgb, name="red-blue")


def test_map_background_is_the_worlds_pixels_and_is_cached(tmp_path):
    from navfuse.report.closed_loop import map_background

    world = _world()
    rgb, extent, note = map_background(world, (-200.0, 200.0, -300.0, 300.0), 10.0, 2.0, cache_dir=tmp_path)
    assert note == "map imagery" and extent == (-300.0, 300.0, -200.0, 200.0)
    assert rgb.shape == (40, 60, 3)
    assert (rgb[:, :30, 0] == 255).all() and (rgb[:, 30:, 2] == 255).all()  # west red, east blue
    again, _, note2 = map_background(world, (-200.0, 200.0, -300.0, 300.0), 10.0, 2.0, cache_dir=tmp_path)
    assert note2 == "map imagery (cached)" and np.array_equal(again, rgb)
    none, _, why = map_background(world, (-2000.0, 2000.0, -2000.0, 2000.0), 10.0, 2.0, cache_dir=tmp_path)
    assert none is None and "16.0 km²" in why


def test_ground_track_plot_shows_the_map_under_the_track(tmp_path, monkeypatch):
    from PIL import Image

    from navfuse.closed_loop import ReportSettings, load_run_scenario, run_config_from_dict
    from navfuse.report.closed_loop import plot_ground_track

    monkeypatch.setenv("HOME", str(tmp_path))  # the map cache goes under ~/.cache
    est = np.zeros(50, ESTIMATE_DTYPE)
    est["t"] = np.arange(50.0)
    for k in ("truth_p_ned", "fused_p_ned", "imu_only_p_ned"):
        est[k][:, 0] = np.linspace(-300.0, 300.0, 50)  # a north-south line on the red/blue border
    scenario = load_run_scenario(run_config_from_dict({}))
    path, note = plot_ground_track(est, [], [(10.0, 49.0)], scenario, tmp_path / "track.png", _world(),
                                   ReportSettings(map_gsd_m=10.0, map_max_km2=10.0))
    assert note == "map imagery"
    px = np.asarray(Image.open(path).convert("RGB")).reshape(-1, 3).astype(int)
    reddish = (px[:, 0] > 200) & (px[:, 1] < 90) & (px[:, 2] < 90)
    bluish = (px[:, 2] > 200) & (px[:, 0] < 90) & (px[:, 1] < 90)
    assert reddish.mean() > 0.05 and bluish.mean() > 0.05  # both halves of the map fill the axes


def test_large_track_is_drawn_over_the_cvgl_corridor_mosaic(tmp_path, monkeypatch):
    """A 3 km track (box ≈ 10 km² > map_max_km2 = 2) gets no world imagery, but the run's corridor
    mosaic (a GeoMap file as the CVGL source caches it) is drawn under it: red north of N = 0,
    blue south, transparent where no tile covers (east of E = 400 m)."""
    from PIL import Image

    from mgs2net.localize import GeoMap
    from navfuse.closed_loop import ReportSettings, load_run_scenario, run_config_from_dict
    from navfuse.report.closed_loop import plot_ground_track

    monkeypatch.setenv("HOME", str(tmp_path))
    # the mosaic: 4 km × 4 km at 4 m; covered (valid) only within 400 m of the E = 0 meridian
    win = GroundWindow(ORIGIN, north_max_m=2000.0, east_min_m=-2000.0, gsd_m=4.0, width=1000, height=1000)
    east = win.east_min_m + (np.arange(1000) + 0.5) * 4.0
    north = win.north_max_m - (np.arange(1000) + 0.5) * 4.0
    rgb = np.zeros((1000, 1000, 3), np.uint8)
    rgb[north > 0, :, 0] = 255
    rgb[north <= 0, :, 2] = 255
    valid = np.broadcast_to(np.abs(east)[None, :] < 400.0, (1000, 1000)).copy()
    mosaic = GeoMap(win, rgb, np.zeros((1000, 1000), np.float32), valid).save(tmp_path / "map-corridor.npz")

    est = np.zeros(60, ESTIMATE_DTYPE)
    est["t"] = np.arange(60.0)
    for k in ("truth_p_ned", "fused_p_ned", "imu_only_p_ned"):
        est[k][:, 0] = np.linspace(-1500.0, 1500.0, 60)  # north-south along E = 0
    est["truth_p_ned"][:, 1] = 300.0 * np.sin(np.linspace(0, np.pi, 60))  # box 3.3 km × 0.8 km with the padding
    scenario = load_run_scenario(run_config_from_dict({}))
    report = ReportSettings(map_gsd_m=6.0, map_max_km2=2.0)

    def colours(corridor_map):
        path, note = plot_ground_track(est, [], [(10.0, 59.0)], scenario, tmp_path / "track.png", _world(), report,
                                       corridor_map)
        px = np.asarray(Image.open(path).convert("RGB")).astype(int)
        red = (px[..., 0] > 200) & (px[..., 1] < 90) & (px[..., 2] < 90)
        blue = (px[..., 2] > 200) & (px[..., 0] < 90) & (px[..., 1] < 90)
        return note, red, blue

    note, red, blue = colours(None)
    assert "left out" in note and red.mean() < 1e-3 and blue.mean() < 1e-3  # the world's red/blue is not read
    note, red, blue = colours(mosaic)
    assert note.startswith("CVGL corridor mosaic")
    # the axes span E −[...]: the corridor (800 m wide) fills a large share of the plot, half red, half blue
    assert red.mean() > 0.03 and blue.mean() > 0.03
    rows_r, cols_r = np.nonzero(red)
    rows_b, cols_b = np.nonzero(blue)
    assert rows_r.mean() < rows_b.mean()  # north (red) is drawn above south (blue)
    # the uncovered part (|E| > 400 m) stays transparent: coloured columns are a band of the plot, not all of it
    assert np.ptp(cols_r) < 0.8 * red.shape[1]
