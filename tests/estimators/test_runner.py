"""Study runner end to end on a short analytic flight, with metrics and the report files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from navfuse.estimators import create
from navfuse.estimators.base import EstimatorConfig
from navfuse.estimators.eskf import EskfEstimator
from navfuse.fixsources.parametric import ParametricFixConfig
from navfuse.metrics import study_metrics
from navfuse.runner import StudyConfig, run_study

from conftest import ORIGIN


@pytest.fixture(scope="module")
def study(turn_log):
    cfg = StudyConfig(
        estimator=EstimatorConfig(earth_rotation=False), gnss_denied_from_s=30.0,
        fixes=ParametricFixConfig(rate_hz=1.0, sigma_m=5.0, outlier_probability=0.1, latency_s=0.3,
                                  dropouts=[(60.0, 80.0)], seed=3),
    )
    return run_study(cfg, flight_log=turn_log)


def test_factory_builds_the_eskf_and_rejects_unknown_backends():
    assert isinstance(create(ORIGIN, EstimatorConfig(backend="eskf")), EskfEstimator)
    with pytest.raises(ValueError):
        EstimatorConfig(backend="kalman")


def test_study_records_estimates_at_10_hz_and_fused_beats_raw_fixes(study):
    m = study_metrics(study)
    assert np.median(np.diff(study.fused.t)) == pytest.approx(0.1, abs=1e-6)
    assert study.fused.cov.shape[1:] == (15, 15)
    assert m["fused"]["horizontal_rmse_m"] < 0.5 * m["fixes"]["inlier_horizontal_rmse_m"]
    assert m["gating"]["outlier_rejection_rate"] == 1.0


def test_predicted_horizontal_rms_is_the_covariance_over_the_denied_part(study):
    m = study_metrics(study)
    keep = study.fused.t >= study.denied_from_s
    expected = np.sqrt(np.mean(study.fused.cov[keep, 0, 0] + study.fused.cov[keep, 1, 1]))
    assert m["consistency"]["predicted_horizontal_rms_m"] == pytest.approx(expected)
    assert expected > 0.1  # fixes at 5 m cannot pin the estimate to decimetres


def test_gnss_fixes_stop_at_the_denial_and_post_denial_fixes_start_there(study):
    assert max(f.t for f in study.gnss_fixes) < 30.0
    assert min(f.t for f in study.fixes) >= 30.0
    assert not any(60.0 <= f.t < 80.0 for f in study.fixes)


def test_report_writes_json_and_plots(study, tmp_path):
    from navfuse.report import write_study

    paths = write_study(study, tmp_path)
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["metrics"]["fused"]["horizontal_rmse_m"] == pytest.approx(study_metrics(study)["fused"]["horizontal_rmse_m"])
    for name in ("trajectory.png", "errors.png", "nees.png", "fused.tum", "flight.npz"):
        assert (tmp_path / name).stat().st_size > 1000
    assert len(paths) >= 10


def test_initialising_from_the_first_fix_without_truth_converges(turn_log):
    cfg = StudyConfig(
        estimator=EstimatorConfig(earth_rotation=False), init="first_fix", gnss_denied_from_s=0.0,
        fixes=ParametricFixConfig(rate_hz=1.0, sigma_m=5.0, seed=4),
    )
    res = run_study(cfg, flight_log=turn_log)
    err = np.hypot(*(res.fused.p_ned[:, :2] - res.truth.p_ned[:, :2]).T)
    assert res.gnss_fixes == []
    assert err[0] > 0.5  # it did not start from the truth
    assert np.sqrt(np.mean(err[res.fused.t > 60.0] ** 2)) < 4.0


def test_fused_navigation_is_a_simulator_navigation_source(study):
    from sim.flight.guidance import NavigationSource

    from navfuse.runner import FusedNavigation

    est = create(ORIGIN, EstimatorConfig())
    est.initialize(0.0, np.array([1.0, 2.0, -3.0]), np.array([4.0, 0.0, 0.0]), np.array([1.0, 0, 0, 0]), np.eye(15))
    nav = FusedNavigation(est)
    p, v = nav.position_velocity(0.0)
    assert isinstance(nav, NavigationSource)
    assert np.allclose(p, [1.0, 2.0, -3.0]) and np.allclose(v, [4.0, 0.0, 0.0])


def test_fuse_command_writes_the_report_for_a_flight_log(turn_log, tmp_path):
    from typer.testing import CliRunner

    from navfuse.cli import app

    log_path = turn_log.save(tmp_path / "turn.npz")
    out = tmp_path / "out"
    res = CliRunner().invoke(app, ["fuse", "--log", str(log_path), "--out", str(out), "--denied-from", "30",
                                   "--no-odometry"])
    assert res.exit_code == 0, res.output
    report = json.loads((out / "report.json").read_text())
    assert report["config"]["use_odometry"] is False and report["config"]["gnss_denied_from_s"] == 30.0
    assert (out / "errors.png").exists()
