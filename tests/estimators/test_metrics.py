"""Metrics: χ² band, NEES, time since fix, gating scores, evo ATE/RPE on known offsets."""

from __future__ import annotations

import numpy as np
import pytest

from navfuse import metrics as M
from navfuse.records import AidStatus, Fix, FixProvenance
from navfuse.runner import Trajectory


def test_nees_band_is_the_two_sided_95_percent_chi2_3_interval():
    assert M.nees_band() == pytest.approx((0.2158, 9.3484), abs=1e-3)


def test_position_nees_of_a_one_sigma_error_per_axis_is_three():
    cov = np.tile(np.diag([4.0, 9.0, 1.0] + [1.0] * 12), (2, 1, 1))
    nees = M.position_nees(np.array([[2.0, 3.0, 1.0], [0.0, 0.0, 0.0]]), np.zeros((2, 3)), cov)
    assert nees == pytest.approx([3.0, 0.0])


def test_time_since_fix_counts_from_the_last_accepted_fix_or_the_denial():
    t = np.array([60.0, 61.0, 65.0, 70.0])
    since = M.time_since_fix(t, np.array([62.0, 64.0]), t_from=60.0)
    assert since == pytest.approx([0.0, 1.0, 1.0, 6.0])


def _status(t, fused):
    z = np.zeros(2)
    return AidStatus(t, "fix", z, z, z, z, 0.5, fused)


def _fix(t, outlier):
    return Fix(t, t, 60.0, 25.0, np.eye(2), 0.5, FixProvenance("parametric", truth_outlier=outlier))


def test_gating_scores_match_fixes_to_decisions_by_validity_time():
    fixes = [_fix(1.0, True), _fix(2.0, True), _fix(3.0, False), _fix(4.0, False), _fix(5.0, False), _fix(6.0, False)]
    log = [_status(1.0, False), _status(2.0, True), _status(3.0, True), _status(4.0, True), _status(5.0, True),
           _status(6.0, False)]
    g = M.gating_scores(fixes, log)
    assert (g["outlier_rejection_rate"], g["inlier_acceptance_rate"]) == (0.5, 0.75)


def _line(offset):
    t = np.arange(0.0, 100.0, 0.5)
    p = np.stack([20.0 * t, np.zeros_like(t), np.full_like(t, -200.0)], 1) + offset
    q = np.tile([1.0, 0.0, 0.0, 0.0], (len(t), 1))
    return Trajectory(t, p, np.zeros_like(p), q, np.zeros((len(t), 15, 15)))


def test_evo_ate_of_a_constant_3_4_m_offset_is_5_m_and_rpe_zero():
    out = M.evo_ate_rpe(_line(np.array([3.0, 4.0, 0.0])), _line(np.zeros(3)))
    assert out["ate_rmse_m"] == pytest.approx(5.0, abs=1e-9)
    assert out["rpe_rmse_m"] == pytest.approx(0.0, abs=1e-9)


def test_drift_distance_is_the_horizontal_path_length():
    assert M.distance_flown(_line(np.zeros(3)).p_ned) == pytest.approx(20.0 * 99.5)
