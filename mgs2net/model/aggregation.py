"""Depth-conditioned aggregation (paper Eq. 9–10) before SALAD.

F̂_A = F̃_A ⊙ (1 + φ_spa(F_d)); F_agg = F̂_A + γ·φ_pos([D; P_grid]).

Choices: φ_spa = 1×1 conv C→C/8, ReLU, 1×1 conv →1, then tanh (so the gate 1 + φ_spa
stays in (0, 2)); its last layer starts at zero (identity gate at init).
φ_pos = 1×1 conv 3→64, GELU, 1×1 conv 64→C. P_grid = (x, y) in [−1, 1]; D = the
normalised depth (same normalisation as the depth-encoder input) at the patch grid.
γ starts at 0.1.
"""

from __future__ import annotations

import torch
from torch import nn


def coordinate_grid(b: int, h: int, w: int, like: torch.Tensor) -> torch.Tensor:
    """P_grid ``[B, 2, H, W]``: x then y, pixel centres in [−1, 1]."""
    ys = (torch.arange(h, dtype=like.dtype, device=like.device) + 0.5) / h * 2 - 1
    xs = (torch.arange(w, dtype=like.dtype, device=like.device) + 0.5) / w * 2 - 1
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([gx, gy]).unsqueeze(0).expand(b, -1, -1, -1)


class DepthConditionedAggregation(nn.Module):
    def __init__(self, channels: int, pos_width: int = 64, gamma_init: float = 0.1) -> None:
        super().__init__()
        bottleneck = max(channels // 8, 4)
        self.phi_spa = nn.Sequential(nn.Conv2d(channels, bottleneck, 1), nn.ReLU(), nn.Conv2d(bottleneck, 1, 1))
        nn.init.zeros_(self.phi_spa[2].weight)
        nn.init.zeros_(self.phi_spa[2].bias)
        self.phi_pos = nn.Sequential(nn.Conv2d(3, pos_width, 1), nn.GELU(), nn.Conv2d(pos_width, channels, 1))
        self.gamma = nn.Parameter(torch.tensor(float(gamma_init)))

    def forward(self, f_tilde_a: torch.Tensor, f_d: torch.Tensor, depth_norm_grid: torch.Tensor) -> torch.Tensor:
        b, _, h, w = f_tilde_a.shape
        f_hat = f_tilde_a * (1.0 + torch.tanh(self.phi_spa(f_d)))
        pos_in = torch.cat([depth_norm_grid, coordinate_grid(b, h, w, f_tilde_a)], dim=1)
        return f_hat + self.gamma * self.phi_pos(pos_in)
