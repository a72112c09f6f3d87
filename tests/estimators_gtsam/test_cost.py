"""Flat cost and memory inside the fixed lag (short version of benchmarks/gtsam_cost.py)."""

from __future__ import annotations

import numpy as np

from estimators_gtsam.replay import initialize_from_truth, replay, truth_fixes


def test_update_cost_and_graph_size_stay_flat(flight_120s, make_estimator):
    log = flight_120s
    est = make_estimator(log)
    initialize_from_truth(est, log)
    sizes = {}

    def record(i):
        if i % 6000 == 0:  # every 30 s at 200 Hz
            sizes[i // 200] = (est._smoother.getFactors().nrFactors(), len(est._smoother.timestamps()))

    replay(est, log, truth_fixes(log), on_step=record)
    assert sorted(sizes) == [30, 60, 90, 120]
    assert len({n for n, _ in sizes.values()}) == 1  # same number of factors at 30, 60, 90, 120 s
    assert len({n for _, n in sizes.values()}) == 1  # and of variables
    update_ms = np.asarray(est.update_times_s) * 1e3
    early, late = np.median(update_ms[100:600]), np.median(update_ms[700:1200])  # 10–60 s vs 70–120 s
    assert late < 1.5 * early
    assert late < 10.0  # ms, at 10 Hz keyframes (shared 2-core CPU)
