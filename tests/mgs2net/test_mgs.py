"""MGS-A weights and MGS-F geometry on synthetic depth."""

from __future__ import annotations

import math

import pytest
import torch

from mgs2net.model.mgs_a import MGSA
from mgs2net.model.mgs_f import MGSF


def test_mgsa_branch_weights_sum_to_one_per_pixel():
    mgsa = MGSA(channels=12)
    g = torch.Generator().manual_seed(0)
    f_r, f_d = torch.randn(2, 12, 9, 7, generator=g), torch.randn(2, 12, 9, 7, generator=g)
    f_a, w = mgsa(f_r, f_d)
    assert w.shape == (2, 3, 9, 7)
    assert torch.allclose(w.sum(dim=1), torch.ones(2, 9, 7), atol=1e-6)
    assert f_a.shape == f_r.shape


def test_mgsa_is_residual_plus_weighted_branches():
    mgsa = MGSA(channels=4)
    g = torch.Generator().manual_seed(0)
    f_r, f_d = torch.randn(1, 4, 8, 8, generator=g), torch.randn(1, 4, 8, 8, generator=g)
    f_a, w = mgsa(f_r, f_d)
    expected = f_r + w[:, :1] * f_r + w[:, 1:2] * mgsa.phi2(f_r) + w[:, 2:] * mgsa.phi3(f_r)
    assert torch.allclose(f_a, expected, atol=1e-6)
    assert mgsa.phi2.dilation == (2, 2) and mgsa.phi3.dilation == (4, 4) and mgsa.phi2.groups == 4


def test_flat_plane_gives_sigmoid_s_plus_beta_everywhere():
    mgsf = MGSF()
    depth = torch.full((1, 1, 16, 16), 120.0)
    geo = mgsf.geometry(depth)
    expected = 1 / (1 + math.exp(-(5.0 - 2.5)))
    assert float(geo["m_edge"].sum()) == 0.0
    assert torch.allclose(geo["m_geo"], torch.full_like(depth, expected), atol=1e-6)
    assert geo["n_dom"][0].tolist() == pytest.approx([0.0, 0.0, 1.0], abs=1e-6)


def _wall_scene() -> torch.Tensor:
    """Nadir view, 32×32 grid: ground at 100 m (columns 0…11), a facade seen at a slant
    over columns 12…23 (depth falls 100 → 70 m, a smooth slope), a flat roof at 70 m
    (24…26), then a 30 m drop back to the ground at column 27 (a depth discontinuity)."""
    depth = torch.full((32, 32), 100.0)
    depth[:, 12:24] = torch.linspace(100.0, 70.0, 12)
    depth[:, 24:27] = 70.0
    return depth.view(1, 1, 32, 32)


def test_wall_has_lower_geometric_mask_than_ground():
    with torch.no_grad():
        geo = MGSF().geometry(_wall_scene())
    m_geo = geo["m_geo"][0, 0]
    ground = m_geo[4:28, 2:9].mean()
    wall = m_geo[4:28, 15:21].mean()
    assert float(ground) > 0.9
    assert float(wall) < 0.5 * float(ground)


def test_edge_mask_fires_on_depth_discontinuity_not_on_flat_ground():
    geo = MGSF().geometry(_wall_scene())
    edges = geo["m_edge"][0, 0]
    assert float(edges[:, 25:29].mean()) == 1.0  # the 30 m drop between roof and ground
    assert float(edges[:, 0:10].sum()) == 0.0
    assert float(edges[:, 12:24].sum()) == 0.0  # the slanted facade is a slope, not an edge  # the slanted facade is a slope, not an edge


def test_edges_take_the_learnable_neutral_prior_mu():
    mgsf = MGSF()
    with torch.no_grad():
        mgsf.mu.fill_(0.3)
    geo = mgsf.geometry(_wall_scene())
    on_edges = geo["m_geo"][geo["m_edge"] > 0]
    assert on_edges.numel() > 0 and torch.allclose(on_edges, torch.full_like(on_edges, 0.3))


def test_modulation_adds_lambda_times_mask_to_every_channel():
    mgsf = MGSF(lambda_init=2.0)
    f_a = torch.zeros(1, 5, 32, 32)
    f_tilde, m_geo = mgsf(f_a, _wall_scene())
    assert torch.allclose(f_tilde, 2.0 * m_geo.expand(-1, 5, -1, -1))
