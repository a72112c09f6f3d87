"""The sweep points of ``benchmarks/fusion_sensitivity.py``: one parameter changed at a time."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from navfuse.runner import acceptance_fixes

_spec = importlib.util.spec_from_file_location(
    "fusion_sensitivity", Path(__file__).resolve().parents[2] / "benchmarks" / "fusion_sensitivity.py")
sweep = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(sweep)


def test_each_point_changes_only_its_parameter():
    base = acceptance_fixes().model_dump()
    for parameter, value, field, expected in [
        ("sigma_m", 10.0, "sigma_m", 10.0),
        ("rate_hz", 0.2, "rate_hz", 0.2),
        ("outlier_probability", 0.3, "outlier_probability", 0.3),
        ("latency_s", 1.0, "latency_s", 1.0),
        ("dropout_s", 120.0, "dropouts", [(200.0, 320.0), (400.0, 520.0)]),
        ("dropout_s", 0.0, "dropouts", []),
    ]:
        changed = sweep.fix_config(parameter, value).model_dump()
        assert changed[field] == expected
        assert {k: v for k, v in changed.items() if k != field} == {k: v for k, v in base.items() if k != field}
    with pytest.raises(ValueError, match="unknown sweep parameter"):
        sweep.fix_config("confidence", 0.5)


def test_acceptance_point_runs_once_per_backend_and_seed():
    sweeps = sweep.DEFAULT_SWEEPS
    assert all(sweep.acceptance_value(p) in values for p, values in sweeps.items())
    tasks = sweep._tasks(sweeps, seeds=[1, 2], backends=["eskf", "gtsam"])
    points = 1 + sum(len(v) - 1 for v in sweeps.values())  # 15
    assert len(tasks) == points * 2 * 2 == 60
    assert sum(t[2] == "acceptance" for t in tasks) == 4
    assert len(set(tasks)) == len(tasks)
