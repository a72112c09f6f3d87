"""Satellite gallery cutting and the University-1652-layout pair dataset."""

import json

import numpy as np
import pytest

from sim.world.array_source import ArraySource
from sim.world.gallery import GalleryConfig, gallery_grid, write_gallery
from sim.world.georef import GroundWindow
from sim.world.pairs import REGIONS_DEG, PairConfig, write_pairs


def _checker_source(origin, size_m, gsd):
    win = GroundWindow.centred(origin, 0.0, 0.0, size_m, gsd)
    north, east = win.pixel_grid_ne()
    rgb = np.zeros((win.height, win.width, 3), np.uint8)
    rgb[..., 0] = (np.floor(north / 20) % 2 * 120 + 60).astype(np.uint8)
    rgb[..., 1] = (np.floor(east / 20) % 2 * 120 + 60).astype(np.uint8)
    dsm = ((np.floor(north / 50) + np.floor(east / 50)) % 3 == 0) * 12.0
    return ArraySource(win, rgb, dsm.astype(np.float32), name="checker")


def test_gallery_grid_count_follows_area_tile_size_and_overlap(origin):
    cfg = GalleryConfig(north_min_m=0, north_max_m=400, east_min_m=0, east_max_m=600, tile_size_m=200, overlap=0.5, image_px=64)
    specs = gallery_grid(origin, cfg)
    assert len(specs) == 3 * 5  # stride 100 m: (400-200)/100+1 rows, (600-200)/100+1 columns
    assert specs[0].window.centre_ne == pytest.approx((300.0, 100.0))
    assert specs[-1].window.centre_ne == pytest.approx((100.0, 500.0))


def test_gallery_is_written_with_georeference_and_reused_when_unchanged(tmp_path, origin):
    source = _checker_source(origin, 600.0, 1.0)
    cfg = GalleryConfig(north_min_m=-100, north_max_m=100, east_min_m=-100, east_max_m=100, tile_size_m=100, overlap=0.0, image_px=100)
    first = write_gallery(source, cfg, tmp_path)
    assert not first["reused"] and len(first["tiles"]) == 4
    tile = first["tiles"][0]
    lat, lon = tile["centre"]["lat_deg"], tile["centre"]["lon_deg"]
    p = origin.to_ned(lat, lon, 0.0)
    assert p[:2] == pytest.approx([50.0, -50.0], abs=0.01)
    depth = np.load(tmp_path / tile["image"].replace(".jpg", ".depth.npy"))
    assert set(np.unique(depth)) <= {cfg.h_ref_m, cfg.h_ref_m - 12.0}  # DSM resampled to nearest: walls stay steps
    mtime = (tmp_path / tile["image"]).stat().st_mtime_ns
    second = write_gallery(source, cfg, tmp_path)
    assert second["reused"] and (tmp_path / tile["image"]).stat().st_mtime_ns == mtime
    third = write_gallery(source, cfg.model_copy(update={"image_px": 50}), tmp_path)
    assert not third["reused"]


@pytest.fixture(scope="module")
def pair_root(tmp_path_factory):
    from navfuse.records import GeoOrigin

    origin = GeoOrigin(60.1699, 24.9384, 0.0)
    source = _checker_source(origin, 3600.0, 2.0)
    cfg = PairConfig(seed=1, train_classes=2, val_classes=1, test_classes=1, test_distractors=1, frames_per_class=2,
                     image_px=48, tile_px=48, terrain_gsd_m=2.0, max_range_m=400.0)
    root = tmp_path_factory.mktemp("pairs")
    write_pairs(source, cfg, root)
    return root


def test_pair_dataset_has_the_university1652_layout(pair_root):
    manifest = json.loads((pair_root / "dataset.json").read_text())
    by_split = {s: [c["class_id"] for c in manifest["classes"] if c["split"] == s] for s in ("train", "val", "test")}
    for cid in by_split["train"]:
        assert (pair_root / "train/satellite" / cid / f"{cid}.jpg").exists()
        assert len(list((pair_root / "train/drone" / cid).glob("*.jpeg"))) == 2
    for split in ("val", "test"):
        for c in manifest["classes"]:
            if c["split"] != split:
                continue
            cid = c["class_id"]
            assert (pair_root / split / "gallery_satellite" / cid / f"{cid}.jpg").exists()
            assert (pair_root / split / "query_satellite" / cid).exists() == c["has_drone"]
            assert (pair_root / split / "query_drone" / cid).exists() == c["has_drone"]
    assert manifest["seed"] == 1
    # every image has its depth and its pose / georeference beside it
    for img in list(pair_root.rglob("*.jpeg")) + list(pair_root.rglob("*.jpg")):
        assert img.with_suffix(".depth.npy").exists() and img.with_suffix(".json").exists()


def test_drone_frame_pose_json_projects_its_target_to_the_image_centre(pair_root):
    from navfuse.records import CameraIntrinsics, CameraPose
    from sim.camera.model import project

    meta_path = next((pair_root / "train/drone").rglob("image-01.json"))
    meta = json.loads(meta_path.read_text())
    k = CameraIntrinsics(**meta["intrinsics"])
    pose = CameraPose(meta["time_s"], np.array(meta["p_ned_m"]), np.array(meta["R_nc"]), k)
    uv, depth = project(pose, np.array([*meta["target_ne_m"], 0.0]))
    assert uv == pytest.approx([k.cx, k.cy], abs=1e-6)
    assert 150.0 <= meta["altitude_agl_m"] <= 300.0 and 0.0 <= meta["pitch_from_nadir_deg"] <= 45.0
    d = np.load(meta_path.with_suffix(".depth.npy"))
    assert d.shape == (48, 48) and d.dtype == np.float32
    assert d[24, 24] == pytest.approx(depth, rel=0.05)  # the checker world has 12 m blocks


def test_pairs_with_exposure_effects_record_them_and_change_the_frame(tmp_path, origin):
    from sim.camera.effects import ExposureConfig

    source = _checker_source(origin, 3600.0, 2.0)
    base = dict(seed=2, train_classes=1, val_classes=0, test_classes=0, test_distractors=0, frames_per_class=1,
                image_px=48, tile_px=48, terrain_gsd_m=2.0, max_range_m=400.0)
    write_pairs(source, PairConfig(**base), tmp_path / "clean")
    write_pairs(source, PairConfig(**base, exposure=ExposureConfig(jpeg_quality=None)), tmp_path / "exposed")
    clean = next((tmp_path / "clean").rglob("image-01.depth.npy"))
    exposed = next((tmp_path / "exposed").rglob("image-01.json"))
    meta = json.loads(exposed.read_text())
    assert len(meta["exposure"]["omega_c_rad_s"]) == 3
    import cv2

    a = cv2.imread(str(clean).replace(".depth.npy", ".jpeg")).astype(float)
    b = cv2.imread(str(exposed.with_suffix(".jpeg"))).astype(float)
    assert np.mean(np.abs(a - b)) > 2.0  # vignetting + noise + blur
    assert b[0, 0].mean() < a[0, 0].mean()  # the corner is darker (vignetting)


def test_split_regions_are_disjoint(pair_root):
    manifest = json.loads((pair_root / "dataset.json").read_text())
    half = manifest["params"]["tile_size_m"] / 2
    for c in manifest["classes"]:
        lo, hi = REGIONS_DEG[c["split"]]
        n, e = c["centre_ne_m"]
        for dn in (-half, half):
            for de in (-half, half):
                b = np.degrees(np.arctan2(e + de, n + dn)) % 360
                assert lo <= b < hi


def test_drone_depth_is_positive_where_rays_meet_no_surface_so_the_cvgl_loader_takes_it(origin):
    """A frame tilted 80° from nadir sees the sky (and ground beyond the range read): those
    pixels get the farthest depth in view, not 0 or inf, and mgs2net's depth check accepts the map."""
    from mgs2net.data.common import check_depth
    from sim.camera.model import look_at_pose
    from sim.world.pairs import render_drone_frame

    cfg = PairConfig(image_px=48, terrain_gsd_m=2.0, max_range_m=400.0)
    pose = look_at_pose((0.0, 0.0), 150.0, np.radians(80.0), 0.3, _intrinsics(48, cfg.hfov_deg))
    import warnings

    from sim.camera.render import render_view

    source = _checker_source(origin, 3600.0, 2.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a NaN colour cast to uint8 warns
        frame = render_view(source, pose, "drone", gsd_m=cfg.terrain_gsd_m, max_range_m=cfg.max_range_m)
        _, depth = render_drone_frame(source, pose, cfg)
    sky = ~np.isfinite(frame.depth_m)
    assert 0.05 < sky.mean() < 0.95  # part sky, part ground
    # no hit beyond the range the terrain was read for (the caster would report km-far "hits" on its clamped edge)
    from sim.camera.model import pixel_rays_ned
    from sim.camera.render import VIEW_MARGIN_M

    rays = pixel_rays_ned(pose)
    reach = np.hypot(rays[..., 0], rays[..., 1])[~sky] * frame.depth_m[~sky]
    assert reach.max() <= cfg.max_range_m + VIEW_MARGIN_M
    assert np.all(np.isfinite(depth)) and depth.min() > 0.0
    assert np.all(depth[sky] == max(cfg.max_range_m, float(depth[~sky].max())))
    check_depth(depth, "80° frame")
    # the sky pixels have the sky colour (0.62, 0.72, 0.85), not NaN cast to garbage
    assert np.abs(frame.rgb[sky].astype(float) - [158.0, 184.0, 217.0]).max() <= 1.0


def _intrinsics(px: int, hfov_deg: float):
    from navfuse.records import CameraIntrinsics

    f = 0.5 * px / np.tan(0.5 * np.radians(hfov_deg))
    return CameraIntrinsics(px, px, f, f, 0.5 * px, 0.5 * px)
