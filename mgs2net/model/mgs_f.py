"""Macro-Geometric Structure Filtering (MGS-F), paper Eq. 4–8.

Input: the depth map D bilinearly aligned to the patch grid ``[B, 1, H, W]`` and F_A.

Choices where the paper is silent (documented here and in the project report):

* **Depth scale for the gradients.** D is the per-image *relative* depth
  ``D / median(D)`` (scale-free, so metric and monocular depth behave alike), and the
  Sobel responses are divided by ``8·r`` and multiplied by the grid size so that
  G_x, G_y are derivatives of relative depth with respect to the *normalised* image
  coordinates ``u = x/W, v = y/H`` ∈ [0, 1]. A nadir view of flat ground gives G = 0 and
  N = (0, 0, 1); a facade seen from above gives |G| ≫ 1 and a near-horizontal N.
* **Dilation** r = 2 (on the 16×16 … 24×24 patch grid, r = 2 spans 5 patches).
  Borders use replicate padding so that a flat plane has no spurious border gradient.
* **Adaptive edge threshold** ``τ_grad = mean(G_mag) + 2·std(G_mag)`` per image, with a
  floor ``τ_min = 0.05`` so that a perfectly flat map has no edges. Depth discontinuities
  are a small fraction of the pixels with much larger gradients, so they exceed it,
  while smooth slopes (oblique ground, seen facades) stay below.
* **K-means** with cosine similarity, K = 3 clusters, 10 iterations, deterministic
  initialisation (first centre: the up vector (0, 0, 1); further centres: the non-edge
  normal least similar to the centres chosen so far). Run without gradient (D is an
  input; n_dom and M_dom are constants of the sample). n_dom is the re-normalised mean of
  the largest cluster.
* **Initial values**: s = 5, β = −2.5 (σ(s·C + β) = 0.92 at C = 1, 0.5 at C = 0.5,
  i.e. 60° from the dominant normal), μ = 0.5 (paper), λ = 1.0.
* Pixels that are neither edges nor in the dominant cluster get M_geo = 0, exactly as in
  Eq. 7 (the ⊙ M_dom term).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

_SOBEL_X = torch.tensor([[-1.0, 0.0, 1.0], [-2.0, 0.0, 2.0], [-1.0, 0.0, 1.0]])


def relative_depth(depth: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """Per-image ``D / median(D)`` of a positive depth map ``[B, 1, H, W]``."""
    median = depth.flatten(1).median(dim=1).values.clamp_min(eps)
    return depth / median.view(-1, 1, 1, 1)


def dilated_sobel(depth: torch.Tensor, dilation: int) -> tuple[torch.Tensor, torch.Tensor]:
    """G_x, G_y ``[B, 1, H, W]``: derivatives per normalised image coordinate (see module doc)."""
    h, w = depth.shape[-2:]
    kx = (_SOBEL_X / (8.0 * dilation)).to(depth).view(1, 1, 3, 3)
    ky = kx.transpose(-1, -2)
    padded = F.pad(depth, (dilation,) * 4, mode="replicate")
    g_x = F.conv2d(padded, kx, dilation=dilation) * w
    g_y = F.conv2d(padded, ky, dilation=dilation) * h
    return g_x, g_y


def edge_mask(g_mag: torch.Tensor, k_std: float = 2.0, tau_min: float = 0.05) -> torch.Tensor:
    """M_edge = [G_mag > τ_grad] with τ_grad = max(mean + k·std, τ_min) per image (float 0/1)."""
    flat = g_mag.flatten(1)
    tau = (flat.mean(dim=1) + k_std * flat.std(dim=1, unbiased=False)).clamp_min(tau_min)
    return (g_mag > tau.view(-1, 1, 1, 1)).to(g_mag.dtype)


def surface_normals(g_x: torch.Tensor, g_y: torch.Tensor) -> torch.Tensor:
    """N = normalize([−G_x, −G_y, 1]) ``[B, 3, H, W]``."""
    return F.normalize(torch.cat([-g_x, -g_y, torch.ones_like(g_x)], dim=1), dim=1)


@torch.no_grad()
def dominant_normal(
    normals: torch.Tensor, valid: torch.Tensor, k: int = 3, iterations: int = 10
) -> tuple[torch.Tensor, torch.Tensor]:
    """Cosine K-means on the valid (non-edge) normals of each image.

    Args:
        normals: ``[B, 3, H, W]`` unit normals.
        valid: ``[B, 1, H, W]`` 1 where a pixel takes part (non-edge).
    Returns:
        ``(n_dom [B, 3], M_dom [B, 1, H, W])`` — centroid of the largest cluster and its
        footprint (valid pixels assigned to it).
    """
    b, _, h, w = normals.shape
    x = normals.flatten(2).transpose(1, 2)  # [B, P, 3]
    m = valid.flatten(1) > 0.5  # [B, P]
    centres = torch.zeros(b, k, 3, dtype=x.dtype, device=x.device)
    centres[:, 0, 2] = 1.0
    for j in range(1, k):
        sim = torch.einsum("bpc,bkc->bpk", x, centres[:, :j]).max(dim=2).values
        sim = sim.masked_fill(~m, float("inf"))
        far = sim.argmin(dim=1)
        centres[:, j] = x[torch.arange(b), far]
    for _ in range(iterations):
        assign = torch.einsum("bpc,bkc->bpk", x, centres).argmax(dim=2)  # [B, P]
        one_hot = F.one_hot(assign, k).to(x.dtype) * m.unsqueeze(2).to(x.dtype)
        sums = torch.einsum("bpk,bpc->bkc", one_hot, x)
        has_members = one_hot.sum(dim=1) > 0  # [B, K]
        centres = torch.where(has_members.unsqueeze(2), F.normalize(sums, dim=2), centres)
    assign = torch.einsum("bpc,bkc->bpk", x, centres).argmax(dim=2)
    counts = (F.one_hot(assign, k) * m.unsqueeze(2)).sum(dim=1)  # [B, K]
    dom = counts.argmax(dim=1)
    n_dom = centres[torch.arange(b), dom]
    m_dom = ((assign == dom.unsqueeze(1)) & m).to(x.dtype).view(b, 1, h, w)
    return n_dom, m_dom


class MGSF(nn.Module):
    """Geometric mask M_geo from depth and the modulated feature F̃_A = F_A + λ·M_geo."""

    def __init__(
        self,
        dilation: int = 2,
        clusters: int = 3,
        kmeans_iterations: int = 10,
        edge_k_std: float = 2.0,
        edge_tau_min: float = 0.05,
        s_init: float = 5.0,
        beta_init: float = -2.5,
        mu_init: float = 0.5,
        lambda_init: float = 1.0,
    ) -> None:
        super().__init__()
        self.dilation = dilation
        self.clusters = clusters
        self.kmeans_iterations = kmeans_iterations
        self.edge_k_std = edge_k_std
        self.edge_tau_min = edge_tau_min
        self.s = nn.Parameter(torch.tensor(float(s_init)))
        self.beta = nn.Parameter(torch.tensor(float(beta_init)))
        self.mu = nn.Parameter(torch.tensor(float(mu_init)))
        self.lam = nn.Parameter(torch.tensor(float(lambda_init)))

    def geometry(self, depth_grid: torch.Tensor) -> dict[str, torch.Tensor]:
        """All intermediate maps for a depth map aligned to the patch grid ``[B, 1, H, W]``."""
        d_rel = relative_depth(depth_grid)
        g_x, g_y = dilated_sobel(d_rel, self.dilation)
        g_mag = torch.sqrt(g_x**2 + g_y**2)
        m_edge = edge_mask(g_mag, self.edge_k_std, self.edge_tau_min)
        normals = surface_normals(g_x, g_y)
        n_dom, m_dom = dominant_normal(normals, 1.0 - m_edge, self.clusters, self.kmeans_iterations)
        c_geo = torch.einsum("bc,bchw->bhw", n_dom, normals).unsqueeze(1)
        gate = torch.sigmoid(self.s * c_geo + self.beta)
        m_geo = (1.0 - m_edge) * gate * m_dom + self.mu * m_edge
        return dict(g_mag=g_mag, m_edge=m_edge, normals=normals, n_dom=n_dom, m_dom=m_dom, c_geo=c_geo, m_geo=m_geo)

    def forward(self, f_a: torch.Tensor, depth_grid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Return ``(F̃_A, M_geo)``."""
        m_geo = self.geometry(depth_grid)["m_geo"]
        return f_a + self.lam * m_geo, m_geo
