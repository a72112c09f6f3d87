"""Confidence calibration: margin → P(top-1 right), scored with reliability / ECE."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import beta

from mgs2net.calibration import ConfidenceCalibration, plot_reliability, reliability

BASE_RATE = 0.6  # share of queries whose top-1 tile is right
RIGHT, WRONG = beta(4.0, 2.0, scale=0.3), beta(1.5, 5.0, scale=0.3)  # margin s1 - s2 of right / wrong top-1s


def _queries(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    right = rng.random(n) < BASE_RATE
    margin = np.where(right, RIGHT.rvs(n, random_state=rng), WRONG.rvs(n, random_state=rng))
    return margin, right


def _posterior(m):
    a, b = BASE_RATE * RIGHT.pdf(m), (1 - BASE_RATE) * WRONG.pdf(m)
    return a / (a + b)


def test_fitted_calibration_matches_the_true_posterior_and_beats_the_raw_score():
    cal = ConfidenceCalibration.fit(*_queries(4000, seed=0))
    for m in (0.04, 0.08, 0.12, 0.16, 0.2):
        assert abs(cal(m) - _posterior(m)) < 0.07, m
    margin, right = _queries(40_000, seed=1)  # held out
    calibrated = reliability(cal(margin), right)
    raw = reliability(np.clip(margin / 0.1, 0.0, 1.0), right)  # the localizer's uncalibrated score
    assert calibrated["ece"] < 0.02 < 0.10 < raw["ece"]
    assert calibrated["brier"] < raw["brier"]
    # measured: ECE 0.009 (raw 0.234); worst bin with > 500 queries off by 0.083 (an isotonic step of the 4000-query fit)
    assert all(abs(b["accuracy"] - b["mean_confidence"]) < 0.1 for b in calibrated["bins"] if b["count"] > 500)


def test_calibration_is_monotone_bounded_and_round_trips(tmp_path):
    cal = ConfidenceCalibration.fit(*_queries(2000, seed=2))
    grid = np.linspace(-0.1, 0.5, 200)
    p = cal(grid)
    assert np.all(np.diff(p) >= 0) and p.min() >= 0.0 and p.max() <= 1.0
    cal.save(tmp_path / "cal.json")
    again = ConfidenceCalibration.load(tmp_path / "cal.json")
    assert again == cal and np.array_equal(again(grid), p)


def test_bad_calibration_input_is_refused_with_a_reason(tmp_path):
    with pytest.raises(ValueError, match="3 margins but 2 outcomes"):
        ConfidenceCalibration.fit([0.1, 0.2, 0.3], [1, 0])
    with pytest.raises(ValueError, match="not finite"):
        ConfidenceCalibration.fit([0.1, np.nan], [1, 0])
    with pytest.raises(ValueError, match="0/1"):
        ConfidenceCalibration.fit([0.1, 0.2], [1, 2])
    (tmp_path / "x.json").write_text('{"kind": "something else"}')
    with pytest.raises(ValueError, match="not a navfuse confidence calibration"):
        ConfidenceCalibration.load(tmp_path / "x.json")
    with pytest.raises(ValueError, match="cannot read"):
        ConfidenceCalibration.load(tmp_path / "missing.json")


def test_reliability_diagram_is_written(tmp_path):
    margin, right = _queries(3000, seed=3)
    cal = ConfidenceCalibration.fit(margin, right)
    out = plot_reliability({"raw": reliability(np.clip(margin / 0.1, 0, 1), right),
                            "calibrated": reliability(cal(margin), right)}, tmp_path / "rel.png")
    assert out.stat().st_size > 5000
