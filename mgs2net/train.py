"""Training loop: AdamW with the paper's three learning-rate groups, linear schedule,
Multi-Similarity (+ SGC for the full variant), checkpoints, resume, metrics log.

Schedule (the paper says only "linear"): the learning rate of every group decays
linearly from its base value to 0 over all steps, no warm-up.
Reproducibility: model initialisation, dropout and batch composition are derived from
``TrainConfig.seed`` (global torch RNG state is forked and restored around the run).
The loop itself writes only what a training run is for: ``last.pt`` (config + weights +
optimiser/scheduler state + epoch) after every epoch and ``metrics.jsonl`` (one line per
step).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader
from tqdm import tqdm

from mgs2net.data.depth_sources import DepthSource, StoredDepth
from mgs2net.data.university1652 import PairSplit
from mgs2net.data.views import ViewDataset, collate, pair_batches
from mgs2net.losses import multi_similarity_loss, sgc_loss
from mgs2net.model.net import CheckpointError, MGS2Net, load_weights, read_checkpoint, save_checkpoint
from mgs2net.model.presets import ModelConfig, TrainConfig


@dataclass
class TrainResult:
    model: MGS2Net
    steps: int
    epochs_done: int
    last_loss: float
    checkpoint: Path


def build_optimizer(model: MGS2Net, cfg: TrainConfig) -> torch.optim.AdamW:
    lrs = {"backbone": cfg.lr_backbone, "depth": cfg.lr_depth, "aggregator": cfg.lr_aggregator}
    groups = [
        {"params": params, "lr": lrs[name], "name": name}
        for name, params in model.parameter_groups().items()
        if params
    ]
    return torch.optim.AdamW(groups, weight_decay=cfg.weight_decay)


def training_loss(model: MGS2Net, batch: dict, cfg: TrainConfig) -> tuple[torch.Tensor, dict[str, float]]:
    """``L = L_MS + λ_geo·L_SGC`` (SGC only for the ``full`` variant)."""
    out = model(batch["image"], batch.get("depth"))
    l_ms = multi_similarity_loss(
        out.descriptor, batch["label"], cfg.ms_alpha, cfg.ms_beta, cfg.ms_base, cfg.miner_epsilon
    )
    parts = {"ms": float(l_ms.detach())}
    loss = l_ms
    if model.config.variant == "full" and out.f_tilde_a is not None:
        l_sgc = sgc_loss(out.f_tilde_a, out.m_geo, cfg.sgc_margin)
        loss = loss + cfg.lambda_geo * l_sgc
        parts["sgc"] = float(l_sgc.detach())
    parts["loss"] = float(loss.detach())
    return loss, parts


def epoch_loader(split: PairSplit, model_cfg: ModelConfig, cfg: TrainConfig, epoch: int, depth: DepthSource | None):
    per_batch = cfg.batch_size * (1 + cfg.drones_per_class)
    rng = np.random.default_rng([cfg.seed, epoch])
    items = pair_batches(split.drone, split.satellite, cfg.batch_size, cfg.drones_per_class, rng)
    turns = None
    if cfg.rotate_satellite:
        block = 1 + cfg.drones_per_class  # pair_batches lays out [satellite, drone, …] per class
        turns = [int(rng.integers(4)) if i % block == 0 else 0 for i in range(len(items))]
    dataset = ViewDataset(items, model_cfg.img_size_train, depth if model_cfg.uses_depth else None, turns)
    return DataLoader(dataset, batch_size=per_batch, shuffle=False, collate_fn=collate, drop_last=True)


def train(
    model_cfg: ModelConfig,
    cfg: TrainConfig,
    split: PairSplit,
    out_dir: str | Path,
    depth_source: DepthSource | None = None,
    pretrained_file: str | None = None,
    resume: bool = False,
    progress: bool = True,
    on_epoch_end: Callable[[MGS2Net, int], dict] | None = None,
    stop_after_epochs: int | None = None,
) -> TrainResult:
    """Train on a :class:`PairSplit`; ``on_epoch_end(model, epoch)`` may return metrics to log.

    ``stop_after_epochs`` ends this call after that many epochs (a time-boxed run); a later
    call with ``resume=True`` continues the same schedule and gives the same weights as an
    uninterrupted run."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if len(split.drone) < cfg.batch_size:
        raise ValueError(f"training split has {len(split.drone)} classes, fewer than batch_size={cfg.batch_size}")
    depth_source = depth_source or StoredDepth()
    ckpt_path = out_dir / "last.pt"
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(cfg.threads)
    try:
        return _run(model_cfg, cfg, split, out_dir, ckpt_path, depth_source, pretrained_file, resume, progress,
                    on_epoch_end, stop_after_epochs)
    finally:
        torch.set_num_threads(previous_threads)


def _run(model_cfg, cfg, split, out_dir, ckpt_path, depth_source, pretrained_file, resume, progress,
         on_epoch_end, stop_after_epochs) -> TrainResult:
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(cfg.seed)
        model = MGS2Net(model_cfg, pretrained_file)
        model.set_grad_checkpointing(cfg.grad_checkpointing)
        optimizer = build_optimizer(model, cfg)
        steps_per_epoch = len(split.drone) // cfg.batch_size
        total_steps = steps_per_epoch * cfg.epochs
        scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: max(0.0, 1.0 - s / total_steps))
        start_epoch, step = 0, 0
        if resume:
            start_epoch, step = _resume(ckpt_path, model, optimizer, scheduler, cfg)
        last_loss = float("nan")
        with open(out_dir / "metrics.jsonl", "a") as log_file:
            end_epoch = cfg.epochs if stop_after_epochs is None else min(cfg.epochs, start_epoch + stop_after_epochs)
            for epoch in range(start_epoch, end_epoch):
                torch.manual_seed(cfg.seed * 1000 + epoch)  # dropout stream of this epoch
                model.train()
                loader = epoch_loader(split, model_cfg, cfg, epoch, depth_source)
                bar = tqdm(loader, desc=f"epoch {epoch + 1}/{cfg.epochs}", disable=not progress, leave=False)
                for batch in bar:
                    t0 = time.perf_counter()
                    loss, parts = training_loss(model, batch, cfg)
                    optimizer.zero_grad(set_to_none=True)
                    loss.backward()
                    optimizer.step()
                    scheduler.step()
                    step += 1
                    last_loss = parts["loss"]
                    record = dict(step=step, epoch=epoch, **parts, lr=scheduler.get_last_lr(), step_s=time.perf_counter() - t0)
                    log_file.write(json.dumps(record) + "\n")
                    bar.set_postfix(loss=f"{last_loss:.4f}")
                extra_metrics = on_epoch_end(model, epoch) if on_epoch_end else {}
                if extra_metrics:
                    log_file.write(json.dumps(dict(step=step, epoch=epoch, **extra_metrics)) + "\n")
                log_file.flush()
                save_checkpoint(ckpt_path, model, dict(
                    train_config=cfg.model_dump(mode="json"), epoch=epoch + 1, step=step,
                    optimizer=optimizer.state_dict(), scheduler=scheduler.state_dict(),
                ))
    return TrainResult(model, step, end_epoch, last_loss, ckpt_path)


def _resume(path: Path, model: MGS2Net, optimizer, scheduler, cfg: TrainConfig) -> tuple[int, int]:
    payload = read_checkpoint(path)
    load_weights(model, payload, str(path))
    saved = TrainConfig.model_validate(payload["train_config"])
    runtime_only = {"threads", "grad_checkpointing"}  # change speed/memory, not the result
    if saved.model_dump(exclude=runtime_only) != cfg.model_dump(exclude=runtime_only):
        raise CheckpointError(f"{path} was trained with another TrainConfig: {saved} vs {cfg}")
    optimizer.load_state_dict(payload["optimizer"])
    scheduler.load_state_dict(payload["scheduler"])
    return int(payload["epoch"]), int(payload["step"])
