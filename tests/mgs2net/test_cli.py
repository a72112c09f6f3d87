"""``navfuse cvgl`` end to end on a tiny dataset."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from navfuse.cli import app

from conftest import make_u1652


def test_cvgl_train_then_eval_writes_checkpoint_plot_and_metrics(tmp_path):
    root = make_u1652(tmp_path / "d", n_classes=4, drones=1, distractors=1)
    runner = CliRunner()
    run = tmp_path / "run"
    res = runner.invoke(app, ["cvgl", "train", "--data", str(root), "--out", str(run), "--dataset", "university1652",
                              "--preset", "tiny", "--epochs", "2", "--batch-size", "4", "--threads", "1",
                              "--eval-split", "test"])
    assert res.exit_code == 0, res.output
    assert "epoch 2: test drone→satellite R@1" in res.output
    assert (run / "last.pt").is_file() and (run / "loss.png").is_file()
    res = runner.invoke(app, ["cvgl", "eval", "--checkpoint", str(run / "last.pt"), "--data", str(root),
                              "--dataset", "university1652", "--preset", "tiny", "--threads", "1",
                              "--out", str(tmp_path / "m.json"), "--plot", str(tmp_path / "cmc.png")])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "cmc.png").stat().st_size > 1000
    metrics = json.loads((tmp_path / "m.json").read_text())["results"]["test"]
    assert metrics["counts"]["gallery_satellite"] == 5
    assert 0.0 <= metrics["drone_to_satellite"]["AP"] <= 1.0



def test_cvgl_train_depth_detrend_flag_is_stored_in_the_checkpoint_and_used_by_eval(tmp_path):
    import torch

    from mgs2net.model.presets import get_preset

    assert get_preset("tiny")[0].depth_detrend is False
    root = make_u1652(tmp_path / "d", n_classes=4, drones=1, distractors=1)
    runner = CliRunner()
    run = tmp_path / "run"
    res = runner.invoke(app, ["cvgl", "train", "--data", str(root), "--out", str(run), "--dataset", "university1652",
                              "--preset", "tiny", "--epochs", "1", "--batch-size", "4", "--threads", "1",
                              "--depth-detrend"])
    assert res.exit_code == 0, res.output
    assert torch.load(run / "last.pt", weights_only=True)["model_config"]["depth_detrend"] is True
    res = runner.invoke(app, ["cvgl", "eval", "--checkpoint", str(run / "last.pt"), "--data", str(root),
                              "--dataset", "university1652", "--preset", "tiny", "--threads", "1"])
    assert res.exit_code == 0, res.output

def test_cvgl_eval_rejects_checkpoint_of_another_preset(tmp_path):
    root = make_u1652(tmp_path / "d", n_classes=4, drones=1)
    runner = CliRunner()
    runner.invoke(app, ["cvgl", "train", "--data", str(root), "--out", str(tmp_path / "run"), "--dataset",
                        "university1652", "--preset", "tiny", "--epochs", "1", "--batch-size", "4", "--threads", "1"])
    res = runner.invoke(app, ["cvgl", "eval", "--checkpoint", str(tmp_path / "run" / "last.pt"), "--data", str(root),
                              "--dataset", "university1652", "--preset", "cpu"])
    assert res.exit_code != 0
    assert "of preset 'tiny', expected 'cpu'" in str(res.exception)


def test_cvgl_params_reports_counts_as_json():
    res = CliRunner().invoke(app, ["cvgl", "params", "--presets", "tiny", "--json"])
    assert res.exit_code == 0, res.output
    report = json.loads(res.output)[0]
    assert report["total"] == sum(m["total"] for m in report["modules"].values())
    assert report["descriptor_dim"] == 16 + 8 * 8


def test_cvgl_index_builds_gallery_of_georeferenced_tiles(tmp_path):
    from mgs2net.index import GalleryIndex

    root = make_u1652(tmp_path / "d", n_classes=3, drones=1, distractors=1)
    geo = {"centre": {"lat_deg": 60.0, "lon_deg": 25.0}, "gsd_m": 1.25, "width": 128, "height": 128}
    for tile in (root / "test" / "gallery_satellite").glob("*/*.jpg"):
        tile.with_suffix(".json").write_text(json.dumps(geo))
    runner = CliRunner()
    runner.invoke(app, ["cvgl", "train", "--data", str(root), "--out", str(tmp_path / "run"), "--dataset",
                        "university1652", "--preset", "tiny", "--epochs", "1", "--batch-size", "3", "--threads", "1"])
    res = runner.invoke(app, ["cvgl", "index", "--checkpoint", str(tmp_path / "run" / "last.pt"), "--data", str(root),
                              "--out", str(tmp_path / "g.npz"), "--threads", "1"])
    assert res.exit_code == 0, res.output
    gallery = GalleryIndex.load(tmp_path / "g.npz")
    assert gallery.keys == ["1001", "1002", "1003", "1004"]
    tiles = json.loads((tmp_path / "g.tiles.json").read_text())
    assert tiles["1004"]["width_m"] == 160.0


def test_cvgl_calibrate_fits_and_scores_the_fix_confidence(tmp_path):
    from mgs2net.calibration import ConfidenceCalibration

    root = make_u1652(tmp_path / "d", n_classes=4, drones=2, distractors=1)
    runner = CliRunner()
    runner.invoke(app, ["cvgl", "train", "--data", str(root), "--out", str(tmp_path / "run"), "--dataset",
                        "university1652", "--preset", "tiny", "--epochs", "1", "--batch-size", "4", "--threads", "1"])
    res = runner.invoke(app, ["cvgl", "calibrate", "--checkpoint", str(tmp_path / "run" / "last.pt"), "--data", str(root),
                              "--dataset", "university1652", "--split", "test", "--out", str(tmp_path / "cal.json"),
                              "--plot", str(tmp_path / "rel.png"), "--threads", "1"])
    assert res.exit_code == 0, res.output
    assert "calibrated" in res.output and "ECE" in res.output
    cal = ConfidenceCalibration.load(tmp_path / "cal.json")
    assert cal.n_samples == 8  # 4 classes × 2 drone views
    assert all(0.0 <= p <= 1.0 for p in cal.probabilities)
    assert (tmp_path / "rel.png").stat().st_size > 5000
