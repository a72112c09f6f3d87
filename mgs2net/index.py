"""Gallery index: satellite-tile descriptors in a FAISS inner-product index.

Descriptors are unit norm, so inner product = cosine similarity. Saved as a ``.npz``
(descriptors float32 + tile keys), no pickles.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np


class GalleryIndex:
    def __init__(self, descriptors: np.ndarray, keys: Sequence[str]) -> None:
        import faiss

        descriptors = np.ascontiguousarray(descriptors, dtype=np.float32)
        if descriptors.ndim != 2 or len(descriptors) != len(keys):
            raise ValueError(f"descriptors {descriptors.shape} and {len(keys)} keys do not match")
        norms = np.linalg.norm(descriptors, axis=1)
        if not np.allclose(norms, 1.0, atol=1e-3):
            raise ValueError(f"gallery descriptors must be unit norm (norms {norms.min():.4f}…{norms.max():.4f})")
        self.keys = list(keys)
        self.descriptors = descriptors
        self.index = faiss.IndexFlatIP(descriptors.shape[1])
        self.index.add(descriptors)

    def search(self, queries: np.ndarray, k: int = 5) -> tuple[np.ndarray, list[list[str]]]:
        """Top-k ``(similarities [Q, k], keys)`` per query, best first."""
        queries = np.ascontiguousarray(np.atleast_2d(queries), dtype=np.float32)
        sims, idx = self.index.search(queries, min(k, len(self.keys)))
        return sims, [[self.keys[i] for i in row] for row in idx]

    def save(self, path: str | Path) -> None:
        np.savez(Path(path), descriptors=self.descriptors, keys=np.array(self.keys, dtype=str))

    @classmethod
    def load(cls, path: str | Path) -> "GalleryIndex":
        with np.load(Path(path), allow_pickle=False) as f:
            return cls(f["descriptors"], [str(k) for k in f["keys"]])
