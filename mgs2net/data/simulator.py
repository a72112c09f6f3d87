"""The simulator's pair dataset: University-1652 layout with depth and pose beside each
image and a ``val`` split (same structure as ``test``, from a disjoint region).

Beside every image ``X.<ext>``: ``X.depth.npy`` (metric depth along the optical axis, m;
for satellite tiles ``H_ref − DSM``, the depth a nadir orthographic view from height
H_ref sees) and ``X.json`` (camera pose — p_ned, R_nc, intrinsics, altitude AGL, pitch,
heading, time — or, for satellite tiles, the georeference). ``ROOT/dataset.json`` names
the generator parameters and seed.
"""

from __future__ import annotations

import json
from pathlib import Path

from mgs2net.data.common import DatasetLayoutError, ViewItem
from mgs2net.data.university1652 import RetrievalSplit, University1652


class SimulatorPairs(University1652):
    SPLITS = ("train", "val", "test")

    def metadata(self) -> dict:
        """``ROOT/dataset.json`` (generator parameters and seed)."""
        return read_json(self.root / "dataset.json")

    def test_split(self, name: str = "test") -> RetrievalSplit:
        if name not in ("val", "test"):
            raise DatasetLayoutError(f"simulator retrieval split must be 'val' or 'test', got {name!r}")
        return super().test_split(name)

    @staticmethod
    def pose(item: ViewItem) -> dict:
        """The ``X.json`` beside an image (camera pose or tile georeference)."""
        return read_json(item.path.with_suffix(".json"))


def read_json(path: Path) -> dict:
    if not path.is_file():
        raise DatasetLayoutError(f"expected {path}; not found")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise DatasetLayoutError(f"{path} is not valid JSON: {err}") from err
