"""Parametric fix source: rate, dropouts, latency, outliers, confidence, σ, reproducibility."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from navfuse.aiding.fix import fix_position_ne
from navfuse.fixsources.parametric import ParametricFixConfig, ParametricFixSource

from conftest import ORIGIN


def _errors(fixes, log):
    true = np.stack([np.interp([f.t for f in fixes], log.truth["t"], log.truth["p_ned"][:, i]) for i in range(2)], 1)
    return np.array([fix_position_ne(f, ORIGIN) for f in fixes]) - true


def test_rate_dropouts_and_latency(turn_log):
    cfg = ParametricFixConfig(rate_hz=2.0, latency_s=0.3, dropouts=[(20.0, 50.0)], seed=1)
    fixes = ParametricFixSource(cfg).fixes(turn_log.truth, ORIGIN, 0.0, 100.0)
    assert len(fixes) == 200 - 60
    assert not any(20.0 <= f.t < 50.0 for f in fixes)
    assert all(abs(f.t_arrival - f.t - 0.3) < 1e-12 for f in fixes)


def test_per_axis_sigma_and_bias_statistics(turn_log):
    cfg = ParametricFixConfig(rate_hz=20.0, sigma_m=(2.0, 6.0), bias_ne_m=(3.0, -1.0), seed=2)
    err = _errors(ParametricFixSource(cfg).fixes(turn_log.truth, ORIGIN, 0.0, 120.0), turn_log)
    assert err.mean(axis=0) == pytest.approx([3.0, -1.0], abs=0.3)
    assert err.std(axis=0) == pytest.approx([2.0, 6.0], rel=0.08)


def test_outliers_have_the_configured_rate_distance_and_mostly_low_confidence(turn_log):
    cfg = ParametricFixConfig(rate_hz=20.0, outlier_probability=0.1, outlier_distance_m=(50.0, 300.0),
                              confidence_overlap=0.2, seed=3)
    fixes = ParametricFixSource(cfg).fixes(turn_log.truth, ORIGIN, 0.0, 120.0)
    outlier = np.array([f.provenance.truth_outlier for f in fixes])
    dist = np.hypot(*_errors(fixes, turn_log).T)
    conf = np.array([f.confidence for f in fixes])
    assert outlier.mean() == pytest.approx(0.1, abs=0.02)
    assert dist[outlier].min() >= 50.0 - 1e-6 and dist[outlier].max() <= 300.0 + 1e-6
    assert np.mean(conf[outlier] < 0.5) > 0.75 and np.mean(conf[~outlier] > 0.5) > 0.75
    assert conf[outlier].max() <= 0.6 + 1e-9 and conf[~outlier].min() >= 0.4 - 1e-9


def test_same_seed_same_fixes_other_seed_other_fixes(turn_log):
    a = ParametricFixSource(ParametricFixConfig(seed=4)).fixes(turn_log.truth, ORIGIN, 0.0, 30.0)
    b = ParametricFixSource(ParametricFixConfig(seed=4)).fixes(turn_log.truth, ORIGIN, 0.0, 30.0)
    c = ParametricFixSource(ParametricFixConfig(seed=5)).fixes(turn_log.truth, ORIGIN, 0.0, 30.0)
    assert [f.lat_deg for f in a] == [f.lat_deg for f in b]
    assert [f.lat_deg for f in a] != [f.lat_deg for f in c]


def test_invalid_config_names_the_field():
    with pytest.raises(ValidationError, match="outlier_distance_m"):
        ParametricFixConfig(outlier_distance_m=(300.0, 50.0))
    with pytest.raises(ValidationError, match="sigma_m"):
        ParametricFixConfig(sigma_m=-1.0)
