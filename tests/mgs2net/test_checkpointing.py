"""Activation checkpointing (``TrainConfig.grad_checkpointing``) changes memory, not maths."""

from __future__ import annotations

import pytest
import torch

from mgs2net.model.net import MGS2Net
from mgs2net.model.presets import get_preset
from mgs2net.train import training_loss


def _loss_and_grads(trainable_blocks: int, checkpointing: bool) -> tuple[float, dict[str, torch.Tensor]]:
    """One training loss (MS + SGC, full variant) and its gradients on a fixed batch of
    6 locations × (satellite + drone); SALAD dropout on, so the recomputation must replay
    the same dropout mask."""
    model_cfg, train_cfg = get_preset("tiny", "full")
    model_cfg = model_cfg.model_copy(update=dict(trainable_blocks=trainable_blocks, salad_dropout=0.3))
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        model = MGS2Net(model_cfg)
        model.set_grad_checkpointing(checkpointing)
        model.train()
        g = torch.Generator().manual_seed(1)
        batch = {
            "image": torch.randn(12, 3, 64, 64, generator=g),
            "depth": 40 + 20 * torch.rand(12, 1, 64, 64, generator=g),
            "label": torch.arange(6).repeat_interleave(2),
        }
        loss, _ = training_loss(model, batch, train_cfg)
        loss.backward()
    grads = {name: p.grad.clone() for name, p in model.named_parameters() if p.grad is not None}
    return float(loss.detach()), grads


@pytest.mark.parametrize("trainable_blocks", [1, -1], ids=["last-block-trained", "all-trained"])
def test_checkpointing_gives_the_same_loss_and_gradients(trainable_blocks):
    loss_plain, grads_plain = _loss_and_grads(trainable_blocks, checkpointing=False)
    loss_ckpt, grads_ckpt = _loss_and_grads(trainable_blocks, checkpointing=True)
    assert loss_plain > 0
    assert loss_ckpt == pytest.approx(loss_plain, rel=1e-6)
    assert grads_ckpt.keys() == grads_plain.keys()
    # the checkpointed last block sits behind a frozen one: it must still get its gradients
    assert grads_ckpt["backbone.vit.blocks.1.mlp.fc1.weight"].abs().max() > 0
    for name, grad in grads_plain.items():
        assert torch.allclose(grads_ckpt[name], grad, rtol=1e-4, atol=1e-7), name


def test_frozen_blocks_get_no_gradient_with_or_without_checkpointing():
    for checkpointing in (False, True):
        _, grads = _loss_and_grads(1, checkpointing)
        assert not any(name.startswith("backbone.vit.blocks.0.") for name in grads)
        assert "backbone.vit.patch_embed.proj.weight" not in grads


def test_paper_preset_checkpoints_and_cpu_preset_does_not():
    assert get_preset("paper")[1].grad_checkpointing is True
    assert get_preset("cpu")[1].grad_checkpointing is False
