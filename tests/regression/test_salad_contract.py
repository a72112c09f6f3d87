"""SALAD's published configuration and its token branch, against values written down here.

Izquierdo & Civera (CVPR 2024), "Optimal Transport Aggregation for Visual Place Recognition",
and the authors' code: m = 64 clusters of ℓ = 128 dims and a g = 256 global token give a
256 + 64·128 = 8448-dim descriptor; hidden width 512, 3 Sinkhorn iterations, the dustbin score
initialised to 1. The token is Linear → ReLU → Linear of the class token, L2-normalised, and
sits before the cluster part. SALAD needs more patches than clusters (the dustbin takes
N − m of the mass).

Found by mutation testing (``benchmarks/mutation.py --modules mgs2net/model/salad.py``): the
defaults, the ReLU of the token branch and the N > m check were not pinned by any test.
"""

from __future__ import annotations

import pytest
import torch


def test_default_salad_is_the_published_configuration():
    from mgs2net.model.salad import SALAD

    model = SALAD(768)
    assert (model.num_clusters, model.cluster_dim, model.token_dim) == (64, 128, 256)
    assert model.out_dim == 256 + 64 * 128 == 8448
    assert model.sinkhorn_iterations == 3
    assert float(model.dust_bin.detach()) == 1.0
    assert model.score[0].out_channels == 512 and model.score[3].out_channels == 64
    assert model.cluster_features[0].out_channels == 512 and model.cluster_features[3].out_channels == 128
    assert model.token_features[0].out_features == 512 and model.token_features[-1].out_features == 256
    with torch.no_grad():
        out = model.eval()(torch.randn(2, 768, 9, 8), torch.randn(2, 768))  # 72 patches > 64 clusters
    assert out.shape == (2, 8448)


def test_the_token_part_is_relu_of_the_first_linear_then_the_second_normalised():
    """The first g entries of the descriptor, rescaled to unit length, are
    W₂·max(W₁x + b₁, 0) + b₂ normalised, written with explicit loops over the weights."""
    from mgs2net.model.salad import SALAD

    torch.manual_seed(0)
    model = SALAD(4, num_clusters=2, cluster_dim=3, token_dim=3, hidden=5).double().eval()
    cls = torch.tensor([[1.5, -2.0, 0.5, 3.0]], dtype=torch.float64)
    fmap = torch.randn(1, 4, 2, 2, dtype=torch.float64)
    with torch.no_grad():
        out = model(fmap, cls)[0]
        W1, b1 = model.token_features[0].weight.detach(), model.token_features[0].bias.detach()
        W2, b2 = model.token_features[2].weight.detach(), model.token_features[2].bias.detach()
    hidden = [max(sum(float(W1[j, i]) * float(cls[0, i]) for i in range(4)) + float(b1[j]), 0.0) for j in range(5)]
    assert min(hidden) == 0.0 < max(hidden)  # the ReLU clips something on this input
    token = [sum(float(W2[k, j]) * hidden[j] for j in range(5)) + float(b2[k]) for k in range(3)]
    norm = sum(x * x for x in token) ** 0.5
    got = out[:3] / out[:3].norm()
    assert got.tolist() == pytest.approx([x / norm for x in token], abs=1e-12)
    # the token and the 2 cluster vectors are each unit length before the final normalisation: |out[:3]|² = 1/3
    assert float(out[:3].norm() ** 2) == pytest.approx(1.0 / 3.0, abs=1e-12)


@pytest.mark.parametrize("patches", [4, 3])
def test_salad_refuses_as_many_patches_as_clusters_or_fewer(patches):
    from mgs2net.model.salad import salad_marginals

    with pytest.raises(ValueError, match=rf"^SALAD needs more patches than clusters: {patches} patches, 4 clusters$"):
        salad_marginals(4, patches, 1, torch.zeros(1))
    log_a, log_b = salad_marginals(4, 6, 1, torch.zeros(1, dtype=torch.float64))
    # a = 1/(m+N) per cluster, (N−m)/(m+N) for the dustbin, b = 1/(m+N) per patch: 1/10, 2/10, 1/10
    assert torch.exp(log_a)[0].tolist() == pytest.approx([0.1] * 4 + [0.2], abs=1e-15)
    assert torch.exp(log_b)[0].tolist() == pytest.approx([0.1] * 6, abs=1e-15)
    assert log_a.dtype == torch.float64


def test_sinkhorn_with_no_iteration_returns_the_scores_themselves():
    """u = v = 0 before the first iteration: log P = scores."""
    from mgs2net.model.salad import log_sinkhorn

    scores = torch.tensor([[[0.3, -1.2, 2.0], [1.0, 0.5, -0.7]]], dtype=torch.float64)
    out = log_sinkhorn(torch.zeros(1, 2, dtype=torch.float64), torch.zeros(1, 3, dtype=torch.float64), scores, 0)
    assert out.tolist() == scores.tolist()
