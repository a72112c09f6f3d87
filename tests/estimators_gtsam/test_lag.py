"""The smoother lag follows the velocity aid: 5 s while odometry is fused, 20 s without it when
``EstimatorConfig.smoother_lag_without_odometry_s`` is 20 (the factor-graph module doc, "Lag")."""

from __future__ import annotations

import numpy as np

from estimators_gtsam.replay import initialize_from_truth, replay, truth_fixes


def _oldest_key_age_s(est) -> float:
    return est._t_imu - min(est._smoother.timestamps().values())


def test_with_odometry_the_lag_is_5_s_and_the_estimates_are_those_of_the_fixed_5_s_lag(flight_120s, make_estimator):
    """Odometry from the first second: the lag switches once, to 5 s, before any key is old enough
    to leave the window, so the smoother is the plain 5 s one — estimates equal bit for bit to
    those of a smoother built without the longer lag (``smoother_lag_without_odometry_s=None``)."""
    log = flight_120s
    fixes = [f for f in truth_fixes(log, every_s=1.0) if f.t < 15.0]
    adaptive, fixed = make_estimator(log, smoother_lag_without_odometry_s=20.0), make_estimator(log)
    for est in (adaptive, fixed):
        initialize_from_truth(est, log)
        replay(est, log, fixes, until_s=15.0)
    assert adaptive.smoother_lag_s == 5.0 and adaptive.lag_changes == 1 and fixed.lag_changes == 0
    a, b = adaptive.estimate(), fixed.estimate()
    np.testing.assert_array_equal(a.p_ned, b.p_ned)
    np.testing.assert_array_equal(a.cov, b.cov)
    assert _oldest_key_age_s(adaptive) < 6.5  # 5 s lag + the 1 s expiry batches


def test_without_odometry_the_smoother_keeps_20_s(flight_120s, make_estimator):
    """Baro and fixes only: the window spans 20 s (keys up to 20 s + the 1 s batch old), not 5 s."""
    log = flight_120s
    est = make_estimator(log, smoother_lag_without_odometry_s=20.0)
    initialize_from_truth(est, log)
    replay(est, log, truth_fixes(log, every_s=1.0), aids=("baro",), until_s=25.0)
    assert est.smoother_lag_s == 20.0 and est.lag_changes == 0
    assert 19.0 < _oldest_key_age_s(est) < 21.5
