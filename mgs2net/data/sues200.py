"""SUES-200 (Zhu et al., 2023) in the layout of its benchmark code after the
train/test split (``script/split_dataset.py`` of Reza-Zhu/SUES-200-Benchmark)::

    ROOT/Training/<altitude>/drone/<class_id>/*.jpg
    ROOT/Training/<altitude>/satellite/<class_id>/*.png|jpg
    ROOT/Testing/<altitude>/query_drone/<class_id>/*.jpg
    ROOT/Testing/<altitude>/gallery_satellite/<class_id>/*      (all 200 satellites)
    ROOT/Testing/<altitude>/query_satellite/<class_id>/*
    ROOT/Testing/<altitude>/gallery_drone/<class_id>/*          (all 200 locations)

Altitudes 150, 200, 250, 300 m; 120 training and 80 test locations (the benchmark's
``split_datasets.py`` copies every location into both galleries, so the gallery holds the
200 satellites as the protocol requires; this loader takes the folders as they are).
"""

from __future__ import annotations

from pathlib import Path

from mgs2net.data.common import DatasetLayoutError, require_dir
from mgs2net.data.university1652 import PairSplit, RetrievalSplit, read_pair_split, read_retrieval_split

ALTITUDES_M = (150, 200, 250, 300)


class Sues200:
    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        require_dir(self.root, "dataset root")

    @staticmethod
    def _check_altitude(altitude_m: int) -> str:
        if altitude_m not in ALTITUDES_M:
            raise DatasetLayoutError(f"SUES-200 altitude {altitude_m} m is not one of {ALTITUDES_M}")
        return str(altitude_m)

    def train_split(self, altitude_m: int) -> PairSplit:
        alt = require_dir(self.root / "Training" / self._check_altitude(altitude_m), "Training/<altitude>")
        return read_pair_split(alt / "drone", alt / "satellite")

    def test_split(self, altitude_m: int) -> RetrievalSplit:
        return read_retrieval_split(self.root / "Testing" / self._check_altitude(altitude_m))
