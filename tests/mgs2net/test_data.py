"""Loaders for the published layouts, depth sources and bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from PIL import Image

from mgs2net.data.common import DatasetLayoutError
from mgs2net.data.depth_sources import RelativeDepth, StoredDepth
from mgs2net.data.simulator import SimulatorPairs
from mgs2net.data.sues200 import Sues200
from mgs2net.data.university1652 import University1652
from mgs2net.data.views import ViewDataset, pair_batches
from mgs2net.model.net import normalise_depth

from conftest import make_u1652


def test_university1652_counts_and_distractors_stay_in_satellite_gallery(u1652_root):
    ds = University1652(u1652_root)
    train = ds.train_split()
    assert len(train.drone) == 8 and sum(len(v) for v in train.drone.values()) == 16
    test = ds.test_split()
    assert len(test.query_drone) == 16 and len(test.gallery_drone) == 16
    assert len(test.query_satellite) == 8
    assert len(test.gallery_satellite) == 10  # 8 true + 2 distractors
    query_labels = {i.label for i in test.query_drone}
    gallery_labels = {i.label for i in test.gallery_satellite}
    assert query_labels < gallery_labels and len(gallery_labels - query_labels) == 2


def test_view_dataset_returns_image_depth_and_label(u1652_root):
    items = University1652(u1652_root).test_split().query_drone
    sample = ViewDataset(items, 32)[0]
    assert sample["image"].shape == (3, 32, 32) and sample["depth"].shape == (1, 32, 32)
    assert float(sample["depth"].min()) > 0 and sample["label"] == items[0].label


def test_png_and_jpg_are_both_accepted(tmp_path):
    root = make_u1652(tmp_path / "d", n_classes=2, drones=1)
    src = root / "train" / "drone" / "0001" / "image-01.jpeg"
    Image.open(src).save(src.with_suffix(".png"))
    src.unlink()
    assert University1652(root).train_split().drone["0001"][0].path.suffix == ".png"


def test_missing_depth_map_is_reported_with_its_path(tmp_path):
    root = make_u1652(tmp_path / "d", n_classes=2, drones=1, with_depth=False)
    items = University1652(root).test_split().query_drone
    with pytest.raises(FileNotFoundError, match=r"missing depth map .*image-01\.depth\.npy"):
        ViewDataset(items, 32)[0]


def test_wrong_layout_names_the_expected_folder(tmp_path):
    (tmp_path / "flat").mkdir()
    with pytest.raises(DatasetLayoutError, match=r"flat/train \(training split"):
        University1652(tmp_path / "flat").train_split()


def test_images_directly_in_view_folder_are_rejected(tmp_path):
    drone = tmp_path / "bad" / "train" / "drone"
    drone.mkdir(parents=True)
    Image.new("RGB", (8, 8)).save(drone / "a.jpg")
    with pytest.raises(DatasetLayoutError, match="one sub-folder per class id"):
        University1652(tmp_path / "bad").train_split()


def test_drone_class_without_satellite_is_rejected(tmp_path):
    root = make_u1652(tmp_path / "d", n_classes=2, drones=1)
    for f in (root / "train" / "satellite" / "0002").iterdir():
        f.unlink()
    (root / "train" / "satellite" / "0002").rmdir()
    with pytest.raises(DatasetLayoutError, match=r"1 drone classes have no satellite tile .*\['0002'\]"):
        University1652(root).train_split()


def test_sues200_per_altitude_layout(tmp_path):
    u = make_u1652(tmp_path / "u", n_classes=3, drones=2, distractors=2)
    root = tmp_path / "sues"
    (root / "Training").mkdir(parents=True)
    (root / "Testing").mkdir()
    (root / "Training" / "150").symlink_to(u / "train", target_is_directory=True)
    (root / "Testing" / "150").symlink_to(u / "test", target_is_directory=True)
    ds = Sues200(root)
    assert len(ds.train_split(150).drone) == 3
    assert len(ds.test_split(150).gallery_satellite) == 5
    with pytest.raises(DatasetLayoutError, match=r"Testing/200"):
        ds.test_split(200)
    with pytest.raises(DatasetLayoutError, match="altitude 175 m is not one of"):
        ds.test_split(175)


def test_simulator_val_split_metadata_and_pose(tmp_path):
    root = make_u1652(tmp_path / "sim", n_classes=2, drones=1, val=True)
    item = SimulatorPairs(root).test_split("val").query_drone[0]
    item.path.with_suffix(".json").write_text(json.dumps({"altitude_agl_m": 120.0}))
    assert SimulatorPairs(root).metadata()["seed"] == 0
    assert SimulatorPairs.pose(item)["altitude_agl_m"] == 120.0
    with pytest.raises(DatasetLayoutError, match=r"split must be one of \('val', 'test', 'val_raw', 'test_raw'\), got 'train'"):
        SimulatorPairs(root).test_split("train")


def test_bad_depth_values_are_rejected_with_file_name(tmp_path):
    img = tmp_path / "x.jpg"
    Image.new("RGB", (8, 8)).save(img)
    np.save(tmp_path / "x.depth.npy", np.array([[1.0, -2.0], [3.0, 4.0]], np.float32))
    with pytest.raises(ValueError, match=r"x\.depth\.npy must be positive, min is -2"):
        StoredDepth()(img, 0)


def test_relative_depth_is_reproducible_and_normalises_back(tmp_path):
    img = tmp_path / "x.jpg"
    Image.new("RGB", (8, 8)).save(img)
    metric = np.linspace(50, 150, 64, dtype=np.float32).reshape(8, 8)
    np.save(tmp_path / "x.depth.npy", metric)
    rel_a = RelativeDepth(seed=3, noise_std=0.0)(img, 5)
    assert np.array_equal(rel_a, RelativeDepth(seed=3, noise_std=0.0)(img, 5))
    assert not np.allclose(rel_a, metric)
    n_metric = normalise_depth(torch.from_numpy(metric).view(1, 1, 8, 8))
    n_rel = normalise_depth(torch.from_numpy(rel_a).view(1, 1, 8, 8))
    assert torch.allclose(n_metric, n_rel, atol=1e-4)


def test_pair_batches_give_each_class_its_satellite_and_drones(u1652_root):
    split = University1652(u1652_root).train_split()
    flat = pair_batches(split.drone, split.satellite, 4, 2, np.random.default_rng(0))
    assert len(flat) == 2 * 4 * 3  # 2 batches × 4 classes × (1 satellite + 2 drones)
    first = flat[:3]
    assert first[0].path.parent.parent.name == "satellite" and {i.class_id for i in first} == {first[0].class_id}
    again = pair_batches(split.drone, split.satellite, 4, 2, np.random.default_rng(0))
    assert [i.path for i in flat] == [i.path for i in again]


def test_quarter_turns_rotate_image_and_depth_together(u1652_root):
    item = University1652(u1652_root).train_split().satellite["0001"][0]
    plain = ViewDataset([item], 32)[0]
    turned = ViewDataset([item], 32, quarter_turns=[1])[0]
    assert torch.equal(turned["image"], torch.rot90(plain["image"], 1, dims=(1, 2)))
    assert torch.equal(turned["depth"], torch.rot90(plain["depth"], 1, dims=(1, 2)))


def _relief_scene(n: int = 32, size_m: float = 200.0):
    """Ground coordinates of an n×n north-up view and a relief map: a 20 m and a 10 m block."""
    north = np.linspace(size_m / 2, -size_m / 2, n)[:, None] * np.ones((1, n))  # row 0 = north edge
    east = np.ones((n, 1)) * np.linspace(-size_m / 2, size_m / 2, n)[None, :]
    height = np.zeros((n, n))
    height[4:10, 5:12] = 20.0
    height[20:27, 18:24] = 10.0
    return north, east, height


def test_depth_plane_removal_gives_an_oblique_ground_view_the_relief_map_of_the_nadir_tile():
    """Hand geometry: a camera 200 m above flat ground pitched 25° towards north sees the
    ground point (n, e, −h) at depth d = n·sin θ + (200 − h)·cos θ along its optical axis
    (the depth a rectified query carries); the tile's depth is H_ref − h. Without the
    plane removal the ramp n·sin θ dominates the normalised query depth; with it both
    normalise to the same relief map, also after a relative-depth scale and shift."""
    north, east, height = _relief_scene()
    theta = np.radians(25.0)
    query = north * np.sin(theta) + (200.0 - height) * np.cos(theta)
    tile = 300.0 - height
    as_t = lambda a: torch.tensor(a, dtype=torch.float32).view(1, 1, *a.shape)
    n_tile = normalise_depth(as_t(tile), detrend=True)
    assert torch.allclose(n_tile, normalise_depth(as_t(tile)), atol=1e-4)  # a flat tile has no plane to remove
    n_query = normalise_depth(as_t(query), detrend=True)
    n_relative = normalise_depth(as_t(3.7 * query + 41.0), detrend=True)
    assert torch.allclose(n_query, n_tile, atol=1e-3)
    assert torch.allclose(n_relative, n_tile, atol=1e-3)
    assert (normalise_depth(as_t(query)) - n_tile).abs().max() > 1.0  # the ramp, without removal


def test_depth_plane_removal_is_per_image_and_ignores_relief_in_the_fit():
    from mgs2net.model.net import remove_depth_plane

    north, east, height = _relief_scene(n=96)  # fitted on the 32 × 32 area average
    plane = 150.0 + 0.3 * north - 0.1 * east
    batch = torch.tensor(np.stack([plane - height, 80.0 - 2.0 * height]), dtype=torch.float32)[:, None]
    out = remove_depth_plane(batch)
    # ground pixels (70 % of the view) lie on the plane: residual 0; blocks keep −h (−2h)
    ground = torch.tensor(height == 0)
    assert out[0, 0][ground].abs().max() < 1e-3 and out[1, 0][ground].abs().max() < 1e-3
    assert torch.allclose(out[0, 0][~ground], -torch.tensor(height[height > 0], dtype=torch.float32), atol=1e-3)
    assert torch.allclose(out[1, 0][~ground], -2.0 * torch.tensor(height[height > 0], dtype=torch.float32), atol=1e-3)
