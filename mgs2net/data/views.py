"""Torch datasets over lists of :class:`ViewItem` (image + depth + label)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch.utils.data import Dataset

from mgs2net.data.common import ViewItem, load_image, resize_depth
from mgs2net.data.depth_sources import DepthSource, StoredDepth


class ViewDataset(Dataset):
    """Items → ``{"image": [3,S,S], "depth": [1,S,S] (if depth_source), "label": int}``."""

    def __init__(
        self,
        items: Sequence[ViewItem],
        image_size: int,
        depth_source: DepthSource | None = StoredDepth(),
        quarter_turns: Sequence[int] | None = None,
    ):
        """``quarter_turns[i]``: rotate item i (image and depth together) by that many 90° turns."""
        self.items = list(items)
        self.image_size = image_size
        self.depth_source = depth_source
        if quarter_turns is not None and len(quarter_turns) != len(self.items):
            raise ValueError(f"{len(quarter_turns)} quarter_turns for {len(self.items)} items")
        self.quarter_turns = list(quarter_turns) if quarter_turns is not None else None

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, index: int) -> dict:
        item = self.items[index]
        sample = {"image": load_image(item.path, self.image_size), "label": item.label}
        if self.depth_source is not None:
            sample["depth"] = resize_depth(self.depth_source(item.path, index), self.image_size)
        k = self.quarter_turns[index] if self.quarter_turns is not None else 0
        if k:
            sample["image"] = torch.rot90(sample["image"], k, dims=(1, 2))
            if "depth" in sample:
                sample["depth"] = torch.rot90(sample["depth"], k, dims=(1, 2))
        return sample


def pair_batches(
    drone: dict[str, list[ViewItem]],
    satellite: dict[str, list[ViewItem]],
    classes_per_batch: int,
    drones_per_class: int,
    generator: np.random.Generator,
) -> list[ViewItem]:
    """One epoch of training items laid out batch after batch.

    Classes are shuffled and cut into batches of ``classes_per_batch`` (the last,
    incomplete batch is dropped); each class contributes its satellite tile and
    ``drones_per_class`` drone views drawn without replacement (with replacement when it
    has fewer). Returns the flat list; consecutive blocks of
    ``classes_per_batch·(1+drones_per_class)`` items are the batches.
    """
    class_ids = sorted(drone)
    order = generator.permutation(len(class_ids))
    n_batches = len(class_ids) // classes_per_batch
    flat: list[ViewItem] = []
    for b in range(n_batches):
        for idx in order[b * classes_per_batch : (b + 1) * classes_per_batch]:
            cid = class_ids[idx]
            views = drone[cid]
            replace = len(views) < drones_per_class
            picks = generator.choice(len(views), size=drones_per_class, replace=replace)
            flat.append(satellite[cid][0])
            flat.extend(views[int(i)] for i in picks)
    return flat


def collate(samples: list[dict]) -> dict[str, torch.Tensor]:
    out = {"image": torch.stack([s["image"] for s in samples]), "label": torch.tensor([s["label"] for s in samples])}
    if "depth" in samples[0]:
        out["depth"] = torch.stack([s["depth"] for s in samples])
    return out
