"""Micro-Geometric Scale Adaptation (MGS-A), paper Eq. 1–3.

F_1 = F_r, F_2 = φ_2(F_r), F_3 = φ_3(F_r) with φ_2, φ_3 depth-wise 3×3 convolutions of
dilation 2 and 4; Z = ψ(F_d) ∈ R^{3×H×W}; W_k = softmax_k(Z); F_A = F_r + Σ_k W_k ⊙ F_k.

ψ (not specified in the paper): 1×1 conv C→64, GELU, 3×3 conv 64→3.
"""

from __future__ import annotations

import torch
from torch import nn


class MGSA(nn.Module):
    def __init__(self, channels: int, head_width: int = 64) -> None:
        super().__init__()
        self.phi2 = nn.Conv2d(channels, channels, 3, padding=2, dilation=2, groups=channels)
        self.phi3 = nn.Conv2d(channels, channels, 3, padding=4, dilation=4, groups=channels)
        self.psi = nn.Sequential(
            nn.Conv2d(channels, head_width, 1), nn.GELU(), nn.Conv2d(head_width, 3, 3, padding=1)
        )

    def scale_weights(self, f_d: torch.Tensor) -> torch.Tensor:
        """Per-pixel branch weights W ``[B, 3, H, W]`` (softmax over the 3 branches)."""
        return torch.softmax(self.psi(f_d), dim=1)

    def forward(self, f_r: torch.Tensor, f_d: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Return ``(F_A, W)``."""
        w = self.scale_weights(f_d)
        fused = w[:, 0:1] * f_r + w[:, 1:2] * self.phi2(f_r) + w[:, 2:3] * self.phi3(f_r)
        return f_r + fused, w
