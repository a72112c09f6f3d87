"""Gallery index: satellite-tile descriptors in a FAISS inner-product index, and the
gallery cache that ties them to the tiles' georeference and to the model that made them.

Descriptors are unit norm, so inner product = cosine similarity. Three index kinds:

* ``exact`` — ``IndexFlatIP``: exhaustive, for small areas (float32: 4·D bytes a tile).
* ``hnsw`` — ``IndexHNSWFlat`` (inner product): graph search, float32 vectors kept.
* ``ivfpq`` — ``IndexIVFPQ`` (inner product: coarse quantiser + product-quantised codes,
  ``m`` bytes a tile) whose top ``refine_factor``·k are re-ranked on 8-bit scalar-quantised
  vectors (``IndexRefine`` + ``IndexScalarQuantizer``, D bytes a tile): for large areas.
  Its recall against exact search is measured by ``benchmarks/cvgl_fixes.py``
  (``recall_vs_exact``).

Prior-constrained search (the normal case in flight) restricts the search to the tiles
whose centre lies within a radius of the predicted ground point: exact inner products
over that subset (:meth:`GalleryIndex.search_subset`; the compressed kinds use a FAISS
``IDSelectorBatch``).

:class:`Gallery` is what a fix source loads: descriptors + tile ids + tile centres
(local NE metres) + tile size and GSD + the model's fingerprint (:func:`model_fingerprint`).
Saved as ``NAME.npz`` (arrays, no pickles) and ``NAME.json`` (metadata); a gallery of
another model is refused (:class:`GalleryModelMismatch`).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

INDEX_KINDS = ("exact", "hnsw", "ivfpq")


class GalleryError(ValueError):
    """A gallery that cannot be used (empty, inconsistent, unreadable); names the file."""


class GalleryModelMismatch(GalleryError):
    """The gallery's descriptors were computed by another model."""


class GalleryIndex:
    def __init__(self, descriptors: np.ndarray, keys: Sequence[str], kind: str = "exact", *, hnsw_m: int = 32,
                 ivf_lists: int | None = None, pq_m: int | None = None, nprobe: int = 16, ef_search: int = 64,
                 refine_factor: int = 16, seed: int = 0, keep_descriptors: bool = True) -> None:
        import faiss

        descriptors = np.ascontiguousarray(descriptors, dtype=np.float32)
        if descriptors.ndim != 2 or len(descriptors) != len(keys):
            raise GalleryError(f"descriptors {descriptors.shape} and {len(keys)} keys do not match")
        if len(keys) == 0:
            raise GalleryError("the gallery is empty (no tile descriptors)")
        if not np.all(np.isfinite(descriptors)):
            raise GalleryError(f"{int((~np.isfinite(descriptors)).any(axis=1).sum())} gallery descriptors are not finite")
        norms = np.linalg.norm(descriptors, axis=1)
        if not np.allclose(norms, 1.0, atol=1e-3):
            raise GalleryError(f"gallery descriptors must be unit norm (norms {norms.min():.4f}…{norms.max():.4f})")
        if kind not in INDEX_KINDS:
            raise GalleryError(f"index kind {kind!r} is not one of {INDEX_KINDS}")
        self.keys = list(keys)
        self.kind = kind
        dim = descriptors.shape[1]
        self.dim = dim
        self.descriptors = descriptors if (keep_descriptors or kind == "exact") else None
        if kind == "exact":
            self.index = faiss.IndexFlatIP(dim)
        elif kind == "hnsw":
            self.index = faiss.IndexHNSWFlat(dim, hnsw_m, faiss.METRIC_INNER_PRODUCT)
            self.index.hnsw.efSearch = ef_search
        else:
            n_lists = ivf_lists or max(1, int(np.sqrt(len(keys))))
            m = pq_m or _largest_divisor_at_most(dim, 64)
            quantizer = faiss.IndexFlatIP(dim)
            ivf = faiss.IndexIVFPQ(quantizer, dim, n_lists, m, 8, faiss.METRIC_INNER_PRODUCT)
            ivf.cp.seed = seed
            ivf.pq.cp.seed = seed
            ivf.nprobe = nprobe
            sq = faiss.IndexScalarQuantizer(dim, faiss.ScalarQuantizer.QT_8bit, faiss.METRIC_INNER_PRODUCT)
            self.index = faiss.IndexRefine(ivf, sq)
            self.index.k_factor = float(refine_factor)
            n_train = min(len(keys), max(40 * n_lists, 10_000))
            rng = np.random.default_rng(seed)
            sample = descriptors[np.sort(rng.choice(len(keys), n_train, replace=False))] if n_train < len(keys) else descriptors
            self.index.train(sample)
            self._parts = (quantizer, ivf, sq)  # the Python wrappers own the C++ objects
        self.index.add(descriptors)

    def __len__(self) -> int:
        return len(self.keys)

    def memory_mb(self) -> float:
        """Size of the serialised FAISS index, MB (what searching needs resident)."""
        import faiss

        return float(faiss.serialize_index(self.index).nbytes / 1e6)

    def search(self, queries: np.ndarray, k: int = 5) -> tuple[np.ndarray, list[list[str]]]:
        """Top-k ``(similarities [Q, k], keys)`` per query, best first."""
        sims, idx = self.search_ids(queries, k)
        return sims, [[self.keys[i] for i in row if i >= 0] for row in idx]

    def search_ids(self, queries: np.ndarray, k: int = 5) -> tuple[np.ndarray, np.ndarray]:
        """Top-k ``(similarities [Q, k], row indices [Q, k])`` (−1 where fewer than k)."""
        queries = self._queries(queries)
        return self.index.search(queries, min(k, len(self.keys)))

    def search_subset(self, query: np.ndarray, ids: np.ndarray, k: int = 5) -> tuple[np.ndarray, np.ndarray]:
        """Top-k over the gallery rows ``ids`` only: ``(similarities [k'], row indices [k'])``."""
        ids = np.asarray(ids, dtype=np.int64)
        if ids.size == 0:
            return np.zeros(0, np.float32), np.zeros(0, np.int64)
        q = self._queries(query)[0]
        if self.descriptors is not None:
            sims = self.descriptors[ids] @ q
            order = np.argsort(-sims, kind="stable")[:k]
            return sims[order], ids[order]
        # compressed kinds: the subset's (8-bit / stored) vectors, exact inner products
        store = self._parts[2] if self.kind == "ivfpq" else self.index.storage
        vectors = np.stack([store.reconstruct(int(i)) for i in ids])
        sims = vectors @ q
        order = np.argsort(-sims, kind="stable")[:k]
        return sims[order], ids[order]

    def _queries(self, queries) -> np.ndarray:
        q = np.ascontiguousarray(np.atleast_2d(queries), dtype=np.float32)
        if q.shape[1] != self.dim:
            raise GalleryError(f"query descriptors have {q.shape[1]} dims, the gallery {self.dim}")
        if not np.all(np.isfinite(q)):
            raise GalleryError("query descriptor is not finite")
        return q

    def save(self, path: str | Path) -> None:
        np.savez(Path(path), descriptors=self.descriptors, keys=np.array(self.keys, dtype=str))

    @classmethod
    def load(cls, path: str | Path) -> "GalleryIndex":
        with np.load(Path(path), allow_pickle=False) as f:
            return cls(f["descriptors"], [str(k) for k in f["keys"]])


def _largest_divisor_at_most(n: int, cap: int) -> int:
    return max(d for d in range(1, min(n, cap) + 1) if n % d == 0)


def model_fingerprint(model) -> str:
    """SHA-256 (first 16 hex) of a model's configuration and weights: galleries and fix
    calibrations are keyed by it. Only the configuration fields that differ from their defaults
    enter it, so a field added to the schema later (at a default that keeps the old behaviour)
    does not orphan the galleries and calibrations of existing checkpoints."""
    stored = getattr(model, "stored_fingerprint", None)  # a mgs2net.compiled.StoredDescriptor: its checkpoint's
    if isinstance(stored, str):
        return stored
    import torch

    h = hashlib.sha256()
    config = getattr(model, "config", None)
    if config is not None:
        h.update(config.model_dump_json(exclude_defaults=True).encode())
    with torch.no_grad():
        for name, tensor in sorted(model.state_dict().items()):
            h.update(name.encode())
            h.update(np.ascontiguousarray(tensor.detach().cpu().float().numpy()).tobytes())
    return h.hexdigest()[:16]


@dataclass
class Gallery:
    """Tile descriptors with their georeference and the fingerprint of the model that made them.

    ``centres_ne_m`` ``[N, 2]``: tile centres in the local NE frame of ``origin`` (m);
    ``tile_size_m``, ``gsd_m``: the tiles' side and ground sampling distance; ``stride_m``:
    grid spacing (neighbours are tiles within 1.5 strides)."""

    descriptors: np.ndarray
    tile_ids: list[str]
    centres_ne_m: np.ndarray
    tile_size_m: float
    gsd_m: float
    stride_m: float
    origin: dict
    model_hash: str
    index_kind: str = "exact"
    metadata: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.centres_ne_m = np.asarray(self.centres_ne_m, dtype=float).reshape(-1, 2)
        if len(self.tile_ids) != len(self.centres_ne_m):
            raise GalleryError(f"{len(self.tile_ids)} tile ids but {len(self.centres_ne_m)} tile centres")
        self.index = GalleryIndex(self.descriptors, self.tile_ids, self.index_kind)
        self.descriptors = self.index.descriptors

    def __len__(self) -> int:
        return len(self.tile_ids)

    def check_model(self, model_hash: str, source: str = "gallery") -> None:
        if model_hash != self.model_hash:
            raise GalleryModelMismatch(
                f"{source} was computed by model {self.model_hash}, this localizer's model is {model_hash}: "
                "recompute the gallery with this model")

    def tiles_within(self, centre_ne, radius_m: float) -> np.ndarray:
        """Row indices of the tiles whose centre lies within ``radius_m`` of ``centre_ne`` (m)."""
        d = np.hypot(*(self.centres_ne_m - np.asarray(centre_ne, float)[None]).T)
        return np.nonzero(d <= radius_m)[0]

    def neighbour_radius_m(self) -> float:
        return 1.5 * self.stride_m

    def save(self, path: str | Path) -> Path:
        path = Path(path).with_suffix(".npz")
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(path, descriptors=self.descriptors, tile_ids=np.array(self.tile_ids, dtype=str), centres_ne_m=self.centres_ne_m)
        meta = {"format": "navfuse-gallery-v1", "model_hash": self.model_hash, "tile_size_m": self.tile_size_m,
                "gsd_m": self.gsd_m, "stride_m": self.stride_m, "origin": self.origin, "index_kind": self.index_kind,
                "tiles": len(self.tile_ids), **self.metadata}
        path.with_suffix(".json").write_text(json.dumps(meta, indent=1))
        return path

    @classmethod
    def load(cls, path: str | Path, expected_model_hash: str | None = None) -> "Gallery":
        path = Path(path).with_suffix(".npz")
        meta_path = path.with_suffix(".json")
        if not path.is_file() or not meta_path.is_file():
            raise GalleryError(f"gallery {path} (+ {meta_path.name}) not found")
        try:
            meta = json.loads(meta_path.read_text())
            with np.load(path, allow_pickle=False) as f:
                arrays = {k: f[k] for k in ("descriptors", "tile_ids", "centres_ne_m")}
        except (OSError, ValueError, KeyError, json.JSONDecodeError) as err:
            raise GalleryError(f"gallery {path}: cannot read ({err})") from err
        if meta.get("format") != "navfuse-gallery-v1":
            raise GalleryError(f"gallery {meta_path}: format {meta.get('format')!r}, expected 'navfuse-gallery-v1'")
        if expected_model_hash is not None and meta["model_hash"] != expected_model_hash:
            raise GalleryModelMismatch(
                f"gallery {path} was computed by model {meta['model_hash']}, expected {expected_model_hash}: recompute it")
        known = {"format", "model_hash", "tile_size_m", "gsd_m", "stride_m", "origin", "index_kind", "tiles"}
        return cls(arrays["descriptors"], [str(t) for t in arrays["tile_ids"]], arrays["centres_ne_m"], float(meta["tile_size_m"]),
                   float(meta["gsd_m"]), float(meta["stride_m"]), meta["origin"], meta["model_hash"], meta.get("index_kind", "exact"),
                   {k: v for k, v in meta.items() if k not in known})
