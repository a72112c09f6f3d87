"""The CVGL fix calibrations: the registration-aware one (margin + registration → P(fix
right)) against a known generating model, monotone in the margin; the bundle that holds
both with its default, saved and reloaded; bad files refused with the file named."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mgs2net.calibration import (ConfidenceCalibration, FixCalibration, RegistrationAwareCalibration,
                                 load_confidence_calibration)

# the generating model, written down: logit P(right) = 20·margin + 12·(score − 0.45) + 8·sharpness − 1
TRUE_W, TRUE_B = np.array([20.0, 12.0, 8.0]), -1.0 - 12.0 * 0.45


def _fixes(n: int, seed: int):
    rng = np.random.default_rng(seed)
    margin = rng.uniform(0.0, 0.15, n)
    score = rng.uniform(0.25, 0.75, n)
    sharp = rng.uniform(0.0, 0.25, n)
    p = 1.0 / (1.0 + np.exp(-(np.stack([margin, score, sharp], 1) @ TRUE_W + TRUE_B)))
    return margin, score, sharp, rng.random(n) < p, p


def test_registration_aware_calibration_recovers_the_generating_probabilities():
    margin, score, sharp, right, _ = _fixes(6000, seed=0)
    cal = RegistrationAwareCalibration.fit(margin, score, sharp, right)
    m2, s2, h2, _, p_true = _fixes(2000, seed=1)
    p = cal.probability(m2, s2, h2)
    assert np.mean(np.abs(p - p_true)) < 0.05
    # the registration carries information the margin alone does not have
    margin_only = ConfidenceCalibration.fit(margin, right)
    assert np.mean(np.abs(margin_only(m2) - p_true)) > 2 * np.mean(np.abs(p - p_true))


def test_registration_aware_confidence_is_monotone_in_the_margin_even_when_the_data_say_otherwise():
    margin, score, sharp, right, _ = _fixes(3000, seed=2)
    # reverse the margin's relation to correctness: its fitted weight must stay >= 0
    cal = RegistrationAwareCalibration.fit(-margin + 0.15, score, sharp, right)
    assert cal.weights[0] >= 0.0
    grid = np.linspace(-0.05, 0.3, 36)
    p = cal.probability(grid, np.full_like(grid, 0.5), np.full_like(grid, 0.1))
    assert np.all(np.diff(p) >= 0)


def test_fix_calibration_round_trips_and_names_its_default(tmp_path):
    margin, score, sharp, right, _ = _fixes(1000, seed=3)
    reg = RegistrationAwareCalibration.fit(margin, score, sharp, right, margin_kind="top2")
    bundle = FixCalibration(ConfidenceCalibration.fit(margin, right), reg, "with_registration", "top2", "abc123", "synthetic")
    path = bundle.save(tmp_path / "fix_cal.json")
    back = load_confidence_calibration(path)
    assert isinstance(back, FixCalibration) and back.default == "with_registration" and back.model_hash == "abc123"
    m2, s2, h2, _, _ = _fixes(50, seed=4)
    np.testing.assert_allclose(back.with_registration.probability(m2, s2, h2), reg.probability(m2, s2, h2))
    np.testing.assert_allclose(back.margin_only(m2), bundle.margin_only(m2))
    # single calibrations load through the same reader
    reg_path = tmp_path / "reg.json"
    reg_path.write_text(json.dumps(reg.to_dict()))
    assert isinstance(load_confidence_calibration(reg_path), RegistrationAwareCalibration)


def test_bad_calibration_files_are_refused_with_the_file_named(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"kind": "something_else"}))
    with pytest.raises(ValueError, match="bad.json.*something_else"):
        load_confidence_calibration(bad)
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="bad.json"):
        load_confidence_calibration(bad)
    cal = ConfidenceCalibration((0.0, 0.1), (0.1, 0.9), 10)
    with pytest.raises(ValueError, match="no registration-aware"):
        FixCalibration(cal, None, "with_registration", "top2")
    d = RegistrationAwareCalibration((1.0, 1.0, 1.0), 0.0, cal).to_dict()
    d["weights"] = [1.0, float("nan"), 1.0]
    bad.write_text(json.dumps(d))
    with pytest.raises(ValueError, match="bad.json.*finite"):
        load_confidence_calibration(bad)
