"""(MGS)²-Net: backbone → depth embedding → MGS-A → MGS-F → depth-conditioned
aggregation → SALAD → L2-normalised descriptor, with the ablation switches of Table 4.

Baseline II ("depth features concatenated", design not given): [F_r; F_d] → 1×1 conv
2C→C → SALAD. Ours I (``mgs_a``): F_A → SALAD. Ours II (``mgs_f``) and Ours III
(``full``): F_A → MGS-F → depth-conditioned aggregation → SALAD; ``full`` differs only
in the training loss (SGC). The class token goes to SALAD's token branch unchanged.

Depth input: a positive depth map ``[B, 1, h, w]`` of any size (metric or relative);
it is bilinearly aligned to the patch grid. The depth encoder and φ_pos see the
affine-normalised depth (see :func:`normalise_depth`; with ``ModelConfig.depth_detrend`` its
robust plane removed first), MGS-F the aligned depth itself.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn
from torch.nn import functional as F
from torch.utils.checkpoint import checkpoint

from mgs2net.model.aggregation import DepthConditionedAggregation
from mgs2net.model.backbone import ViTBackbone
from mgs2net.model.depth_encoder import DepthEncoder
from mgs2net.model.mgs_a import MGSA
from mgs2net.model.mgs_f import MGSF
from mgs2net.model.presets import ModelConfig
from mgs2net.model.salad import SALAD

log = logging.getLogger(__name__)


class CheckpointError(ValueError):
    """A checkpoint that does not fit the requested model."""


def remove_depth_plane(depth: torch.Tensor, iterations: int = 3, k_mad: float = 3.0, fit_side: int = 32) -> torch.Tensor:
    """``D`` minus its robust least-squares plane ``c0 + c1·x + c2·y`` per image.

    In a north-up ground view (a rectified query) the depth along an oblique camera's
    optical axis over flat ground is linear in the ground coordinates, i.e. a plane in
    the image; relief (buildings, trees) adds ``−cos(pitch)·h`` on top of it. A nadir
    tile's depth ``H_ref − DSM`` is a constant plane plus ``−h``. Removing the plane
    therefore gives both views the same relief map up to scale and shift (which
    :func:`normalise_depth` removes). The fit is refitted ``iterations`` times on the
    pixels whose residual is below ``k_mad`` median absolute residuals, so relief and
    the no-surface border of a warped view do not tilt it. It runs on the map
    area-averaged to at most ``fit_side`` pixels a side (in float64), and the plane is
    subtracted at full resolution.
    """
    b, _, h, w = depth.shape
    dtype = torch.float64  # normal equations of 10³ pixels of ~10² m: float32 loses ~1e-3 m

    def coordinates(rows: int, cols: int) -> torch.Tensor:
        # pixel centres in [-1, 1]; identical for the full map and its area average
        ys = (torch.arange(rows, dtype=dtype, device=depth.device) + 0.5) / rows * 2.0 - 1.0
        xs = (torch.arange(cols, dtype=dtype, device=depth.device) + 0.5) / cols * 2.0 - 1.0
        yy, xx = torch.meshgrid(ys, xs, indexing="ij")
        return torch.stack([torch.ones_like(xx), xx, yy], dim=-1).view(1, rows * cols, 3)

    small = depth.to(dtype)
    if h > fit_side or w > fit_side:
        small = F.adaptive_avg_pool2d(small, (min(h, fit_side), min(w, fit_side)))
    basis = coordinates(*small.shape[-2:]).expand(b, -1, -1)
    z = small.flatten(1).unsqueeze(-1)  # [B, hw, 1]
    weight = torch.ones_like(z)
    ridge = 1e-9 * torch.eye(3, dtype=dtype, device=depth.device)
    floor = 1e-4 * z.abs().mean(dim=1, keepdim=True) + 1e-12  # float noise of an exact plane
    for _ in range(iterations):
        weighted = basis * weight
        coef = torch.linalg.solve(weighted.transpose(1, 2) @ basis + ridge, weighted.transpose(1, 2) @ z)
        residual = (z - basis @ coef).abs()
        mad = residual.median(dim=1, keepdim=True).values
        weight = (residual <= torch.maximum(k_mad * mad, floor)).to(dtype)
    plane = (coordinates(h, w) @ coef).view(b, 1, h, w)
    return (depth.to(dtype) - plane).to(depth.dtype)


def normalise_depth(depth: torch.Tensor, eps: float = 1e-6, detrend: bool = False) -> torch.Tensor:
    """Affine-invariant depth: ``(D − median) / mean|D − median|`` per image.

    Removes the unknown scale and shift of monocular (relative) depth, so metric and
    relative depth of the same scene give the same encoder input. ``detrend``: remove
    the depth's robust plane first (:func:`remove_depth_plane`), so an oblique view's
    depth ramp does not swamp the relief the nadir tile shows.
    """
    if detrend:
        depth = remove_depth_plane(depth)
    flat = depth.flatten(1)
    median = flat.median(dim=1).values.view(-1, 1)
    spread = (flat - median).abs().mean(dim=1, keepdim=True).clamp_min(eps)
    return ((flat - median) / spread).view_as(depth)


@dataclass
class NetOutput:
    descriptor: torch.Tensor  # [B, D] unit norm
    f_tilde_a: torch.Tensor | None  # [B, C, H, W] (MGS-F variants) for the SGC loss
    m_geo: torch.Tensor | None  # [B, 1, H, W]
    scale_weights: torch.Tensor | None  # [B, 3, H, W] (MGS-A variants)


class MGS2Net(nn.Module):
    def __init__(self, config: ModelConfig, pretrained_file: str | None = None, *,
                 weights_from_checkpoint: bool = False) -> None:
        super().__init__()
        self.config = config
        self.backbone = ViTBackbone(
            config.backbone, config.img_size_train, config.trainable_blocks, pretrained_file, config.arch_overrides,
            weights_from_checkpoint=weights_from_checkpoint,
        )
        if self.backbone.patch_size != config.patch_size:
            raise ValueError(
                f"preset {config.preset}: patch_size={config.patch_size} but backbone {config.backbone} "
                f"has patch {self.backbone.patch_size}"
            )
        c = self.backbone.embed_dim
        v = config.variant
        self.depth_encoder = DepthEncoder(c, config.depth_widths) if config.uses_depth else None
        self.concat_fusion = nn.Conv2d(2 * c, c, 1) if v == "baseline_ii" else None
        self.mgs_a = MGSA(c) if v in ("mgs_a", "mgs_f", "full") else None
        self.mgs_f = MGSF(dilation=config.mgsf_dilation, clusters=config.mgsf_clusters) if v in ("mgs_f", "full") else None
        self.aggregation = DepthConditionedAggregation(c) if self.mgs_f is not None else None
        self.salad = SALAD(
            c, config.salad_clusters, config.salad_cluster_dim, config.salad_token_dim,
            config.salad_hidden, config.salad_dropout, config.sinkhorn_iterations,
        )

    def set_grad_checkpointing(self, enabled: bool = True) -> None:
        """Activation checkpointing in training (``TrainConfig.grad_checkpointing``): each
        trainable backbone block and the head after the backbone (depth encoder … SALAD)
        keep only their inputs and are recomputed in backward. Same values and gradients."""
        self.backbone.set_grad_checkpointing(enabled)

    def parameter_groups(self) -> dict[str, list[nn.Parameter]]:
        """Trainable parameters by learning-rate group: backbone / depth / aggregator."""
        depth_modules = [self.depth_encoder, self.concat_fusion, self.mgs_a, self.mgs_f]
        groups = {
            "backbone": list(self.backbone.parameters()),
            "depth": [p for m in depth_modules if m is not None for p in m.parameters()],
            "aggregator": [p for m in (self.aggregation, self.salad) if m is not None for p in m.parameters()],
        }
        return {k: [p for p in ps if p.requires_grad] for k, ps in groups.items()}

    def forward(self, image: torch.Tensor, depth: torch.Tensor | None = None) -> NetOutput:
        f_r, cls_token = self.backbone(image)
        if self.depth_encoder is None:
            head_input = (f_r, cls_token)
        else:
            if depth is None:
                raise ValueError(f"variant {self.config.variant!r} needs a depth map, got None")
            if depth.ndim != 4 or depth.shape[1] != 1 or depth.shape[0] != image.shape[0]:
                raise ValueError(f"depth must be [B={image.shape[0]}, 1, h, w], got {tuple(depth.shape)}")
            head_input = (f_r, cls_token, depth)
        if self.backbone.grad_checkpointing and torch.is_grad_enabled():
            # recomputed in backward; SALAD's dropout replays the same mask (RNG state kept)
            return NetOutput(*checkpoint(self._head, *head_input, use_reentrant=False))
        return NetOutput(*self._head(*head_input))

    def _head(self, f_r: torch.Tensor, cls_token: torch.Tensor, depth: torch.Tensor | None = None) -> tuple:
        """Everything after the backbone: ``(descriptor, F̃_A, M_geo, MGS-A weights)``."""
        if self.depth_encoder is None:
            return self.salad(f_r, cls_token), None, None, None
        grid = tuple(f_r.shape[-2:])
        depth_norm = normalise_depth(depth, detrend=self.config.depth_detrend)
        f_d = self.depth_encoder(depth_norm, grid)
        if self.concat_fusion is not None:
            return self.salad(self.concat_fusion(torch.cat([f_r, f_d], 1)), cls_token), None, None, None
        f_a, weights = self.mgs_a(f_r, f_d)
        if self.mgs_f is None:
            return self.salad(f_a, cls_token), None, None, weights
        depth_grid = F.interpolate(depth, size=grid, mode="bilinear", align_corners=False)
        f_tilde_a, m_geo = self.mgs_f(f_a, depth_grid)
        depth_norm_grid = F.interpolate(depth_norm, size=grid, mode="bilinear", align_corners=False)
        f_agg = self.aggregation(f_tilde_a, f_d, depth_norm_grid)
        return self.salad(f_agg, cls_token), f_tilde_a, m_geo, weights

    @torch.no_grad()
    def describe(self, image: torch.Tensor, depth: torch.Tensor | None = None) -> torch.Tensor:
        """Descriptors ``[B, D]`` (unit norm) in eval mode."""
        was_training = self.training
        self.eval()
        try:
            return self.forward(image, depth).descriptor
        finally:
            self.train(was_training)


def count_parameters(model: nn.Module) -> tuple[int, int]:
    """``(total, trainable)`` parameter counts."""
    total = sum(p.numel() for p in model.parameters())
    trainable = sum(p.numel() for p in model.parameters() if p.requires_grad)
    return total, trainable


def save_checkpoint(path: str | Path, model: MGS2Net, extra: dict | None = None) -> None:
    """Write configuration + weights (+ optional training state) with ``torch.save``."""
    payload = {"format": "mgs2net-checkpoint-v1", "model_config": model.config.model_dump(mode="json"),
               "state_dict": model.state_dict()}
    payload.update(extra or {})
    torch.save(payload, Path(path))


def read_checkpoint(path: str | Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    payload = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(payload, dict) or payload.get("format") != "mgs2net-checkpoint-v1":
        raise CheckpointError(f"{path} is not an mgs2net checkpoint (missing format 'mgs2net-checkpoint-v1')")
    return payload


def load_model(path: str | Path, expected_preset: str | None = None, expected_variant: str | None = None) -> MGS2Net:
    """Rebuild a model from a checkpoint; a checkpoint of another preset/variant is an error."""
    payload = read_checkpoint(path)
    config = ModelConfig.model_validate(payload["model_config"])
    if expected_preset is not None and config.preset != expected_preset:
        raise CheckpointError(f"checkpoint {path} is of preset {config.preset!r}, expected {expected_preset!r}")
    if expected_variant is not None and config.variant != expected_variant:
        raise CheckpointError(f"checkpoint {path} is of variant {config.variant!r}, expected {expected_variant!r}")
    model = MGS2Net(config, weights_from_checkpoint=True)
    load_weights(model, payload, str(path))
    return model


def load_weights(model: MGS2Net, payload: dict, source: str) -> None:
    """Load a checkpoint payload into ``model``, checking that the configurations agree."""
    config = ModelConfig.model_validate(payload["model_config"])
    if config != model.config:
        diff = {k: (v, getattr(model.config, k)) for k, v in config if getattr(model.config, k) != v}
        raise CheckpointError(f"checkpoint {source} was written for another configuration: {diff} (checkpoint, model)")
    model.load_state_dict(payload["state_dict"])
