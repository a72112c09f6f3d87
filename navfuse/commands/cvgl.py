"""``navfuse cvgl``: train, evaluate and size the (MGS)²-Net cross-view geo-localization model.

Heavy imports (torch, timm) happen inside the commands so ``navfuse --help`` stays fast.
"""

from __future__ import annotations

import json
from enum import Enum
from pathlib import Path
from typing import Optional

import typer

app = typer.Typer(help="(MGS)²-Net cross-view geo-localization: train, eval, params.", no_args_is_help=True)


class DatasetKind(str, Enum):
    university1652 = "university1652"
    sues200 = "sues200"
    simulator = "simulator"


class Variant(str, Enum):
    baseline_i = "baseline_i"
    baseline_ii = "baseline_ii"
    mgs_a = "mgs_a"
    mgs_f = "mgs_f"
    full = "full"


def _depth_source(relative: bool, seed: int):
    from mgs2net.data.depth_sources import RelativeDepth, StoredDepth

    return RelativeDepth(seed=seed) if relative else StoredDepth()


def _relative_params(depth) -> dict:
    return {"seed": depth.seed, "scale_range": list(depth.scale_range), "shift_range": list(depth.shift_range),
            "noise_std": depth.noise_std}


def _train_split(kind: DatasetKind, roots: list[Path], altitude: int):
    from mgs2net.data.simulator import SimulatorPairs, merge_pair_splits
    from mgs2net.data.sues200 import Sues200
    from mgs2net.data.university1652 import University1652

    splits = []
    for root in roots:
        if kind is DatasetKind.sues200:
            splits.append(Sues200(root).train_split(altitude))
        else:
            splits.append((SimulatorPairs if kind is DatasetKind.simulator else University1652)(root).train_split())
    return merge_pair_splits(splits)


def _metas(kind: DatasetKind, roots: list[Path]) -> list[dict]:
    from mgs2net.data.simulator import SimulatorPairs

    return [SimulatorPairs(r).metadata() for r in roots] if kind is DatasetKind.simulator else []


def _split_query(kind: DatasetKind, root: Path, split: str) -> str | None:
    """The query protocol of a simulator split (``*_raw`` splits hold raw frames)."""
    if kind is not DatasetKind.simulator:
        return None
    from mgs2net.data.simulator import SimulatorPairs

    query = SimulatorPairs(root).metadata().get("params", {}).get("query", "raw")
    return "raw" if split.endswith("_raw") else query


def _load(checkpoint: Optional[Path], preset: Optional[str] = None):
    """Model bundle (model, calibration, data settings) of ``checkpoint``, or the shipped model."""
    from mgs2net.shipped import SHIPPED_CHECKPOINT, load_checkpoint_bundle

    path = checkpoint if checkpoint is not None else SHIPPED_CHECKPOINT
    if not path.is_file():
        raise typer.BadParameter(f"checkpoint not found: {path}" + ("" if checkpoint else " (no shipped model; pass --checkpoint)"))
    return load_checkpoint_bundle(path, expected_preset=preset)


def _check(bundle, kind: DatasetKind, root: Path, split: str, relative_depth: Optional[bool], cross_protocol: bool) -> bool:
    """Check the data against the checkpoint's data settings; returns the depth mode to use."""
    from mgs2net.shipped import check_data_settings

    saved = bundle.data
    query = None if cross_protocol else _split_query(kind, root, split)
    recorded = bundle.card or saved.depth != "metric" or saved.query != "raw" or saved.tile_px is not None
    check_data_settings(saved if recorded else None, relative_depth=relative_depth, query=query,
                        source=str(bundle.checkpoint))
    return saved.depth == "relative" if relative_depth is None else relative_depth


def _test_splits(kind: DatasetKind, root: Path, split: str, altitudes: list[int]) -> dict:
    from mgs2net.data.simulator import SimulatorPairs
    from mgs2net.data.sues200 import Sues200
    from mgs2net.data.university1652 import University1652

    if kind is DatasetKind.sues200:
        ds = Sues200(root)
        return {f"{alt}m": ds.test_split(alt) for alt in altitudes}
    ds = (SimulatorPairs if kind is DatasetKind.simulator else University1652)(root)
    return {split: ds.test_split(split)}


def _plot_losses(metrics_file: Path, out_png: Path) -> None:
    """Loss per step (mean over 50-step windows; a resumed run's repeated steps keep the
    last record) and, where the log has evaluations, drone→satellite R@1 on a second axis."""
    from matplotlib.figure import Figure  # no pyplot: the caller's backend (a notebook's inline one) is left alone

    rows = [json.loads(line) for line in metrics_file.read_text().splitlines() if line.strip()]
    steps = {r["step"]: r for r in rows if "loss" in r}
    evals = {r["step"]: r for r in rows if "loss" not in r}
    if not steps:
        return
    fig = Figure(figsize=(6.4, 3.6))
    ax = fig.subplots()
    order = sorted(steps)
    window = max(1, min(50, len(order) // 20))
    for key in ("loss", "ms", "sgc"):
        if key in steps[order[0]]:
            vals = [steps[k][key] for k in order]
            xs = order[window - 1:]
            smooth = [sum(vals[i - window + 1:i + 1]) / window for i in range(window - 1, len(vals))]
            ax.plot(xs, smooth, label=key, lw=1)
    ax.set_xlabel("step")
    ax.set_ylabel(f"loss (mean of {window} steps)")
    ax.grid(alpha=0.3)
    lines, labels = ax.get_legend_handles_labels()
    recall = [(k, v) for k, r in sorted(evals.items()) for name, v in r.items()
              if name.endswith("/drone_to_satellite") and isinstance(v, dict) and "R@1" in v]
    if recall:
        ax2 = ax.twinx()
        line, = ax2.plot([k for k, _ in recall], [100 * v["R@1"] for _, v in recall], "o-", c="k", lw=1, ms=3)
        ax2.set_ylabel("held-out drone→satellite R@1 (%)")
        lines.append(line)
        labels.append("R@1 (held out)")
    ax.legend(lines, labels, fontsize=8, loc="center right")
    fig.tight_layout()
    fig.savefig(out_png, dpi=120)


@app.command()
def train(
    data: list[Path] = typer.Option(..., help="dataset root (repeat for several, e.g. world seeds)"),
    out: Path = typer.Option(..., help="run folder: last.pt, metrics.jsonl, loss.png"),
    dataset: DatasetKind = typer.Option(DatasetKind.simulator, help="folder layout of DATA"),
    preset: str = typer.Option("cpu", help="paper | cpu | tiny"),
    variant: Variant = typer.Option(Variant.full, help="ablation row of the paper's Table 4"),
    altitude: int = typer.Option(150, help="SUES-200 altitude (m)"),
    epochs: Optional[int] = typer.Option(None, help="override the preset's epochs"),
    batch_size: Optional[int] = typer.Option(None, help="classes per batch (override)"),
    weights: Optional[Path] = typer.Option(None, help="local backbone weights file (DINOv2 .pth / timm file)"),
    relative_depth: bool = typer.Option(False, help="degrade stored depth to affine-ambiguous noisy depth"),
    seed: int = typer.Option(0),
    rotate_satellite: bool = typer.Option(False, help="augment: random 90° turns of training satellite tiles"),
    threads: Optional[int] = typer.Option(None, help="torch threads (1 is often fastest on a shared CPU)"),
    resume: bool = typer.Option(False, help="continue from OUT/last.pt"),
    stop_after_epochs: Optional[int] = typer.Option(None, help="end this call after N epochs (resume later)"),
    eval_split: Optional[str] = typer.Option(None, help="retrieval split (val | test) of the first DATA, evaluated after every epoch (or every --eval-every steps)"),
    steps: Optional[int] = typer.Option(None, help="total steps (overrides epochs; the schedule decays over them)"),
    stop_after_steps: Optional[int] = typer.Option(None, help="end this call after N steps (resume later)"),
    neighbour_batches: float = typer.Option(0.0, help="fraction of batches made of neighbouring places (hard negatives)"),
    neighbour_from: float = typer.Option(0.0, help="neighbourhood batches start after this fraction of the run"),
    checkpoint_every_s: float = typer.Option(600.0, help="write last.pt at least this often (s)"),
    checkpoint_every_steps: int = typer.Option(1000, help="write last.pt at least every N steps"),
    eval_every: int = typer.Option(0, help="evaluate --eval-split every N steps (0: after every epoch)"),
    loader_workers: int = typer.Option(0, help="image-loading worker processes"),
    device: str = typer.Option("cpu", help="torch device: cpu | cuda (same schedule, same command)"),
    depth_detrend: Optional[bool] = typer.Option(None, "--depth-detrend/--no-depth-detrend",
                                                 help="remove each depth map's plane before the depth encoder (default: the preset's)"),
) -> None:
    """Train (MGS)²-Net on a dataset's training split."""
    import logging

    from mgs2net.model.presets import get_preset
    from mgs2net.train import train as run_training

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    model_cfg, train_cfg = get_preset(preset, variant.value)
    if depth_detrend is not None:
        model_cfg = model_cfg.model_copy(update=dict(depth_detrend=depth_detrend))
    import shlex
    import sys

    from mgs2net.shipped import data_settings_for

    updates = {k: v for k, v in dict(epochs=epochs, batch_size=batch_size, threads=threads, steps=steps).items() if v is not None}
    train_cfg = train_cfg.model_copy(update=dict(
        seed=seed, rotate_satellite=rotate_satellite, neighbour_batch_fraction=neighbour_batches,
        neighbour_from_fraction=neighbour_from, checkpoint_every_s=checkpoint_every_s,
        checkpoint_every_steps=checkpoint_every_steps, eval_every_steps=eval_every, **updates))
    train_cfg = type(train_cfg).model_validate(train_cfg.model_dump())
    split = _train_split(dataset, data, altitude)
    depth = _depth_source(relative_depth, seed)
    settings = data_settings_for(model_cfg.img_size_train, relative_depth, _metas(dataset, data),
                                 _relative_params(depth) if relative_depth else None)
    on_epoch_end = on_eval = None
    if eval_split is not None:
        from mgs2net.evaluate import evaluate_split

        held_out = _test_splits(dataset, data[0], eval_split, [altitude])
        (name, test), = held_out.items()

        def evaluate_now(model, label):
            result = evaluate_split(model, test, model_cfg.img_size_test, depth)
            d2s = result["drone_to_satellite"]
            typer.echo(f"{label}: {name} drone→satellite R@1 {100 * d2s['R@1']:.2f} AP {100 * d2s['AP']:.2f}")
            return {f"{name}/{k}": v for k, v in result.items() if k != "counts"}

        if eval_every:
            def on_eval(model, step):
                return evaluate_now(model, f"step {step}")
        else:
            def on_epoch_end(model, epoch):
                return evaluate_now(model, f"epoch {epoch + 1}")

    typer.echo(f"training {preset}/{variant.value} on {len(split.drone)} classes of {', '.join(map(str, data))} (seed {seed})")
    (out / "command.txt").parent.mkdir(parents=True, exist_ok=True)
    (out / "command.txt").write_text("navfuse " + " ".join(shlex.quote(a) for a in sys.argv[1:]) + "\n")
    result = run_training(
        model_cfg, train_cfg, split, out, depth, str(weights) if weights else None, resume=resume,
        on_epoch_end=on_epoch_end, stop_after_epochs=stop_after_epochs, stop_after_steps=stop_after_steps,
        on_eval=on_eval, data_settings=settings.to_dict(), loader_workers=loader_workers, device=device,
    )
    _plot_losses(out / "metrics.jsonl", out / "loss.png")
    typer.echo(f"{result.epochs_done} epochs, {result.steps} steps ({result.steps_per_s:.2f} steps/s), "
               f"last loss {result.last_loss:.4f} → {result.checkpoint}")


@app.command("eval")
def evaluate(
    checkpoint: Optional[Path] = typer.Option(None, exists=True, dir_okay=False, help="checkpoint written by `cvgl train` (default: the shipped model)"),
    data: Path = typer.Option(..., exists=True, file_okay=False, help="dataset root"),
    dataset: DatasetKind = typer.Option(DatasetKind.simulator),
    split: str = typer.Option("test", help="test | val | test_raw | val_raw (simulator)"),
    altitudes: str = typer.Option("150,200,250,300", help="SUES-200 altitudes, comma-separated"),
    preset: Optional[str] = typer.Option(None, help="require the checkpoint to be of this preset"),
    relative_depth: Optional[bool] = typer.Option(None, "--relative-depth/--metric-depth",
                                                  help="depth mode (default: the checkpoint's; another is an error)"),
    cross_protocol: bool = typer.Option(False, help="allow queries of another protocol than trained (raw vs rectified)"),
    seed: int = typer.Option(0),
    batch_size: int = typer.Option(32),
    threads: int = typer.Option(2),
    workers: int = typer.Option(0, help="image-loading worker processes"),
    out: Optional[Path] = typer.Option(None, help="write the metrics and per-query rankings (top 10) as JSON"),
    plot: Optional[Path] = typer.Option(None, help="write Recall@K curves (K ≤ 50) as PNG"),
) -> None:
    """Recall@1/5/10, Recall@1% and AP in both directions (University-1652 reference protocol)."""
    import torch

    from mgs2net.evaluate import evaluate_split

    torch.set_num_threads(threads)
    bundle = _load(checkpoint, preset)
    model = bundle.model
    size = model.config.img_size_test
    results = {}
    for name, test in _test_splits(dataset, data, split, [int(a) for a in altitudes.split(",")]).items():
        relative = _check(bundle, dataset, data, split, relative_depth, cross_protocol)
        results[name] = evaluate_split(
            model, test, size, _depth_source(relative, seed), batch_size, progress=True, workers=workers,
            cmc_up_to=50 if plot else 0, ranking_k=10 if out else 0,
        )
        for direction in ("drone_to_satellite", "satellite_to_drone"):
            m = results[name][direction]
            typer.echo(
                f"{name:>6} {direction:<19} R@1 {100 * m['R@1']:6.2f}  R@5 {100 * m.get('R@5', float('nan')):6.2f}  "
                f"R@10 {100 * m.get('R@10', float('nan')):6.2f}  R@1% {100 * m['R@1%']:6.2f}  AP {100 * m['AP']:6.2f}"
            )
    payload = {"checkpoint": str(bundle.checkpoint), "preset": model.config.preset, "variant": model.config.variant,
               "image_size": size, "data_settings": bundle.data.to_dict(), "results": results}
    if out:
        out.write_text(json.dumps(payload, indent=2))
    if plot:
        from mgs2net.evaluate import plot_cmc

        plot_cmc(results, plot, f"{model.config.preset}/{model.config.variant} {bundle.checkpoint.parent.name}")


@app.command()
def index(
    checkpoint: Optional[Path] = typer.Option(None, exists=True, dir_okay=False, help="checkpoint written by `cvgl train` (default: the shipped model)"),
    data: Path = typer.Option(..., exists=True, file_okay=False, help="simulator pair dataset root"),
    split: str = typer.Option("test", help="split whose gallery_satellite tiles form the gallery"),
    out: Path = typer.Option(..., help="gallery .npz (descriptors + tile keys)"),
    threads: int = typer.Option(2),
) -> None:
    """Describe a split's georeferenced satellite tiles into a FAISS gallery (.npz) + tiles.json."""
    import torch

    from mgs2net.data.depth_sources import StoredDepth
    from mgs2net.data.simulator import SimulatorPairs
    from mgs2net.localize import build_gallery
    from mgs2net.model.net import load_model

    torch.set_num_threads(threads)
    model = _load(checkpoint).model
    tiles_items = SimulatorPairs(data).test_split(split).gallery_satellite
    gallery, tiles = build_gallery(model, tiles_items, model.config.img_size_test, StoredDepth(), progress=True)
    gallery.save(out)
    tiles_json = out.with_suffix(".tiles.json")
    tiles_json.write_text(json.dumps({k: vars(v) for k, v in tiles.items()}, indent=1))
    typer.echo(f"{len(tiles)} tiles → {out}, {tiles_json}")


def _query_margins(model, test, depth_source, batch_size: int) -> tuple:
    """Per drone query of a retrieval split: top-1/top-2 cosine margin and whether the top-1
    satellite tile is the query's own class (distractor tiles stay in the gallery)."""
    import numpy as np

    from mgs2net.data.views import ViewDataset
    from mgs2net.evaluate import compute_descriptors
    from mgs2net.index import GalleryIndex

    size, source = model.config.img_size_test, depth_source if model.config.uses_depth else None
    q_desc, _ = compute_descriptors(model, ViewDataset(test.query_drone, size, source), batch_size, True, "queries")
    g_desc, _ = compute_descriptors(model, ViewDataset(test.gallery_satellite, size, source), batch_size, True, "gallery")
    index = GalleryIndex(g_desc.numpy(), [i.class_id for i in test.gallery_satellite])
    sims, keys = index.search(q_desc.numpy(), k=2)
    margin = sims[:, 0] - (sims[:, 1] if sims.shape[1] > 1 else -1.0)
    right = np.array([k[0] == q.class_id for k, q in zip(keys, test.query_drone)])
    return margin, right


@app.command()
def calibrate(
    checkpoint: Optional[Path] = typer.Option(None, exists=True, dir_okay=False, help="checkpoint written by `cvgl train` (default: the shipped model)"),
    data: Path = typer.Option(..., exists=True, file_okay=False, help="dataset root with labelled queries"),
    out: Optional[Path] = typer.Option(None, help="calibration JSON (give it to CvglLocalizer(calibration=...))"),
    into: bool = typer.Option(False, help="also store the calibration inside the checkpoint (it then travels with the model)"),
    dataset: DatasetKind = typer.Option(DatasetKind.simulator),
    split: str = typer.Option("val", help="split to fit on (simulator: val; University-1652: test)"),
    check_split: Optional[str] = typer.Option(None, help="held-out split to score the calibration on"),
    margin_ref: float = typer.Option(0.1, help="the raw score's margin scale, for comparison"),
    plot: Optional[Path] = typer.Option(None, help="write the reliability diagram (PNG)"),
    relative_depth: Optional[bool] = typer.Option(None, "--relative-depth/--metric-depth",
                                                  help="depth mode (default: the checkpoint's; another is an error)"),
    cross_protocol: bool = typer.Option(False, help="allow queries of another protocol than trained"),
    seed: int = typer.Option(0),
    batch_size: int = typer.Option(32),
    threads: int = typer.Option(2),
) -> None:
    """Fit the fix confidence P(top-1 tile right | top-1/top-2 margin) by isotonic regression
    on a split's drone queries; print the reliability (ECE, Brier) of the raw score and of
    the calibrated confidence."""
    import torch

    from mgs2net.calibration import ConfidenceCalibration, plot_reliability, raw_confidence, reliability
    from mgs2net.model.net import load_model

    if dataset is DatasetKind.sues200:
        raise typer.BadParameter("calibrate reads one retrieval split: use --dataset simulator or university1652")
    if out is None and not into:
        raise typer.BadParameter("give --out FILE and/or --into")
    torch.set_num_threads(threads)
    bundle = _load(checkpoint)
    model = bundle.model
    relative = _check(bundle, dataset, data, split, relative_depth, cross_protocol)
    if check_split:
        _check(bundle, dataset, data, check_split, relative_depth, cross_protocol)
    depth = _depth_source(relative, seed)
    (_, fit_split), = _test_splits(dataset, data, split, []).items()
    margin, right = _query_margins(model, fit_split, depth, batch_size)
    cal = ConfidenceCalibration.fit(margin, right)
    if out is not None:
        cal.save(out)
    curves = {}
    scored = {split + " (fit)": (margin, right)}
    if check_split:
        (_, held_out), = _test_splits(dataset, data, check_split, []).items()
        scored[check_split + " (held out)"] = _query_margins(model, held_out, depth, batch_size)
    for name, (m, r) in scored.items():
        for kind, conf in (("raw", raw_confidence(m, margin_ref)), ("calibrated", cal(m))):
            rel = reliability(conf, r)
            curves[f"{kind}, {name}"] = rel
            typer.echo(f"{name:<22} {kind:<10} queries {rel['count']:5d}  top-1 right {rel['accuracy']:.3f}  "
                       f"mean confidence {rel['mean_confidence']:.3f}  ECE {rel['ece']:.3f}  Brier {rel['brier']:.3f}")
    if into:
        from mgs2net.shipped import store_in_checkpoint

        store_in_checkpoint(bundle.checkpoint, calibration=cal.to_dict(),
                            calibration_report={k: {kk: vv for kk, vv in v.items() if kk != "bins"} for k, v in curves.items()})
    typer.echo(f"{len(cal.margins)} knots from {cal.n_samples} queries → {out or bundle.checkpoint}")
    if plot:
        plot_reliability(curves, plot, f"fix confidence, {model.config.preset}/{model.config.variant} {bundle.checkpoint.parent.name}")


@app.command("export")
def export(
    checkpoint: Path = typer.Option(..., help="trained checkpoint (with its calibration, `calibrate --into`)"),
    out: Path = typer.Option(..., help="shipped file (weights, configuration, data settings, calibration, card)"),
    card: Optional[Path] = typer.Option(None, help="JSON merged into the card (measured numbers, wall time, …)"),
    command: Optional[Path] = typer.Option(None, help="file with the training command (default: beside CHECKPOINT)"),
) -> None:
    """Strip the optimiser state and write the checkpoint that ships (see mgs2net.shipped)."""
    from mgs2net.shipped import export_checkpoint

    extra = json.loads(card.read_text()) if card else {}
    cmd_file = command or checkpoint.parent / "command.txt"
    if cmd_file.is_file():
        extra.setdefault("command", cmd_file.read_text().strip())
    size = export_checkpoint(checkpoint, out, extra)
    typer.echo(f"{out}: {size / 1e6:.2f} MB")


def parameter_report(preset: str, variant: str = "full") -> dict:
    """Total / trainable parameter counts of a preset, by module (no pretrained weights)."""
    import logging

    from mgs2net.model.net import MGS2Net, count_parameters
    from mgs2net.model.presets import get_preset

    logging.getLogger("mgs2net.model.backbone").setLevel(logging.ERROR)
    model = MGS2Net(get_preset(preset, variant)[0])
    total, trainable = count_parameters(model)
    modules = {}
    for name, child in model.named_children():
        t, tr = count_parameters(child)
        modules[name] = {"total": t, "trainable": tr}
    return {"preset": preset, "variant": variant, "total": total, "trainable": trainable, "modules": modules,
            "descriptor_dim": model.config.descriptor_dim}


@app.command()
def params(
    presets: str = typer.Option("paper,cpu", help="comma-separated presets"),
    variant: Variant = typer.Option(Variant.full),
    as_json: bool = typer.Option(False, "--json", help="print JSON"),
) -> None:
    """Parameter counts (total, trainable) per preset and module. The paper reports
    115.56M / 32.91M; see the mgs2net README section for why ours differ."""
    reports = [parameter_report(p.strip(), variant.value) for p in presets.split(",")]
    if as_json:
        typer.echo(json.dumps(reports, indent=2))
        return
    for r in reports:
        typer.echo(f"{r['preset']}/{r['variant']}: total {r['total'] / 1e6:.2f}M, trainable {r['trainable'] / 1e6:.2f}M, "
                   f"descriptor {r['descriptor_dim']}")
        for name, m in r["modules"].items():
            typer.echo(f"    {name:<15} {m['total'] / 1e6:8.3f}M total  {m['trainable'] / 1e6:8.3f}M trainable")
