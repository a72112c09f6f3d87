"""ViT backbone (DINOv2 family through timm) giving the patch map F_r and the class token.

Weights load ONLY from a local file the user supplies; with no file the backbone is
randomly initialised and :func:`create_backbone` reports that through its return value
(the caller logs it). Nothing is ever fetched from the network.
"""

from __future__ import annotations

import logging
from pathlib import Path

import torch
from torch import nn
from torch.utils.checkpoint import checkpoint

log = logging.getLogger(__name__)


class ImageSizeError(ValueError):
    """An input image whose size the backbone cannot take."""


class ViTBackbone(nn.Module):
    """A timm Vision Transformer returning ``(F_r [B, C, H, W], class token [B, C])``.

    Args:
        model_name: timm architecture name, e.g. ``vit_base_patch14_dinov2``.
        img_size: nominal input side in pixels (sets the position-embedding grid; other
            sizes that are multiples of the patch size are accepted through timm's
            ``dynamic_img_size`` interpolation, e.g. 224 for training and 336 for testing).
        trainable_blocks: how many of the LAST transformer blocks are trained (SALAD and
            the paper train DINOv2-B's last 4); earlier blocks, the patch embedding, the
            position embedding and the tokens are frozen. ``-1`` trains everything.
        pretrained_file: local checkpoint (official DINOv2 ``.pth`` or a timm
            ``.safetensors``/``.bin``); ``None`` → random init.
        arch_overrides: timm constructor overrides (``embed_dim``, ``depth``,
            ``num_heads`` …) for small configurations.

    Memory in training: the frozen stem and blocks run under ``torch.no_grad()`` (they
    keep no activations for backward). With ``grad_checkpointing`` on, each TRAINABLE
    block is wrapped in ``torch.utils.checkpoint`` (non-reentrant, so a block whose input
    comes from frozen blocks still gets its parameter gradients): only its input tokens
    are kept and its activations are recomputed during backward. Same values and
    gradients; one extra forward pass of the trainable blocks per step.
    """

    def __init__(
        self,
        model_name: str,
        img_size: int,
        trainable_blocks: int = 4,
        pretrained_file: str | None = None,
        arch_overrides: dict | None = None,
        weights_from_checkpoint: bool = False,
    ) -> None:
        super().__init__()
        import timm

        kwargs = dict(img_size=img_size, num_classes=0, dynamic_img_size=True, **(arch_overrides or {}))
        if pretrained_file is not None:
            path = Path(pretrained_file)
            if not path.is_file():
                raise FileNotFoundError(f"backbone weights file not found: {path}")
            self.vit = timm.create_model(model_name, pretrained=False, **kwargs)
            load_local_weights(self.vit, path)
            self.weights_source = str(path)
        else:
            self.vit = timm.create_model(model_name, pretrained=False, **kwargs)
            if weights_from_checkpoint:  # the caller loads a checkpoint next: no warning
                self.weights_source = "checkpoint"
            else:
                self.weights_source = "random-init"
                log.warning("backbone %s: no pretrained weights file given, random initialisation", model_name)
        patch = self.vit.patch_embed.patch_size
        self.patch_size = int(patch[0] if isinstance(patch, (tuple, list)) else patch)
        self.embed_dim = int(self.vit.embed_dim)
        self.num_prefix_tokens = int(self.vit.num_prefix_tokens)
        self.grad_checkpointing = False
        self.freeze_all_but_last(trainable_blocks)

    def set_grad_checkpointing(self, enabled: bool = True) -> None:
        """Recompute the trainable blocks' activations in backward instead of storing them."""
        self.grad_checkpointing = bool(enabled)

    def freeze_all_but_last(self, trainable_blocks: int) -> None:
        """Freeze everything except the last ``trainable_blocks`` blocks and the final norm."""
        n_blocks = len(self.vit.blocks)
        if trainable_blocks < 0 or trainable_blocks >= n_blocks:
            for p in self.vit.parameters():
                p.requires_grad_(True)
            self.first_trainable_block = 0
            self.stem_trainable = True
            return
        self.first_trainable_block = n_blocks - trainable_blocks
        self.stem_trainable = False
        for p in self.vit.parameters():
            p.requires_grad_(False)
        for block in list(self.vit.blocks)[n_blocks - trainable_blocks :]:
            for p in block.parameters():
                p.requires_grad_(True)
        for p in self.vit.norm.parameters():
            p.requires_grad_(True)

    def check_image(self, image: torch.Tensor) -> tuple[int, int]:
        """Validate an image batch ``[B, 3, H, W]``; return the patch grid ``(H/p, W/p)``."""
        if image.ndim != 4 or image.shape[1] != 3:
            raise ImageSizeError(f"image batch must be [B, 3, H, W], got {tuple(image.shape)}")
        h, w = int(image.shape[2]), int(image.shape[3])
        p = self.patch_size
        if h % p or w % p:
            raise ImageSizeError(
                f"image size {h}x{w} px is not a multiple of the backbone patch size {p} px "
                f"(e.g. use {max(p, h // p * p)}x{max(p, w // p * p)})"
            )
        return h // p, w // p

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        grid_h, grid_w = self.check_image(image)
        tokens = self._forward_tokens(image)  # [B, prefix + H*W, C], final norm applied
        cls_token = tokens[:, 0]
        patches = tokens[:, self.num_prefix_tokens :]
        b, n, c = patches.shape
        patch_map = patches.transpose(1, 2).reshape(b, c, grid_h, grid_w)
        return patch_map, cls_token

    def _forward_tokens(self, image: torch.Tensor) -> torch.Tensor:
        """timm's ``VisionTransformer.forward_features`` step by step (same operations, same
        order), with the frozen part under ``no_grad`` and optional per-block checkpointing."""
        vit = self.vit
        with torch.set_grad_enabled(torch.is_grad_enabled() and self.stem_trainable):
            x = vit.norm_pre(vit.patch_drop(vit._pos_embed(vit.patch_embed(image))))
        blocks = list(vit.blocks)
        with torch.no_grad():
            for block in blocks[: self.first_trainable_block]:
                x = block(x)
        checkpointing = self.grad_checkpointing and torch.is_grad_enabled()
        for block in blocks[self.first_trainable_block :]:
            x = checkpoint(block, x, use_reentrant=False) if checkpointing else block(x)
        return vit.norm(x)


def load_local_weights(vit, path: Path) -> None:
    """Load a ViT's weights from the local file ``path`` — never from a hub or URL.

    timm's own conversion is applied (``vision_transformer.checkpoint_filter_fn``: official
    DINOv2 checkpoints are renamed and their position grid resampled to this model's image
    size); classifier weights are dropped (the backbone has no head); then a strict load.
    """
    from timm.models import load_state_dict
    from timm.models.vision_transformer import VisionTransformer, checkpoint_filter_fn

    if not isinstance(vit, VisionTransformer):
        raise TypeError(f"backbone {type(vit).__name__}: local weights are supported for timm ViTs only")
    state = checkpoint_filter_fn(load_state_dict(str(path)), vit)
    state = {k: v for k, v in state.items() if not k.startswith("head.")}
    vit.load_state_dict(state, strict=True)
