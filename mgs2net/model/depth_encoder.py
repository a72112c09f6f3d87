"""Depth embedding F_d: encodes the normalised depth map into C×H×W at the patch grid.

The paper leaves the design open. Our choice (small on purpose): three 3×3 stride-2
convolutions (1→16→32→64 channels, BatchNorm-free, GELU) bring the depth map to about
1/8 of the image resolution, a bilinear resize aligns it with the backbone patch grid
(patch 14 is not a power of two), and a 1×1 convolution lifts 64 → C channels.
About 23 k + 65·C parameters (≈ 73 k for C = 768).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F


class DepthEncoder(nn.Module):
    """Normalised depth ``[B, 1, H_img, W_img]`` → depth embedding ``F_d [B, C, H, W]``."""

    def __init__(self, out_channels: int, widths: tuple[int, int, int] = (16, 32, 64)) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        c_in = 1
        for width in widths:
            layers += [nn.Conv2d(c_in, width, 3, stride=2, padding=1), nn.GELU()]
            c_in = width
        self.stem = nn.Sequential(*layers)
        self.lift = nn.Conv2d(c_in, out_channels, 1)

    def forward(self, depth_norm: torch.Tensor, grid_hw: tuple[int, int]) -> torch.Tensor:
        x = self.stem(depth_norm)
        x = F.interpolate(x, size=grid_hw, mode="bilinear", align_corners=False)
        return self.lift(x)
