"""A 4-run campaign on a LocalCluster, interrupted after its first finished run and resumed."""

from __future__ import annotations

import pytest

from navfuse.campaign import design_points, planned_runs, run_campaign
from tests.closed_loop.campaign_spec import SPEC, check_table, finished


def test_grid_times_seeds_gives_four_distinct_runs(tmp_path):
    assert design_points(SPEC) == [{"fix_source.parametric.sigma_m": 2.0}, {"fix_source.parametric.sigma_m": 8.0}]
    runs = planned_runs(SPEC, tmp_path)
    assert len({r["id"] for r in runs}) == 4
    assert {(r["seed"], r["study"]["fix_source"]["parametric"]["sigma_m"]) for r in runs} == {(1, 2.0), (2, 2.0), (1, 8.0), (2, 8.0)}
    assert all(r["study"]["scenario"]["name"] == "helsinki-c172x-loop" for r in runs)  # the default scenario, inlined
    assert all(r["study"]["duration_s"] == 15.0 and r["study"]["seed"] == r["seed"] for r in runs)


def test_interrupted_campaign_resumes_without_rerunning_finished_runs(tmp_path):
    """Interrupted on one worker after its first result: the runs not started are never flown; the
    one already flying (if the worker had started the second) finishes and is kept."""
    def stop_after_first(row):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_campaign(SPEC, tmp_path, workers=1, on_result=stop_after_first)
    before = finished(tmp_path)
    assert 1 <= len(before) <= 2
    result = run_campaign(SPEC, tmp_path, workers=2)
    assert result["reused"] == len(before) and result["executed"] == 4 - len(before)
    after = finished(tmp_path)
    assert len(after) == 4
    assert all(after[k] == before[k] for k in before)  # finished runs were not written again
    check_table(tmp_path, result)
    again = run_campaign(SPEC, tmp_path)  # nothing left to run: no cluster is even started
    assert again["executed"] == 0 and again["reused"] == 4


def test_changed_study_is_flown_again_not_reused(tmp_path):
    """A run's id names its parameters and seed; the same folder under another override (here the
    flight's length) holds another flight, so it is flown again, and reused only when unchanged."""
    one = SPEC.model_copy(update={"seeds": [1], "grid": {"fix_source.parametric.sigma_m": [2.0]},
                                  "overrides": {"duration_s": 9.0}})
    first = run_campaign(one, tmp_path, workers=1)
    assert first["executed"] == 1
    same = run_campaign(one, tmp_path, workers=1)
    assert same["executed"] == 0 and same["reused"] == 1
    longer = run_campaign(one.model_copy(update={"overrides": {"duration_s": 10.0}}), tmp_path, workers=1)
    assert longer["executed"] == 1 and longer["reused"] == 0
    import json

    (run_dir,) = (tmp_path / "runs").iterdir()
    assert json.loads((run_dir / "metrics.json").read_text())["duration_s"] == 10.0


def test_a_local_cluster_that_closes_late_keeps_every_result(monkeypatch, caplog):
    """On a loaded machine a nanny can take longer than its timeout to end its worker process, and
    LocalCluster.close raises TimeoutError after every task finished: the results must still come."""
    import logging
    import operator

    from distributed import LocalCluster

    from navfuse.campaign import on_cluster

    real_close = LocalCluster.close

    def late_close(self, *args, **kwargs):
        real_close(self, *args, **kwargs)
        raise TimeoutError("nanny: worker process did not exit in time")

    monkeypatch.setattr(LocalCluster, "close", late_close)
    with caplog.at_level(logging.WARNING, logger="navfuse.campaign"):
        got = sorted(value for _, value, err in on_cluster(operator.mul, [(1, 1), (2, 2), (3, 3)], workers=1))
    assert got == [1, 4, 9]
    assert "did not close in time" in caplog.text
