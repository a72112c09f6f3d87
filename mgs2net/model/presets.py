"""Typed configurations and the named presets ``paper``, ``cpu`` and ``tiny``.

``paper`` follows the paper's implementation details (DINOv2-B/14, 224 px training,
336 px testing, batch 128, AdamW wd 9.5e-9, linear schedule, learning rates 2e-5 /
5e-5 / 1e-4, λ_geo = 1, ξ = 0.5) and SALAD's (64 × 128 + 256 = 8448 dims, last 4
blocks trained). ``cpu`` keeps the architecture with a small ViT (embed 192, 4 blocks,
patch 16, 128 px → 64 patches) and SALAD scaled to the patch count (16 clusters × 32 +
64 = 576 dims). ``tiny`` is for tests only.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

Variant = Literal["baseline_i", "baseline_ii", "mgs_a", "mgs_f", "full"]
VARIANTS: tuple[str, ...] = ("baseline_i", "baseline_ii", "mgs_a", "mgs_f", "full")
"""Ablation rows of the paper's Table 4: Baseline I (no depth), Baseline II (depth
features concatenated), Ours I (+MGS-A), Ours II (+MGS-F and depth-conditioned
aggregation), Ours III (full: + SGC loss)."""


class ModelConfig(BaseModel):
    """Architecture. Sizes in pixels; the image side must be a multiple of the patch."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    preset: str
    variant: Variant = "full"
    backbone: str
    arch_overrides: dict[str, int] = Field(default_factory=dict)
    patch_size: int = Field(gt=0)
    img_size_train: int = Field(gt=0)
    img_size_test: int = Field(gt=0)
    trainable_blocks: int = 4
    salad_clusters: int = Field(64, gt=0)
    salad_cluster_dim: int = Field(128, gt=0)
    salad_token_dim: int = Field(256, gt=0)
    salad_hidden: int = Field(512, gt=0)
    salad_dropout: float = Field(0.3, ge=0.0, lt=1.0)
    sinkhorn_iterations: int = Field(3, gt=0)
    depth_widths: tuple[int, int, int] = (16, 32, 64)
    mgsf_dilation: int = Field(2, gt=0)
    mgsf_clusters: int = Field(3, gt=1)
    depth_detrend: bool = False
    """Remove each depth map's robust plane before the depth encoder / φ_pos
    (:func:`mgs2net.model.net.remove_depth_plane`): the rectified drone view's depth is
    along an oblique optical axis (a ramp), the tile's is ``H_ref − DSM`` (flat); without
    it the ramp dominates the normalised query depth. MGS-F keeps the raw depth. Off in
    every preset (the shipped model was trained without it; a 4000-step run with it,
    ``cvgl train --depth-detrend``, did not beat it on the held-out world: docs/results/cvgl.md)."""

    @model_validator(mode="after")
    def _check_sizes(self) -> "ModelConfig":
        for name in ("img_size_train", "img_size_test"):
            side = getattr(self, name)
            if side % self.patch_size:
                raise ValueError(f"{name}={side} is not a multiple of patch_size={self.patch_size}")
            patches = (side // self.patch_size) ** 2
            if patches <= self.salad_clusters:
                raise ValueError(
                    f"{name}={side} gives {patches} patches, SALAD needs more than salad_clusters={self.salad_clusters}"
                )
        return self

    @property
    def uses_depth(self) -> bool:
        return self.variant != "baseline_i"

    @property
    def descriptor_dim(self) -> int:
        return self.salad_token_dim + self.salad_clusters * self.salad_cluster_dim


class TrainConfig(BaseModel):
    """Optimisation. ``batch_size`` counts classes (locations) per batch; each brings one
    satellite tile and ``drones_per_class`` drone views (the paper's "batch 128" read as
    128 locations)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    batch_size: int = Field(128, gt=1)
    drones_per_class: int = Field(1, gt=0)
    epochs: int = Field(1, gt=0)
    lr_backbone: float = Field(2e-5, gt=0)
    lr_depth: float = Field(5e-5, gt=0)
    lr_aggregator: float = Field(1e-4, gt=0)
    weight_decay: float = Field(9.5e-9, ge=0)
    lambda_geo: float = Field(1.0, ge=0)
    sgc_margin: float = 0.5
    ms_alpha: float = 1.0
    ms_beta: float = 50.0
    ms_base: float = 0.0
    miner_epsilon: float = 0.1
    seed: int = 0
    rotate_satellite: bool = False
    """Augmentation (not in the paper, off in its preset): rotate each training satellite
    tile (image + depth) by a random multiple of 90°, for drone views of any heading."""
    grad_checkpointing: bool = False
    """Memory/time trade-off, same values and gradients: recompute the trainable backbone
    blocks' activations in backward instead of storing them (see ``ViTBackbone``). On in
    the ``paper`` preset, where one 256-image step at 224 px would otherwise need more
    than 19 GB; costs one extra forward pass of the trainable blocks per step. The whole
    batch still goes through the loss at once (the Multi-Similarity miner needs it)."""
    steps: int | None = Field(None, gt=0)
    """Total steps of the run (overrides ``epochs``); the schedule decays over them."""
    neighbour_batch_fraction: float = Field(0.0, ge=0.0, le=1.0)
    """Fraction of batches made of a class and its nearest classes (hard negatives; needs
    class positions, see :mod:`mgs2net.train`)."""
    neighbour_from_fraction: float = Field(0.0, ge=0.0, le=1.0)
    """Neighbourhood batches start after this fraction of the run (curriculum)."""
    checkpoint_every_steps: int = Field(1000, gt=0)
    checkpoint_every_s: float = Field(600.0, gt=0)
    eval_every_steps: int = Field(0, ge=0)
    threads: int = Field(2, gt=0)
    """torch intra-op threads. On a shared 2-core machine 1 can be ~10x faster than 2
    (OpenMP threads spinning against other processes)."""


def _paper() -> tuple[ModelConfig, TrainConfig]:
    model = ModelConfig(
        preset="paper", backbone="vit_base_patch14_dinov2", patch_size=14,
        img_size_train=224, img_size_test=336, trainable_blocks=4,
    )
    return model, TrainConfig(batch_size=128, epochs=10, grad_checkpointing=True)


def _cpu() -> tuple[ModelConfig, TrainConfig]:
    model = ModelConfig(
        preset="cpu", backbone="vit_tiny_patch16_224",
        arch_overrides=dict(embed_dim=192, depth=4, num_heads=3), patch_size=16,
        img_size_train=128, img_size_test=128, trainable_blocks=-1,
        salad_clusters=16, salad_cluster_dim=32, salad_token_dim=64, salad_hidden=128,
    )
    # A randomly initialised small ViT learns much faster than 2e-5; all groups x10.
    return model, TrainConfig(batch_size=16, epochs=5, lr_backbone=2e-4, lr_depth=5e-4, lr_aggregator=1e-3)


def _tiny() -> tuple[ModelConfig, TrainConfig]:
    model = ModelConfig(
        preset="tiny", backbone="vit_tiny_patch16_224",
        arch_overrides=dict(embed_dim=48, depth=2, num_heads=2), patch_size=16,
        img_size_train=64, img_size_test=64, trainable_blocks=-1, salad_clusters=8,
        salad_cluster_dim=8, salad_token_dim=16, salad_hidden=32, salad_dropout=0.0,
        depth_widths=(8, 8, 16),
    )
    return model, TrainConfig(batch_size=32, epochs=1, lr_backbone=1e-3, lr_depth=1e-3, lr_aggregator=2e-3, threads=1)


PRESETS = {"paper": _paper, "cpu": _cpu, "tiny": _tiny}


def get_preset(name: str, variant: str = "full") -> tuple[ModelConfig, TrainConfig]:
    """Named preset as ``(ModelConfig, TrainConfig)``; ``variant`` selects the ablation row."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; expected one of {sorted(PRESETS)}")
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; expected one of {list(VARIANTS)}")
    model, train = PRESETS[name]()
    return model.model_copy(update=dict(variant=variant)), train
