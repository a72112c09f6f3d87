"""Multi-Similarity against pytorch-metric-learning; SGC hinge behaviour."""

from __future__ import annotations

import pytest
import torch
from pytorch_metric_learning.distances import CosineSimilarity, DotProductSimilarity
from pytorch_metric_learning.losses import MultiSimilarityLoss
from pytorch_metric_learning.miners import MultiSimilarityMiner

from mgs2net.losses import multi_similarity_loss, sgc_activations, sgc_loss


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_multi_similarity_loss_equals_library_with_salad_settings(seed):
    g = torch.Generator().manual_seed(seed)
    desc = torch.nn.functional.normalize(torch.randn(48, 24, generator=g), dim=1)
    labels = torch.randint(0, 12, (48,), generator=g)
    lib_loss = MultiSimilarityLoss(alpha=1.0, beta=50, base=0.0, distance=DotProductSimilarity())
    lib_miner = MultiSimilarityMiner(epsilon=0.1, distance=CosineSimilarity())
    expected = lib_loss(desc, labels, lib_miner(desc, labels))
    assert float(multi_similarity_loss(desc, labels)) == pytest.approx(float(expected), rel=1e-6)


def test_multi_similarity_gradient_equals_library():
    g = torch.Generator().manual_seed(3)
    base = torch.nn.functional.normalize(torch.randn(16, 8, generator=g), dim=1)
    labels = torch.arange(8).repeat_interleave(2)
    ours, theirs = base.clone().requires_grad_(), base.clone().requires_grad_()
    multi_similarity_loss(ours, labels).backward()
    lib = MultiSimilarityLoss(alpha=1.0, beta=50, base=0.0, distance=DotProductSimilarity())
    lib(theirs, labels, MultiSimilarityMiner(epsilon=0.1)(theirs, labels)).backward()
    assert torch.allclose(ours.grad, theirs.grad, atol=1e-6)


def _two_region_mask() -> torch.Tensor:
    """M_geo: left half 0.9 (co-visible plane), right half 0.1 (facade)."""
    m = torch.full((1, 1, 4, 8), 0.9)
    m[..., 4:] = 0.1
    return m


def test_sgc_is_zero_when_planes_outweigh_facades_by_the_margin():
    f = torch.zeros(1, 3, 4, 8)
    f[..., :4] = 2.0  # v_P = 2.0
    f[..., 4:] = -1.5  # v_N = 1.5 (absolute value) → v_P − v_N = 0.5 = ξ
    v_p, v_n, valid = sgc_activations(f, _two_region_mask())
    assert (float(v_p), float(v_n), bool(valid)) == (2.0, 1.5, True)
    assert float(sgc_loss(f, _two_region_mask(), margin=0.5)) == 0.0


def test_sgc_hinge_value_and_gradient_lowers_vn_minus_vp():
    f = torch.zeros(1, 3, 4, 8)
    f[..., :4] = 0.5
    f[..., 4:] = 1.0
    f.requires_grad_()
    loss = sgc_loss(f, _two_region_mask(), margin=0.5)
    assert float(loss.detach()) == pytest.approx(1.0 - 0.5 + 0.5)
    loss.backward()
    with torch.no_grad():
        stepped = f - 0.1 * f.grad
        v_p0, v_n0, _ = sgc_activations(f, _two_region_mask())
        v_p1, v_n1, _ = sgc_activations(stepped, _two_region_mask())
    assert float(v_n1 - v_p1) < float(v_n0 - v_p0)


def test_sgc_ignores_images_without_structural_contrast():
    f = torch.ones(2, 3, 4, 8, requires_grad=True)
    flat = torch.full((1, 1, 4, 8), 0.92)
    masks = torch.cat([flat, _two_region_mask()])
    # image 0 (flat, constant M_geo) has empty M_P and M_N; image 1: v_N = v_P = 1 → hinge ξ
    assert float(sgc_loss(f, masks, margin=0.5).detach()) == pytest.approx(0.5)
    assert float(sgc_loss(f[:1], flat, margin=0.5).detach()) == 0.0
