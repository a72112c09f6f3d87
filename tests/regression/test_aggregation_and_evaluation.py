"""SALAD's aggregation against a brute-force computation, and the two retrieval directions
against rankings worked out by hand.

Verified failing (bug injected, test run, file restored with ``git checkout``):
- SALAD aggregating with uniform weights instead of the transport plan (``plan`` replaced by
  ``torch.full_like(plan, 1 / n)`` in ``SALAD.forward``).
- ``evaluate_split`` computing satellite→drone from the drone queries and satellite gallery.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch


# ----------------------------------------------------------------------------- SALAD: V = Σ_i P[k, i]·f[:, i]

def _sinkhorn_probability_domain(scores: np.ndarray, dustbin: float, iterations: int) -> np.ndarray:
    """SALAD's plan, written from the paper in the probability domain with explicit loops:
    K = exp(scores ⊕ dustbin row); a = 1/(m+N) per cluster, (N−m)/(m+N) for the dustbin; b = 1/(m+N)
    per patch; u = a / (K v), v = b / (Kᵀ u), starting from v = 1; P = diag(u) K diag(v)·(m+N)."""
    m, n = scores.shape
    K = np.exp(np.vstack([scores, np.full((1, n), dustbin)]))
    a = np.full(m + 1, 1.0 / (m + n))
    a[-1] = (n - m) / (m + n)
    b = np.full(n, 1.0 / (m + n))
    v = np.ones(n)
    for _ in range(iterations):
        u = np.array([a[k] / sum(K[k, i] * v[i] for i in range(n)) for k in range(m + 1)])
        v = np.array([b[i] / sum(K[k, i] * u[k] for k in range(m + 1)) for i in range(n)])
    P = np.array([[u[k] * K[k, i] * v[i] for i in range(n)] for k in range(m + 1)]) * (m + n)
    return P[:m]


def _brute_force_descriptor(f: np.ndarray, P: np.ndarray, token: np.ndarray) -> np.ndarray:
    """V[:, k] = Σ_i P[k, i] f[:, i], each column normalised, flattened ℓ-major after the
    normalised token, the whole normalised (SALAD's layout)."""
    ell, n = f.shape
    m = P.shape[0]
    V = np.zeros((ell, m))
    for k in range(m):
        for i in range(n):
            V[:, k] += P[k, i] * f[:, i]
    V /= np.linalg.norm(V, axis=0, keepdims=True)
    out = np.concatenate([token / np.linalg.norm(token), V.reshape(-1)])
    return out / np.linalg.norm(out)


def test_salad_descriptor_is_the_transport_weighted_sum_of_patch_features():
    """Small SALAD (C 6, m 4 clusters, ℓ 3, g 5, N = 9 patches), eval mode: its descriptor equals
    the brute-force one built from its own per-patch features and scores (1×1 convs evaluated
    patch by patch) and an independent Sinkhorn. Uniform weights instead of the plan miss by
    far more than the 1e-6 tolerance (checked below, so the test can fail)."""
    from mgs2net.model.salad import SALAD

    torch.manual_seed(0)
    model = SALAD(6, num_clusters=4, cluster_dim=3, token_dim=5, hidden=8, sinkhorn_iterations=3).double().eval()
    with torch.no_grad():
        model.dust_bin.fill_(0.7)
    gen = torch.Generator().manual_seed(1)
    fmap = torch.randn(1, 6, 3, 3, generator=gen, dtype=torch.float64) * 2.0
    cls = torch.randn(1, 6, generator=gen, dtype=torch.float64)
    with torch.no_grad():
        got = model(fmap, cls)[0].numpy()
        patches = fmap[0].flatten(1).T  # [N, C], row-major over (row, col) as flatten(2)
        conv = lambda seq, x: seq[3](torch.relu(torch.nn.functional.linear(x, seq[0].weight[:, :, 0, 0], seq[0].bias)).unsqueeze(-1).unsqueeze(-1)).flatten()  # noqa: E731
        f = np.stack([conv(model.cluster_features, p).numpy() for p in patches], axis=1)  # [ℓ, N]
        scores = np.stack([conv(model.score, p).numpy() for p in patches], axis=1)  # [m, N]
        token = model.token_features(cls)[0].numpy()
    P = _sinkhorn_probability_domain(scores, 0.7, 3)
    expected = _brute_force_descriptor(f, P, token)
    assert got.shape == (5 + 4 * 3,)
    assert got == pytest.approx(expected, abs=1e-9)
    uniform = _brute_force_descriptor(f, np.full_like(P, 1.0 / 9), token)
    assert np.abs(uniform - expected).max() > 1e-2  # the plan matters on this input


# ----------------------------------------------------------------------------- retrieval directions

def _write(path, rgb):
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.full((16, 16, 3), rgb, np.uint8)).save(path)


def _write_three_class_split(root):
    """Classes A, B, C of single-colour 16 px images: drone A red, B blue + green, C green-red;
    satellite A red, B blue, C green (each in its query and gallery folder)."""
    red, green, blue, green_red = (255, 0, 0), (0, 255, 0), (0, 0, 255), (60, 255, 0)
    drone = {"A": [red], "B": [blue, green], "C": [green_red]}
    satellite = {"A": red, "B": blue, "C": green}
    for group in ("query_drone", "gallery_drone"):
        for cid, colours in drone.items():
            for j, rgb in enumerate(colours):
                _write(root / group / cid / f"{j}.png", rgb)
    for group in ("query_satellite", "gallery_satellite"):
        for cid, rgb in satellite.items():
            _write(root / group / cid / "0.png", rgb)


class _MeanColour(torch.nn.Module):
    """A fixed descriptor: the image's mean (normalised) colour — identical images give
    identical descriptors, different colours different ones, so rankings are known by hand."""

    class config:  # noqa: N801 — the attribute evaluate_split reads
        uses_depth = False

    def forward(self, image, depth=None):
        class Out:
            descriptor = torch.nn.functional.normalize(image.mean(dim=(2, 3)), dim=-1)

        return Out()


def test_each_retrieval_direction_uses_its_own_queries_and_gallery(tmp_path):
    """Buildings A, B, C. Drone views: A red; B blue and pure green; C green with a touch of
    red. Satellite tiles (queries = gallery, as in University-1652): A red, B blue, C pure green.
    Drone→satellite (4 queries): A✓, B-blue✓, B-green finds C's tile ✗, C-green✓ → R@1 = 3/4.
    Satellite→drone (3 queries): A✓, B✓, C's pure green finds B's identical green view ✗ → R@1 = 2/3.
    Evaluating one direction as the other swaps 3/4 and 2/3."""
    from mgs2net.data.university1652 import read_retrieval_split
    from mgs2net.evaluate import evaluate_split

    _write_three_class_split(tmp_path)
    result = evaluate_split(_MeanColour(), read_retrieval_split(tmp_path), 16, None)
    assert result["counts"] == {"query_drone": 4, "gallery_satellite": 3, "query_satellite": 3, "gallery_drone": 4}
    assert result["drone_to_satellite"]["R@1"] == pytest.approx(3 / 4)
    assert result["satellite_to_drone"]["R@1"] == pytest.approx(2 / 3)
    # C's satellite query: its one true drone view is second (rank r = 1) behind B's green: AP = 1/(2(r+1)) = 1/4
    assert result["satellite_to_drone"]["AP"] == pytest.approx((1.0 + 1.0 + 0.25) / 3)
    assert "R@5" not in result["satellite_to_drone"]  # a gallery of 4 has no Recall@5
