"""Multi-Similarity (library-backed) against the formula written out by hand; SGC hinge behaviour."""

from __future__ import annotations

import pytest
import torch

from mgs2net.losses import multi_similarity_loss, sgc_activations, sgc_loss


def _reference_multi_similarity(desc, labels, alpha=1.0, beta=50.0, base=0.0, epsilon=0.1):
    """Wang et al. (CVPR 2019) Multi-Similarity loss with its miner, written out by hand."""
    desc = torch.nn.functional.normalize(desc, dim=1)
    sim = desc @ desc.T
    n = len(labels)
    total = desc.new_zeros(())
    for a in range(n):
        pos = [p for p in range(n) if p != a and labels[p] == labels[a]]
        neg = [q for q in range(n) if labels[q] != labels[a]]
        if not pos or not neg:
            continue
        s = sim[a].detach()
        max_neg, min_pos = max(s[q] for q in neg), min(s[p] for p in pos)
        hard_pos = [p for p in pos if s[p] - epsilon < max_neg]
        hard_neg = [q for q in neg if s[q] + epsilon > min_pos]
        term = desc.new_zeros(())
        if hard_pos:
            term = term + torch.log1p(torch.exp(-alpha * (sim[a, hard_pos] - base)).sum()) / alpha
        if hard_neg:
            term = term + torch.log1p(torch.exp(beta * (sim[a, hard_neg] - base)).sum()) / beta
        total = total + term
    return total / n


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_multi_similarity_loss_equals_hand_computed_formula_with_salad_settings(seed):
    g = torch.Generator().manual_seed(seed)
    desc = torch.nn.functional.normalize(torch.randn(48, 24, generator=g), dim=1)
    labels = torch.randint(0, 12, (48,), generator=g)
    expected = _reference_multi_similarity(desc, labels)
    assert float(expected) > 0.1
    assert float(multi_similarity_loss(desc, labels)) == pytest.approx(float(expected), rel=1e-5)


def test_multi_similarity_gradient_equals_hand_computed_formula():
    g = torch.Generator().manual_seed(3)
    base = torch.nn.functional.normalize(torch.randn(16, 8, generator=g), dim=1)
    labels = torch.arange(8).repeat_interleave(2)
    ours, reference = base.clone().requires_grad_(), base.clone().requires_grad_()
    multi_similarity_loss(ours, labels).backward()
    _reference_multi_similarity(reference, labels).backward()
    assert float(reference.grad.abs().max()) > 1e-3
    assert torch.allclose(ours.grad, reference.grad, atol=1e-6)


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
