"""SALAD aggregation (Izquierdo & Civera, CVPR 2024), as in the authors' implementation.

Features: 1×1 conv C→h, dropout, ReLU, 1×1 conv h→ℓ; scores: same with m outputs;
token: Linear C→h, ReLU, Linear h→g. A learnable dustbin score (init 1.0) is appended
as row m+1 of the score matrix; an entropy-regularised optimal-transport plan is solved
in the log domain with the marginals of SALAD (every row and column 1/(m+N), the dustbin
row (N−m)/(m+N), hence N > m patches), rescaled by (m+N), exponentiated, dustbin row
dropped. V[:, k] = Σ_i P[k, i]·f[:, i]; each cluster vector is L2-normalised, the
ℓ×m matrix is flattened (ℓ-major, as in the original code) and concatenated AFTER the
L2-normalised token, and the whole vector is L2-normalised: g + m·ℓ dims (8448 for
m = 64, ℓ = 128, g = 256).
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F


def log_sinkhorn(
    log_a: torch.Tensor, log_b: torch.Tensor, scores: torch.Tensor, iterations: int
) -> torch.Tensor:
    """Log-domain Sinkhorn: returns log P with row marginals ≈ a and column marginals = b.

    Args:
        log_a: ``[B, M]`` log row marginals.  log_b: ``[B, N]`` log column marginals.
        scores: ``[B, M, N]`` (regularisation 1).
    """
    u = torch.zeros_like(log_a)
    v = torch.zeros_like(log_b)
    for _ in range(iterations):
        u = log_a - torch.logsumexp(scores + v.unsqueeze(1), dim=2)
        v = log_b - torch.logsumexp(scores + u.unsqueeze(2), dim=1)
    return scores + u.unsqueeze(2) + v.unsqueeze(1)


def salad_marginals(m: int, n: int, batch: int, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """SALAD's log marginals for m clusters + dustbin and n patches (requires n > m)."""
    if n <= m:
        raise ValueError(f"SALAD needs more patches than clusters: {n} patches, {m} clusters")
    norm = -math.log(n + m)
    log_a = torch.full((batch, m + 1), norm, dtype=like.dtype, device=like.device)
    log_a[:, -1] = norm + math.log(n - m)
    log_b = torch.full((batch, n), norm, dtype=like.dtype, device=like.device)
    return log_a, log_b


def matching_plan(scores: torch.Tensor, dustbin: torch.Tensor, iterations: int) -> torch.Tensor:
    """Assignment ``[B, m, N]`` of N patches to m clusters (dustbin dropped), SALAD scaling."""
    b, m, n = scores.shape
    aug = torch.cat([scores, dustbin.expand(b, 1, n).to(scores)], dim=1)
    log_a, log_b = salad_marginals(m, n, b, scores)
    log_p = log_sinkhorn(log_a, log_b, aug, iterations) + math.log(n + m)
    return torch.exp(log_p)[:, :m]


class SALAD(nn.Module):
    def __init__(
        self,
        in_channels: int,
        num_clusters: int = 64,
        cluster_dim: int = 128,
        token_dim: int = 256,
        hidden: int = 512,
        dropout: float = 0.3,
        sinkhorn_iterations: int = 3,
    ) -> None:
        super().__init__()
        self.num_clusters = num_clusters
        self.cluster_dim = cluster_dim
        self.token_dim = token_dim
        self.sinkhorn_iterations = sinkhorn_iterations
        self.token_features = nn.Sequential(nn.Linear(in_channels, hidden), nn.ReLU(), nn.Linear(hidden, token_dim))
        self.cluster_features = nn.Sequential(
            nn.Conv2d(in_channels, hidden, 1), nn.Dropout(dropout), nn.ReLU(), nn.Conv2d(hidden, cluster_dim, 1)
        )
        self.score = nn.Sequential(
            nn.Conv2d(in_channels, hidden, 1), nn.Dropout(dropout), nn.ReLU(), nn.Conv2d(hidden, num_clusters, 1)
        )
        self.dust_bin = nn.Parameter(torch.tensor(1.0))

    @property
    def out_dim(self) -> int:
        return self.token_dim + self.num_clusters * self.cluster_dim

    def forward(self, feature_map: torch.Tensor, cls_token: torch.Tensor) -> torch.Tensor:
        f = self.cluster_features(feature_map).flatten(2)  # [B, ℓ, N]
        p = self.score(feature_map).flatten(2)  # [B, m, N]
        t = self.token_features(cls_token)
        plan = matching_plan(p, self.dust_bin, self.sinkhorn_iterations)  # [B, m, N]
        v = torch.einsum("bln,bmn->blm", f, plan)  # [B, ℓ, m]
        v = F.normalize(v, dim=1).flatten(1)
        return F.normalize(torch.cat([F.normalize(t, dim=-1), v], dim=-1), dim=-1)
