"""Flat cost and memory inside the fixed lag (short version of benchmarks/gtsam_cost.py).

The cost is read from iSAM2's own work counts (variables re-eliminated, cliques in the Bayes
tree) after every keyframe update: those are deterministic, whereas wall time on a shared 2-core
VM swings by ±25 % between minutes and cannot tell a growing graph from a slower window.
"""

from __future__ import annotations

import numpy as np

from estimators_gtsam.replay import initialize_from_truth, replay, truth_fixes


def test_update_cost_and_graph_size_stay_flat(flight_120s, make_estimator):
    log = flight_120s
    est = make_estimator(log)
    initialize_from_truth(est, log)
    sizes, work = {}, []

    def record(i):
        if len(est.update_times_s) != len(work):  # a keyframe update just ran
            result = est._smoother.getISAM2Result()
            work.append((result.getVariablesReeliminated(), result.getCliques()))
        if i % 6000 == 0:  # every 30 s at 200 Hz
            sizes[i // 200] = (est._smoother.getFactors().nrFactors(), len(est._smoother.timestamps()))

    replay(est, log, truth_fixes(log), on_step=record)
    assert sorted(sizes) == [30, 60, 90, 120]
    assert len({n for n, _ in sizes.values()}) == 1  # same number of factors at 30, 60, 90, 120 s
    assert len({n for _, n in sizes.values()}) == 1  # and of variables
    work = np.asarray(work, dtype=float)
    assert len(work) == 1200  # one update per 0.1 s keyframe
    early, late = work[100:600].mean(axis=0), work[700:1200].mean(axis=0)  # 10–60 s vs 70–120 s
    assert early[0] > 5 and early[1] > 50  # the counts are live, not zeros
    assert late[0] < 1.1 * early[0]  # variables re-eliminated per update
    assert late[1] < 1.1 * early[1]  # cliques in the Bayes tree
    # ms of the thread's CPU per update, at 10 Hz keyframes. Wall time counts whatever else the 2 cores run: the
    # median was 20 ms in a full suite beside two flights and a training; 1.5 ms CPU (1.5 wall) alone, 3.3 ms CPU
    # (7.1 wall) beside three busy loops and a training
    assert len(est.update_cpu_s) == len(est.update_times_s)
    assert np.median(np.asarray(est.update_cpu_s[700:1200]) * 1e3) < 10.0
