"""The notebooks run: every code cell, in order, in one namespace (no Jupyter needed), and they
reproduce the benchmarks' numbers for the same seed."""

from __future__ import annotations

import json
import os
from pathlib import Path

import matplotlib
import pytest

ROOT = Path(__file__).resolve().parents[1]


def run_notebook(path: Path, cwd: Path) -> dict:
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    nb = json.loads(path.read_text())
    assert nb["nbformat"] == 4
    namespace: dict = {"__name__": "__main__"}
    old = Path.cwd()
    os.chdir(cwd)
    try:
        for i, cell in enumerate(nb["cells"]):
            if cell["cell_type"] == "code":
                exec(compile("".join(cell["source"]), f"{path.name}[cell {i}]", "exec"), namespace)
    finally:
        os.chdir(old)
        plt.close("all")
    namespace["__cwd__"] = cwd
    return namespace


@pytest.fixture(scope="module")
def study_notebook(tmp_path_factory):
    return run_notebook(ROOT / "notebooks" / "gnss_denied_study.ipynb", tmp_path_factory.mktemp("nb"))


def test_study_notebook_reproduces_the_fusion_benchmark_for_its_seed(study_notebook):
    ns = study_notebook
    recorded = json.loads((ROOT / "docs" / "results" / "fusion.json").read_text())["backends"]
    for backend in ("eskf", "gtsam"):
        row = next(r for r in recorded[backend]["per_seed"] if r["seed"] == ns["SEED"])
        got = ns["metrics"][backend]
        assert got["fused"]["horizontal_rmse_m"] == pytest.approx(row["horizontal_rmse_m"], abs=1e-6)
        assert got["gating"]["outlier_rejection_rate"] == pytest.approx(row["outlier_rejection_rate"])


def test_study_notebook_writes_the_study_files_and_its_sweep_grows_with_the_dropouts(study_notebook):
    ns = study_notebook
    for name in ("report", "errors_png", "fused_tum", "aid_log"):
        assert (ns["__cwd__"] / ns["paths"][name]).stat().st_size > 0, name
    rmse = ns["rmse"]
    assert ns["dropout_lengths"] == [0.0, 30.0, 60.0, 120.0]
    assert rmse[0] < rmse[2] < rmse[3]  # longer dropouts, larger error (60 s is the acceptance point)
    assert rmse[2] == pytest.approx(ns["metrics"]["eskf"]["fused"]["horizontal_rmse_m"], abs=1e-9)
