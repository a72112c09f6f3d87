"""Pair datasets on a regular grid: placement, rectified queries, resume."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sim.world.pairs import PairConfig, place_classes, spatial_order, write_pairs
from test_gallery_pairs import _checker_source


def test_grid_places_each_split_as_a_block_at_the_spacing_with_the_gap_between():
    cfg = PairConfig(layout="grid", train_classes=9, val_classes=4, test_classes=3, test_distractors=1,
                     grid_spacing_m=100.0, tile_size_m=200.0, split_gap_m=500.0)
    classes = place_classes(cfg, np.random.default_rng(0))
    train = np.array([c.centre_ne for c in classes if c.split == "train"])
    # 3 × 3 block centred on the origin at 100 m
    assert sorted(set(train[:, 0])) == [-100.0, 0.0, 100.0] and sorted(set(train[:, 1])) == [-100.0, 0.0, 100.0]
    val = np.array([c.centre_ne for c in classes if c.split == "val"])
    # west edge of the val tiles = east edge of the train tiles (100 + 100) + gap 500
    assert val[:, 1].min() - 100.0 == pytest.approx(200.0 + 500.0)
    test = [c for c in classes if c.split == "test"]
    assert len(test) == 4 and sum(not c.has_drone for c in test) == 1
    assert len({c.class_id for c in classes}) == len(classes)


def test_grid_rows_lays_each_split_out_as_a_strip_of_that_many_rows():
    cfg = PairConfig(layout="grid", train_classes=18, val_classes=4, test_classes=0, test_distractors=0,
                     grid_spacing_m=100.0, tile_size_m=200.0, split_gap_m=0.0, grid_rows=2, grid_origin_ne_m=(-500.0, 0.0))
    classes = place_classes(cfg, np.random.default_rng(0))
    train = np.array([c.centre_ne for c in classes if c.split == "train"])
    # 2 rows × 9 columns centred on (-500, 0): north -450 / -550, east -400 … 400
    assert sorted(set(train[:, 0])) == [-550.0, -450.0]
    assert sorted(set(train[:, 1])) == [-400.0 + 100.0 * k for k in range(9)]
    val = np.array([c.centre_ne for c in classes if c.split == "val"])
    # 2 × 2, same rows; its tiles start where the train tiles end (east 400 + 100), gap 0
    assert sorted(set(val[:, 0])) == [-550.0, -450.0] and sorted(set(val[:, 1])) == [600.0, 700.0]
    # without the option the block is the nearly square one (18 → 4 rows × 5 columns)
    square = place_classes(cfg.model_copy(update={"grid_rows": None}), np.random.default_rng(0))
    assert len({c.centre_ne[0] for c in square if c.split == "train"}) == 4


def test_manifest_params_leave_out_grid_rows_unless_set(tmp_path):
    from sim.world.pairs import _manifest

    class _Source:
        origin = type("O", (), {"as_dict": lambda self: {}})()

        def fingerprint(self):
            return "x"

    assert "grid_rows" not in _manifest(_Source(), PairConfig(layout="grid"), [])["params"]
    assert _manifest(_Source(), PairConfig(layout="grid", grid_rows=2), [])["params"]["grid_rows"] == 2


def _nadir_meta(dp=(0.0, 0.0, 0.0), dtheta=(0.0, 0.0, 0.0), alt=200.0):
    # camera axes = NED (x north, y east, optical axis down): a nadir view from (0, 0, -alt)
    used_n, used_e = dp[0], dp[1]  # the used pose's ground point of the centre (no rotation error)
    return {"R_nc": np.eye(3).tolist(), "p_ned_m": [0.0, 0.0, -alt],
            "rectification": {"pose_error": {"dp_ned_m": list(dp), "dtheta_ned_rad": list(dtheta)},
                              "window": {"width": 128, "height": 128, "gsd_m": 200.0 / 128,
                                         "north_max_m": used_n + 100.0, "east_min_m": used_e - 100.0}}}


def test_rectified_footprint_is_the_window_moved_back_by_the_position_error():
    from sim.world.pairs import rectified_footprint_ne

    fp = rectified_footprint_ne(_nadir_meta())
    np.testing.assert_allclose(fp[:4], [[100, -100], [100, 100], [-100, 100], [-100, -100]], atol=1e-9)
    np.testing.assert_allclose(fp[4], [0.0, 0.0])  # the camera's nadir
    # the estimate is 10 m north, 5 m west: its window is centred there, but the pixels show the
    # ground under the true camera, i.e. the same 200 m square around (0, 0)
    fp = rectified_footprint_ne(_nadir_meta(dp=(10.0, -5.0, 0.0)))
    np.testing.assert_allclose(fp[:4], [[100, -100], [100, 100], [-100, 100], [-100, -100]], atol=1e-9)


def test_rectified_footprint_scales_with_the_height_error_and_turns_with_the_yaw_error():
    from sim.world.pairs import rectified_footprint_ne

    # estimate 20 m too low (180 m): the 200 m window spans 100/180 rad; from 200 m that is 111.1 m
    fp = rectified_footprint_ne(_nadir_meta(dp=(0.0, 0.0, 20.0)))
    np.testing.assert_allclose(np.abs(fp[:4]), 100.0 * 200.0 / 180.0, rtol=1e-9)
    # a yaw error turns the square about the nadir: corners stay 100√2 m out, 30° away from the diagonals
    fp = rectified_footprint_ne(_nadir_meta(dtheta=(0.0, 0.0, np.radians(30.0))))
    np.testing.assert_allclose(np.hypot(fp[:4, 0], fp[:4, 1]), 100.0 * np.sqrt(2.0), rtol=1e-9)
    ang = np.degrees(np.arctan2(fp[:4, 1], fp[:4, 0])) % 90.0
    assert np.allclose(ang, 15.0) or np.allclose(ang, 75.0)


def test_spatial_order_visits_4x4_blocks_serpentine():
    cfg = PairConfig(layout="grid", train_classes=64, val_classes=0, test_classes=0, test_distractors=0)
    order = spatial_order(place_classes(cfg, np.random.default_rng(0)))
    blocks = [(c.grid_rc[0] // 4, c.grid_rc[1] // 4) for c in order]
    firsts = [blocks[i] for i in range(0, 64, 16)]
    assert firsts == [(0, 0), (0, 1), (1, 1), (1, 0)]  # west→east, then back east→west
    assert all(len(set(blocks[i:i + 16])) == 1 for i in range(0, 64, 16))


@pytest.fixture(scope="module")
def rect_root(tmp_path_factory):
    from navfuse.records import GeoOrigin

    source = _checker_source(GeoOrigin(60.1699, 24.9384, 0.0), 3000.0, 2.0)
    cfg = PairConfig(seed=2, layout="grid", train_classes=1, val_classes=0, test_classes=2, test_distractors=0,
                     frames_per_class=2, image_px=48, tile_px=32, terrain_gsd_m=2.0, max_range_m=400.0,
                     query="rectified", raw_copy=True, pitch_deg=(0.0, 20.0), altitude_levels_m=(150.0, 300.0),
                     split_gap_m=300.0)
    root = tmp_path_factory.mktemp("rect")
    write_pairs(source, cfg, root)
    return root, source, cfg


def test_rectified_query_is_a_north_up_tile_sized_view_centred_near_the_target(rect_root):
    root, _, cfg = rect_root
    meta = json.loads(next((root / "test" / "query_drone").glob("*/image-01.json")).read_text())
    rect = meta["rectification"]
    assert rect["window"]["width"] == 32 and rect["window"]["gsd_m"] == pytest.approx(200.0 / 32)
    assert meta["altitude_agl_m"] == 150.0
    # window centre = estimated ground point: off the true target by the pose error, which at
    # 150 m AGL and ≤ 20° pitch is a few tens of metres (position σ ≤ 20 m, attitude σ 0.5°/2°)
    off = np.hypot(*(np.array(rect["estimated_centre_ne_m"]) - np.array(meta["target_ne_m"])))
    assert off < 100.0
    assert np.load(next((root / "test" / "query_drone").glob("*/image-01.depth.npy"))).min() > 0
    raw = json.loads(next((root / "test_raw" / "query_drone").glob("*/image-01.json")).read_text())
    assert "rectification" not in raw and raw["target_ne_m"] == meta["target_ne_m"]
    assert sorted(p.name for p in (root / "test_raw" / "gallery_satellite").iterdir()) == \
        sorted(p.name for p in (root / "test" / "gallery_satellite").iterdir())


def test_rerun_resumes_and_other_parameters_are_refused(rect_root):
    root, source, cfg = rect_root
    image = next((root / "train" / "drone").glob("*/image-01.jpeg"))
    mtime = image.stat().st_mtime_ns
    write_pairs(source, cfg, root)  # everything marked done: nothing rendered again
    assert image.stat().st_mtime_ns == mtime
    with pytest.raises(ValueError, match="other parameters"):
        write_pairs(source, cfg.model_copy(update=dict(frames_per_class=3)), root)


def test_two_workers_write_the_same_files_as_one(tmp_path, rect_root):
    root, source, cfg = rect_root
    write_pairs(source, cfg, tmp_path / "two", workers=2)
    one = sorted(p.relative_to(root) for p in root.rglob("*.jpeg"))
    two = sorted(p.relative_to(tmp_path / "two") for p in (tmp_path / "two").rglob("*.jpeg"))
    assert one == two and len(one) == 2 + 2 * 2 * 2 * 2  # train: 1 place × 2 frames; test: 2 places × 2 frames × 2 folders, twice (raw copy)
    for rel in one:
        assert (root / rel).read_bytes() == (tmp_path / "two" / rel).read_bytes()
