"""The factor graph's block IMU path (`feed_imu_rows`, the runners' hot loop) gives what one
`feed_imu(ImuSample)` per sample gives, to the bit: the same preintegration, keyframes, fused fixes,
estimate and counters, with bad samples in the block and with fixes held for a consensus."""

from __future__ import annotations

import numpy as np

from estimators_gtsam.replay import initialize_from_truth, truth_fixes
from navfuse.records import ImuSample


def _rows(log):
    return np.column_stack([log.imu["t"], log.imu["f_b"], log.imu["omega_b"]]).tolist()


def _with_bad_samples(rows):
    rows = [list(r) for r in rows]
    rows[205][2] = float("nan")  # a non-finite specific force
    rows[410][6] = float("inf")  # a non-finite rate
    rows.insert(600, list(rows[599]))  # a duplicate time
    back = list(rows[900])
    back[0] -= 0.5
    rows.insert(901, back)  # a sample from the past
    return rows


def _run(log, make_estimator, rows, block: bool, fixes, block_len: int = 37):
    est = make_estimator(log)
    initialize_from_truth(est, log)
    fix_at = {int(np.searchsorted([r[0] for r in rows], f.t_arrival)): f for f in fixes}
    k = 1
    while k < len(rows):
        j = min(k + block_len, len(rows))
        j = min([j] + [i + 1 for i in fix_at if k <= i < j])  # a block ends at the sample a fix arrives after
        if block:
            est.feed_imu_rows(rows, k, j)
        else:
            for r in rows[k:j]:
                est.feed_imu(ImuSample(r[0], tuple(r[1:4]), tuple(r[4:7])))
        if j - 1 in fix_at:
            est.feed_fix(fix_at[j - 1])
        k = j
    return est


def _same(a, b) -> None:
    ea, eb = a.estimate(), b.estimate()
    for name in ("p_ned", "v_ned", "q_nb", "b_a", "b_g", "cov", "omega_b"):
        assert np.asarray(getattr(ea, name)).tobytes() == np.asarray(getattr(eb, name)).tobytes(), name
    assert dict(a.counters) == dict(b.counters)
    assert len(a.update_times_s) == len(b.update_times_s)
    assert [(s.t, s.source, s.fused, s.test_ratio) for s in a.aid_log] == [(s.t, s.source, s.fused, s.test_ratio)
                                                                          for s in b.aid_log]


def test_block_path_equals_one_sample_at_a_time_with_fixes_and_bad_samples(flight_120s, make_estimator):
    log = flight_120s
    rows = _with_bad_samples(_rows(log))[: 200 * 12]  # 12 s: 120 keyframes, 12 fixes
    fixes = [f for f in truth_fixes(log) if f.t_arrival < 12.0]
    per_sample = _run(log, make_estimator, rows, False, fixes)
    block = _run(log, make_estimator, rows, True, fixes)
    _same(per_sample, block)
    assert per_sample.counters["imu_nonfinite"] == 2
    assert per_sample.counters["imu_time_duplicate"] == 1 and per_sample.counters["imu_time_backwards"] == 1
    assert len(block.update_times_s) >= 115 and sum(s.fused for s in block.aid_log if s.source == "fix") >= 10


def test_block_path_while_fixes_are_held_for_a_consensus(flight_120s, make_estimator):
    """After a long gap the first fixes are held for agreement (a tentative estimate runs beside the
    committed one); the block path then feeds each sample to both, as feed_imu does."""
    log = flight_120s
    rows = _rows(log)[: 200 * 40]
    fixes = [f for f in truth_fixes(log) if f.t_arrival < 5.0 or 25.0 < f.t_arrival < 40.0]  # a 20 s gap
    per_sample = _run(log, make_estimator, rows, False, fixes, block_len=53)
    block = _run(log, make_estimator, rows, True, fixes, block_len=53)
    _same(per_sample, block)


def test_block_path_with_the_position_dependent_gravity_correction(flight_120s):
    """Without ``gravity_mps2`` each keyframe adds a specific-force correction (gravity at the keyframe's
    position, ~1e-3 m/s²); the block path adds it in Python floats, the sample path in numpy: the same doubles."""
    from navfuse.estimators.base import EstimatorConfig
    from navfuse.estimators.factor_graph import FactorGraphEstimator

    def make(log):
        return FactorGraphEstimator(log.origin, EstimatorConfig(backend="gtsam", earth_rotation=False))

    log = flight_120s
    rows = _with_bad_samples(_rows(log))[: 200 * 6]
    fixes = [f for f in truth_fixes(log) if f.t_arrival < 6.0]
    per_sample = _run(log, make, rows, False, fixes)
    block = _run(log, make, rows, True, fixes)
    assert np.max(np.abs(block._gravity_correction_b)) > 1e-5  # the correction is in play
    _same(per_sample, block)
