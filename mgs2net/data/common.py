"""Shared pieces of the dataset loaders: file discovery, image/depth loading, a view dataset.

Depth beside every image: ``X.<ext>`` → ``X.depth.npy`` (float32 H×W, positive; metric
depth along the optical axis for the simulator, any positive relative depth for real
datasets — the network normalises it, see :func:`mgs2net.model.net.normalise_depth`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png")
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class DatasetLayoutError(ValueError):
    """A dataset folder that does not follow the expected layout."""


@dataclass(frozen=True)
class ViewItem:
    """One image of a dataset: its file, its location class id and integer label."""

    path: Path
    class_id: str
    label: int


def is_image(path: Path) -> bool:
    return path.is_file() and path.suffix.lower() in IMAGE_EXTENSIONS


def depth_path_for(image_path: Path) -> Path:
    """``X.<ext>`` → ``X.depth.npy`` in the same folder."""
    return image_path.with_name(image_path.stem + ".depth.npy")


def require_dir(path: Path, what: str) -> Path:
    if not path.is_dir():
        raise DatasetLayoutError(f"expected folder {path} ({what}); not found")
    return path


def class_images(folder: Path, what: str) -> dict[str, list[Path]]:
    """``folder/<class_id>/*.{jpg,jpeg,png}`` → {class_id: sorted image paths}."""
    require_dir(folder, what)
    out: dict[str, list[Path]] = {}
    loose = [p.name for p in folder.iterdir() if is_image(p)]
    if loose:
        raise DatasetLayoutError(
            f"{folder} ({what}) holds images directly ({loose[:3]}…); expected one sub-folder per class id"
        )
    for class_dir in sorted(p for p in folder.iterdir() if p.is_dir()):
        images = sorted(p for p in class_dir.iterdir() if is_image(p))
        if images:
            out[class_dir.name] = images
    if not out:
        raise DatasetLayoutError(f"{folder} ({what}) has no class sub-folder with .jpg/.jpeg/.png images")
    return out


def label_map(*groups: dict[str, list[Path]]) -> dict[str, int]:
    """Consistent integer labels for the class ids of several folders (sorted ids)."""
    ids = sorted({cid for g in groups for cid in g})
    return {cid: i for i, cid in enumerate(ids)}


def items_of(group: dict[str, list[Path]], labels: dict[str, int]) -> list[ViewItem]:
    return [ViewItem(p, cid, labels[cid]) for cid, paths in group.items() for p in paths]


def load_image(path: Path, size: int):
    """RGB image as a ``[3, size, size]`` float tensor, ImageNet-normalised (bicubic resize)."""
    import torch
    from PIL import Image

    try:
        with Image.open(path) as img:
            rgb = img.convert("RGB").resize((size, size), Image.BICUBIC)
    except (OSError, ValueError) as err:
        raise ValueError(f"cannot read image {path}: {err}") from err
    arr = np.asarray(rgb, dtype=np.float32) / 255.0
    tensor = torch.from_numpy(arr).permute(2, 0, 1)
    mean = torch.tensor(IMAGENET_MEAN).view(3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(3, 1, 1)
    return (tensor - mean) / std


def check_depth(depth: np.ndarray, source: str) -> np.ndarray:
    """Validate a depth map: 2-D, finite, positive; return it as float32."""
    if depth.ndim != 2:
        raise ValueError(f"depth map {source} must be H×W, got shape {depth.shape}")
    if not np.all(np.isfinite(depth)):
        raise ValueError(f"depth map {source} has {int((~np.isfinite(depth)).sum())} non-finite values")
    if depth.min() <= 0:
        raise ValueError(f"depth map {source} must be positive, min is {float(depth.min())}")
    return depth.astype(np.float32, copy=False)


def resize_depth(depth: np.ndarray, size: int):
    """``[1, size, size]`` tensor, bilinear."""
    import torch
    from torch.nn import functional as F

    t = torch.from_numpy(np.ascontiguousarray(depth)).view(1, 1, *depth.shape)
    return F.interpolate(t, size=(size, size), mode="bilinear", align_corners=False)[0]
