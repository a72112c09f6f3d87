"""Training losses: Multi-Similarity (with its miner) and the Structure-Guided Contrastive loss.

``L_total = L_MS + λ_geo · L_SGC`` (paper Eq. 15; λ_geo = 1.0, ξ = 0.5).

The Multi-Similarity loss and miner are pytorch-metric-learning's, with the settings
MixVPR and SALAD use (α = 1, β = 50, base = 0, ``DotProductSimilarity``; miner ε = 0.1,
``CosineSimilarity``); the tests check them against the formula written out by hand.

SGC per-image thresholds (the paper says only "dynamically computed"): over the
M_geo values of one image, ``τ_high = mean + 0.5·std`` and ``τ_low = mean − 0.5·std``.
An image whose M_P or M_N is empty (e.g. a flat scene where M_geo is constant) has no
structural contrast and is left out; L_SGC is the mean over the remaining images
(0 when none remain).
"""

from __future__ import annotations

from functools import lru_cache

import torch


@lru_cache(maxsize=8)
def _ms_loss_and_miner(alpha: float, beta: float, base: float, epsilon: float):
    """pytorch-metric-learning's loss and miner, configured as MixVPR and SALAD use them."""
    from pytorch_metric_learning.distances import CosineSimilarity, DotProductSimilarity
    from pytorch_metric_learning.losses import MultiSimilarityLoss
    from pytorch_metric_learning.miners import MultiSimilarityMiner

    loss = MultiSimilarityLoss(alpha=alpha, beta=beta, base=base, distance=DotProductSimilarity())
    miner = MultiSimilarityMiner(epsilon=epsilon, distance=CosineSimilarity())
    return loss, miner


def multi_similarity_loss(
    descriptors: torch.Tensor,
    labels: torch.Tensor,
    alpha: float = 1.0,
    beta: float = 50.0,
    base: float = 0.0,
    epsilon: float = 0.1,
) -> torch.Tensor:
    """Multi-Similarity loss on the pairs its miner keeps (pytorch-metric-learning).

    Mean over anchors of ``1/α·log(1+Σ_P e^{−α(S−base)}) + 1/β·log(1+Σ_N e^{β(S−base)})``
    with S the dot product of the (L2-normalised) descriptors; the miner keeps a
    positive if ``S_ap − ε < max_n S_an`` and a negative if ``S_an + ε > min_p S_ap``.
    """
    loss, miner = _ms_loss_and_miner(float(alpha), float(beta), float(base), float(epsilon))
    return loss(descriptors, labels, miner(descriptors, labels))


def sgc_activations(f_tilde_a: torch.Tensor, m_geo: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(v_P [B], v_N [B], valid [B])`` of the SGC loss (paper Eq. 12–13).

    A_sem = channel-mean |F̃_A|; M_P = [M_geo > τ_high], M_N = [M_geo < τ_low]."""
    a_sem = f_tilde_a.abs().mean(dim=1).flatten(1)  # [B, HW]
    m = m_geo.detach().flatten(1)
    mean, std = m.mean(dim=1, keepdim=True), m.std(dim=1, unbiased=False, keepdim=True)
    m_p = (m > mean + 0.5 * std).to(a_sem.dtype)
    m_n = (m < mean - 0.5 * std).to(a_sem.dtype)
    n_p, n_n = m_p.sum(dim=1), m_n.sum(dim=1)
    valid = (n_p > 0) & (n_n > 0)
    v_p = (a_sem * m_p).sum(dim=1) / n_p.clamp_min(1)
    v_n = (a_sem * m_n).sum(dim=1) / n_n.clamp_min(1)
    return v_p, v_n, valid


def sgc_loss(f_tilde_a: torch.Tensor, m_geo: torch.Tensor, margin: float = 0.5) -> torch.Tensor:
    """L_SGC = mean over valid images of [v_N − v_P + ξ]₊ (paper Eq. 14)."""
    v_p, v_n, valid = sgc_activations(f_tilde_a, m_geo)
    hinge = torch.relu(v_n - v_p + margin)
    if not bool(valid.any()):
        return hinge.sum() * 0.0
    return hinge[valid].mean()
