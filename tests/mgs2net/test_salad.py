"""SALAD: optimal-transport marginals and agreement with an independent Sinkhorn."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from mgs2net.model.salad import SALAD, log_sinkhorn, matching_plan, salad_marginals


def _scores(b=2, m=8, n=20, seed=0):
    return torch.randn(b, m, n, generator=torch.Generator().manual_seed(seed), dtype=torch.float64) * 2


def test_log_sinkhorn_converges_to_row_and_column_marginals():
    scores = _scores()
    b, m, n = scores.shape
    aug = torch.cat([scores, torch.ones(b, 1, n, dtype=scores.dtype)], dim=1)
    log_a, log_b = salad_marginals(m, n, b, scores)
    plan = torch.exp(log_sinkhorn(log_a, log_b, aug, iterations=200))
    assert torch.allclose(plan.sum(dim=2), log_a.exp(), atol=1e-3)
    assert torch.allclose(plan.sum(dim=1), log_b.exp(), atol=1e-3)


def test_salad_marginals_give_dustbin_the_surplus_mass():
    log_a, log_b = salad_marginals(8, 20, 1, torch.zeros(1))
    a, bm = log_a.exp()[0], log_b.exp()[0]
    assert a[:-1].tolist() == pytest.approx([1 / 28] * 8)
    assert float(a[-1]) == pytest.approx(12 / 28)
    assert float(a.sum()) == pytest.approx(float(bm.sum()))  # balanced: 20/28 each


def _reference_plan(scores: np.ndarray, dustbin: float, iterations: int) -> np.ndarray:
    """Probability-domain Sinkhorn scaling (u = a / K v, v = b / Kᵀ u), SALAD's marginals."""
    m, n = scores.shape
    k = np.exp(np.vstack([scores, np.full((1, n), dustbin)]))
    a = np.full(m + 1, 1 / (m + n))
    a[-1] = (n - m) / (m + n)
    bm = np.full(n, 1 / (m + n))
    v = np.ones(n)
    for _ in range(iterations):
        u = a / (k @ v)
        v = bm / (k.T @ u)
    return (u[:, None] * k * v[None, :] * (m + n))[:m]


def test_three_iteration_plan_equals_independent_reference():
    scores = _scores(b=3)
    plan = matching_plan(scores, torch.tensor(1.0, dtype=torch.float64), iterations=3)
    for i in range(3):
        ref = _reference_plan(scores[i].numpy(), 1.0, 3)
        np.testing.assert_allclose(plan[i].numpy(), ref, rtol=1e-9, atol=1e-12)


def test_salad_output_is_token_plus_unit_clusters():
    salad = SALAD(in_channels=16, num_clusters=4, cluster_dim=6, token_dim=5, hidden=8, dropout=0.0).eval()
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():
        out = salad(torch.randn(2, 16, 3, 3, generator=g), torch.randn(2, 16, generator=g))
    assert out.shape == (2, 5 + 4 * 6)
    assert torch.allclose(out.norm(dim=1), torch.ones(2), atol=1e-6)
    # token and every cluster are normalised before the final norm: equal norms 1/sqrt(1 + m)
    scale = 1 / math.sqrt(1 + 4)
    assert float(out[0, :5].norm()) == pytest.approx(scale, rel=1e-5)
    clusters = out[0, 5:].view(6, 4)  # ℓ-major flattening
    assert torch.allclose(clusters.norm(dim=0), torch.full((4,), scale), rtol=1e-5)
