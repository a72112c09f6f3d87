"""The factor graph's vertical channel without a height source: horizontal fixes must not
move it beyond what the geometry says (``FactorGraphEstimator._reanchor``).

The case is seed 4 of ``benchmarks/reacquisition.py`` (consumer IMU, fixes only at 0.2 Hz,
no baro, heading or odometry; ≈ 20 s of CPU). After its 222–282 s dropout the down σ is
3.6–3.7 km at 355–381 s while the aircraft turns at up to 30° of bank; the fixes at 360,
365, 370 and 375 s carry 5–25 m innovations. Measured on this data:

* before the re-anchoring, those four fixes moved the smoother's down position by +4.7 km
  (1.87 → 6.53 km of error) and left the down velocity 58.5 m/s off at σ 25.7 m/s at
  400 s (2.3σ); right after the fix at 360 s the reported north σ rose from 6.5 to 24.9 m —
  a horizontal fix that *widened* the horizontal covariance, the marginal mapped through
  the wrong tangent;
* the ESKF on the same data moves its down position by +0.64 km over those fixes and ends
  0.86σ off in down velocity at 400 s;
* with the re-anchoring: +1.2 km, 1.1σ, and no fix widens the horizontal σ.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest


def _bench():
    path = Path(__file__).resolve().parents[2] / "benchmarks" / "reacquisition.py"
    spec = importlib.util.spec_from_file_location("reacquisition_bench", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def seed4_run():
    from navfuse.runner import run_study

    bench = _bench()
    flight = bench.fly(4, "consumer")
    dropout = bench.dropout_for(flight, 5.0)
    assert dropout == (222.0, 282.0)
    return run_study(bench.study_config(4, "gtsam", dropout), flight_log=flight)


def test_horizontal_fixes_in_a_turn_leave_the_unobserved_vertical_where_the_geometry_puts_it(seed4_run):
    f, tr = seed4_run.fused, seed4_run.truth
    e_d = f.p_ned[:, 2] - tr.p_ned[:, 2]
    t = f.t
    i0, i1 = int(np.searchsorted(t, 357.0)), int(np.searchsorted(t, 381.0))
    assert np.sqrt(f.cov[i0, 2, 2]) > 3000.0  # the vertical is unobserved here: σ_down > 3 km
    assert abs(e_d[i1] - e_d[i0]) < 2000.0  # before: +4.7 km over the four fixes; the ESKF +0.64 km
    k = int(np.searchsorted(t, 400.0))
    z_vd = abs(f.v_ned[k, 2] - tr.v_ned[k, 2]) / np.sqrt(f.cov[k, 5, 5])
    assert z_vd < 2.0  # before: 2.3σ; the ESKF 0.86σ


def test_a_horizontal_fix_never_widens_the_horizontal_covariance(seed4_run):
    """Every fused fix of 300–400 s: the horizontal σ right after its update is not above the
    one right before (before the marginal was mapped from its own tangent: 6.5 → 24.9 m at 360 s)."""
    f = seed4_run.fused
    sigma_h = np.sqrt(f.cov[:, 0, 0] + f.cov[:, 1, 1])
    fused = [a for a in seed4_run.aid_log if a.source == "fix" and a.fused and 300.0 <= a.t <= 400.0 and a.reason == ""]
    assert len(fused) >= 10
    for a in fused:
        arrival = a.t + 0.3
        before = int(np.searchsorted(f.t, arrival)) - 1  # the estimate's last sample before the fix arrives
        after = int(np.searchsorted(f.t, arrival + 0.2))  # after the keyframe update that adds it
        growth = sigma_h[before] * 1.05  # ≤ 0.3 s of IMU propagation between the samples
        assert sigma_h[after] <= growth, (a.t, sigma_h[before], sigma_h[after])


def test_reanchoring_keeps_the_state_its_covariance_and_the_past_inside_the_lag(flight_120s, make_estimator):
    """On the ideal-IMU analytic flight with 1 Hz exact fixes: re-anchoring at 20 s keeps the
    estimate and its 15×15 covariance (to 1e-9 relative: the restart's prior is that
    marginal), ``estimate_at`` 0.5–3 s back still answers from the window before it (within
    0.1 m of the truth then; the estimate now is 30 m/s × Δt away), and tracking goes on (< 0.5 m at 40 s)."""
    from estimators_gtsam.replay import initialize_from_truth, replay, truth_fixes

    log = flight_120s
    est = make_estimator(log)
    initialize_from_truth(est, log)
    fixes = truth_fixes(log)
    replay(est, log, fixes, until_s=20.0)
    before = est.estimate()
    est._reanchor()
    after = est.estimate()
    assert est.reanchors == 1
    assert np.array_equal(after.p_ned, before.p_ned) and np.array_equal(after.q_nb, before.q_nb)
    assert np.max(np.abs(after.cov - before.cov)) <= 1e-9 * np.max(np.abs(before.cov))
    t_truth = log.truth["t"]
    for back_s in (0.5, 1.26, 3.0):
        i = int(np.searchsorted(t_truth, before.t - back_s))
        at = est.estimate_at(float(t_truth[i]))
        assert np.linalg.norm(at.p_ned - log.truth["p_ned"][i]) < 0.1
    start = int(np.searchsorted(log.imu["t"], before.t, side="right"))
    replay(est, log, [f for f in fixes if f.t > before.t], until_s=40.0, start_index=start)
    i = int(np.searchsorted(t_truth, est.estimate().t))
    assert np.hypot(*(est.estimate().p_ned[:2] - log.truth["p_ned"][i][:2])) < 0.5
