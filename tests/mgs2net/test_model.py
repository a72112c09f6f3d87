"""Shapes, norms and bad input of the assembled network."""

from __future__ import annotations

import pytest
import torch

from mgs2net.model.backbone import ImageSizeError
from mgs2net.model.net import MGS2Net, count_parameters
from mgs2net.model.presets import VARIANTS, get_preset



def _batch(size: int, b: int = 2, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(b, 3, size, size, generator=g), 50 + 10 * torch.rand(b, 1, size, size, generator=g)


@pytest.mark.parametrize("preset", ["tiny", "cpu", "paper"])
def test_descriptor_has_preset_dimension_and_unit_norm(preset):
    model_cfg, _ = get_preset(preset)
    model = MGS2Net(model_cfg)
    image, depth = _batch(model_cfg.img_size_test, b=1 if preset == "paper" else 2)
    desc = model.describe(image, depth)
    assert desc.shape == (image.shape[0], model_cfg.descriptor_dim)
    assert torch.allclose(desc.norm(dim=1), torch.ones(image.shape[0]), atol=1e-5)


def test_paper_preset_descriptor_is_8448_dims():
    model_cfg, _ = get_preset("paper")
    assert model_cfg.descriptor_dim == 64 * 128 + 256 == 8448


@pytest.mark.parametrize("variant", VARIANTS)
def test_every_ablation_variant_gives_unit_descriptors(variant):
    model_cfg, _ = get_preset("tiny", variant)
    model = MGS2Net(model_cfg)
    image, depth = _batch(64)
    out = model(image, depth if model_cfg.uses_depth else None)
    assert out.descriptor.shape == (2, model_cfg.descriptor_dim)
    assert torch.allclose(out.descriptor.norm(dim=1), torch.ones(2), atol=1e-5)
    assert (out.m_geo is not None) == (variant in ("mgs_f", "full"))


def test_baseline_i_has_no_depth_parameters_and_full_has_more():
    base = MGS2Net(get_preset("tiny", "baseline_i")[0])
    full = MGS2Net(get_preset("tiny", "full")[0])
    assert base.depth_encoder is None and base.mgs_a is None and base.mgs_f is None
    assert count_parameters(full)[0] > count_parameters(base)[0]


def test_paper_preset_trains_only_last_four_backbone_blocks():
    model = MGS2Net(get_preset("paper")[0])
    blocks = model.backbone.vit.blocks
    trainable = [any(p.requires_grad for p in b.parameters()) for b in blocks]
    assert trainable == [False] * 8 + [True] * 4
    assert not model.backbone.vit.patch_embed.proj.weight.requires_grad


def test_image_not_multiple_of_patch_is_rejected_with_its_size():
    model = MGS2Net(get_preset("tiny")[0])
    image, depth = _batch(70)
    with pytest.raises(ImageSizeError, match="70x70 px is not a multiple of the backbone patch size 16"):
        model(image, depth)


def test_too_few_patches_for_salad_clusters_is_rejected():
    image = torch.randn(1, 3, 32, 32)  # 2×2 = 4 patches < 8 clusters
    model = MGS2Net(get_preset("tiny")[0])
    with pytest.raises(ValueError, match="more patches than clusters: 4 patches, 8 clusters"):
        model(image, torch.ones(1, 1, 32, 32))


def test_missing_depth_is_rejected_for_depth_variants():
    model = MGS2Net(get_preset("tiny", "mgs_a")[0])
    image, _ = _batch(64)
    with pytest.raises(ValueError, match="needs a depth map"):
        model(image, None)


def test_preset_with_too_few_patches_is_rejected_at_configuration():
    cfg, _ = get_preset("tiny")
    with pytest.raises(ValueError, match="SALAD needs more than salad_clusters=8"):
        type(cfg).model_validate({**cfg.model_dump(), "img_size_train": 32})


def test_missing_weights_file_is_an_error_not_a_download(tmp_path):
    cfg, _ = get_preset("tiny")
    with pytest.raises(FileNotFoundError, match="backbone weights file not found"):
        MGS2Net(cfg, pretrained_file=str(tmp_path / "nope.pth"))
