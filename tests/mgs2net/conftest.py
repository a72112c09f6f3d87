"""Tiny synthetic datasets in the published layouts, generated per test in tmp_path."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image



@pytest.fixture(autouse=True)
def _one_torch_thread():
    """One intra-op thread for these tests (restored after each): the suite shares 2 cores
    with other work, and 2 spinning OpenMP threads make small models ~10x slower there."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


def _scene(rng: np.random.Generator, size: int) -> tuple[np.ndarray, np.ndarray]:
    """A class's look (low-frequency colour pattern) and height field (blocks), size×size."""
    coarse = rng.uniform(0, 255, size=(4, 4, 3)).astype(np.uint8)
    rgb = np.asarray(Image.fromarray(coarse).resize((size, size), Image.BILINEAR), dtype=np.float32)
    height = np.zeros((size, size), np.float32)
    for _ in range(2):
        r, c = rng.integers(0, size - size // 4, size=2)
        height[r : r + size // 4, c : c + size // 4] = rng.uniform(10, 30)
    return rgb, height


def _write(path: Path, rgb: np.ndarray, depth: np.ndarray, with_depth: bool) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.clip(rgb, 0, 255).astype(np.uint8)).save(path)
    if with_depth:
        np.save(path.with_name(path.stem + ".depth.npy"), depth.astype(np.float32))


def _drone_view(rng, rgb, height, size):
    shift = rng.integers(-3, 4, size=2)
    # the "cross-view gap": channel-reversed colours, shifted, noisy
    view = np.roll(rgb[..., ::-1], tuple(shift), axis=(0, 1)) + rng.normal(0, 20, size=rgb.shape)
    depth = 120.0 - np.roll(height, tuple(shift), axis=(0, 1)) + rng.normal(0, 0.2, size=height.shape)
    return view, depth


def make_u1652(
    root: Path, n_classes: int = 8, drones: int = 2, size: int = 64, seed: int = 0,
    distractors: int = 2, with_depth: bool = True, val: bool = False,
) -> Path:
    """University-1652 layout (train + test [+ val]) with depth beside every image."""
    rng = np.random.default_rng(seed)
    splits = ["train", "test"] + (["val"] if val else [])
    for split in splits:
        for k in range(n_classes + (distractors if split != "train" else 0)):
            cid = f"{k + 1:04d}" if split == "train" else f"{k + 1001:04d}"
            rgb, height = _scene(rng, size)
            sat_depth = 150.0 - height
            is_distractor = k >= n_classes
            if split == "train":
                _write(root / split / "satellite" / cid / f"{cid}.jpg", rgb, sat_depth, with_depth)
                for d in range(drones):
                    _write(root / split / "drone" / cid / f"image-{d + 1:02d}.jpeg", *_drone_view(rng, rgb, height, size), with_depth)
                continue
            _write(root / split / "gallery_satellite" / cid / f"{cid}.jpg", rgb, sat_depth, with_depth)
            if is_distractor:
                continue
            _write(root / split / "query_satellite" / cid / f"{cid}.jpg", rgb, sat_depth, with_depth)
            for d in range(drones):
                view, depth = _drone_view(rng, rgb, height, size)
                _write(root / split / "query_drone" / cid / f"image-{d + 1:02d}.jpeg", view, depth, with_depth)
                _write(root / split / "gallery_drone" / cid / f"image-{d + 1:02d}.jpeg", view, depth, with_depth)
    (root / "dataset.json").write_text(json.dumps({"generator": "tests", "seed": seed}))
    return root


@pytest.fixture
def u1652_root(tmp_path: Path) -> Path:
    return make_u1652(tmp_path / "u1652")
