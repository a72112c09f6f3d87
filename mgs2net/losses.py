"""Training losses: Multi-Similarity (with its miner) and the Structure-Guided Contrastive loss.

``L_total = L_MS + λ_geo · L_SGC`` (paper Eq. 15; λ_geo = 1.0, ξ = 0.5).

The Multi-Similarity loss and miner are written out here (vectorised, on the cosine
similarity of unit descriptors) with the settings MixVPR and SALAD use from
pytorch-metric-learning (α = 1, β = 50, base = 0, miner ε = 0.1); the tests check them
against the library on the same batch.

SGC per-image thresholds (the paper says only "dynamically computed"): over the
M_geo values of one image, ``τ_high = mean + 0.5·std`` and ``τ_low = mean − 0.5·std``.
An image whose M_P or M_N is empty (e.g. a flat scene where M_geo is constant) has no
structural contrast and is left out; L_SGC is the mean over the remaining images
(0 when none remain).
"""

from __future__ import annotations

import torch
from torch.nn import functional as F


def multi_similarity_mine(
    sim: torch.Tensor, labels: torch.Tensor, epsilon: float = 0.1
) -> tuple[torch.Tensor, torch.Tensor]:
    """MS miner masks ``(hard_pos, hard_neg)`` ``[N, N]`` for a similarity matrix.

    A positive (a, p) is kept if ``S_ap − ε < max_n S_an``; a negative (a, n) if
    ``S_an + ε > min_p S_ap`` (self-pairs excluded).
    """
    same = labels.unsqueeze(0) == labels.unsqueeze(1)
    eye = torch.eye(len(labels), dtype=torch.bool, device=sim.device)
    pos = same & ~eye
    neg = ~same
    max_neg = sim.masked_fill(~neg, float("-inf")).max(dim=1, keepdim=True).values
    min_pos = sim.masked_fill(~pos, float("inf")).min(dim=1, keepdim=True).values
    return pos & (sim - epsilon < max_neg), neg & (sim + epsilon > min_pos)


def _log1p_sum_exp(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Row-wise ``log(1 + Σ_mask exp(x))`` (0 for rows with an empty mask)."""
    x = x.masked_fill(~mask, float("-inf"))
    zeros = torch.zeros(x.shape[0], 1, dtype=x.dtype, device=x.device)
    return torch.logsumexp(torch.cat([zeros, x], dim=1), dim=1)


def multi_similarity_loss(
    descriptors: torch.Tensor,
    labels: torch.Tensor,
    alpha: float = 1.0,
    beta: float = 50.0,
    base: float = 0.0,
    epsilon: float = 0.1,
) -> torch.Tensor:
    """Mean over anchors of ``1/α·log(1+Σ_P e^{−α(S−base)}) + 1/β·log(1+Σ_N e^{β(S−base)})``
    on the mined pairs. Like the library's ``DotProductSimilarity`` (normalize_embeddings
    defaults to True) the descriptors are L2-normalised first — a no-op on values for unit
    descriptors, and it gives the library's gradient exactly."""
    descriptors = F.normalize(descriptors, dim=1)
    sim = descriptors @ descriptors.T
    hard_pos, hard_neg = multi_similarity_mine(sim.detach(), labels, epsilon)
    pos_loss = _log1p_sum_exp(-alpha * (sim - base), hard_pos) / alpha
    neg_loss = _log1p_sum_exp(beta * (sim - base), hard_neg) / beta
    return (pos_loss + neg_loss).mean()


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
