"""notebooks/cvgl_inspection.ipynb runs (every code cell, no Jupyter) and shows what it is about:
the true tile retrieved, the ground point registered, MGS-F masks in range, confidence monotone."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.test_notebooks import run_notebook

ROOT = Path(__file__).resolve().parents[2]


def test_cvgl_notebook_retrieves_and_registers_its_frames(tmp_path):
    from navfuse.commands.demo import cvgl_available

    ok, why = cvgl_available()
    if not ok:
        pytest.skip(why)
    ns = run_notebook(ROOT / "notebooks" / "cvgl_inspection.ipynb", tmp_path)
    # 400 m × 400 m of 200 m tiles at a 100 m stride: 3 × 3 tiles
    assert len(ns["gallery"]) == 9
    results = ns["results"]
    assert len(results) == len(ns["FRAMES"]) == 4
    for r, (n, e, _) in zip(results, ns["FRAMES"]):
        # a level nadir camera sees the point straight below it (hand geometry)
        assert np.hypot(r["truth_ground"][0] - n, r["truth_ground"][1] - e) < 1.0
        # the true tile (centre nearest that point) is among the candidates searched around the estimate
        assert r["true_tile"] in r["candidates"]
        assert r["outcome"].fix is not None
    # the registered ground point lies within 3 m of the truth on every frame (the map GSD is 0.78 m)
    assert len(ns["ground_errors"]) == 4 and max(ns["ground_errors"]) < 3.0
    # M_geo = (1 − M_edge)·gate·M_dom + μ·M_edge with gate, masks in [0, 1] and μ < 1: in [0, 1]
    assert len(ns["masks"]) == 4 and all(m.shape == (8, 8) and m.min() >= 0.0 and m.max() <= 1.0 for m in ns["masks"])
    # the margin-only calibrated confidence does not decrease with the margin (an isotonic map); the fix's
    # own confidence also weighs the registration, so it need not be monotone in the margin alone
    pairs = sorted((m, r["details"]["margin_confidence"]) for m, r in zip(ns["frame_margins"], results))
    assert all(b[1] >= a[1] for a, b in zip(pairs[:-1], pairs[1:]))
