"""Reading the smoother's joint marginal and the kept estimate: the same doubles as the plain forms."""

from __future__ import annotations

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, V, X

from estimators_gtsam.replay import initialize_from_truth, replay, truth_fixes
from navfuse.estimators.factor_graph import SENSOR_BIAS_SYMBOL, _joint_matrix
from navfuse.records import ImuSample


def _blocks(joint, keys) -> np.ndarray:
    """The joint marginal assembled block by block (``JointMarginal.at``), as np.block does."""
    return np.block([[np.atleast_2d(joint.at(a, b)) for b in keys] for a in keys])


def test_joint_matrix_is_the_blocks_in_query_order(flight_120s, make_estimator):
    """Keys asked in the order X, V, B, baro bias, heading bias — not GTSAM's sorted key order (b < h < v
    < x < z) — come back in that order, every double equal to the block-by-block matrix."""
    log = flight_120s
    est = make_estimator(log)
    initialize_from_truth(est, log)
    replay(est, log, truth_fixes(log)[:8], until_s=8.0)
    k = est._key_index
    keys = [X(k), V(k), B(k), *(symbol(est._segment) for symbol in SENSOR_BIAS_SYMBOL.values())]
    assert keys != sorted(keys)
    joint = est._smoother.getISAM2().jointMarginalCovariance(keys)
    full = _joint_matrix(joint, keys)
    assert full.shape == (17, 17)
    assert full.tobytes() == _blocks(joint, keys).tobytes()
    assert full[9:15, 9:15].tobytes() == np.atleast_2d(joint.at(B(k), B(k))).tobytes()  # the IMU bias where asked


def test_kept_estimate_is_the_propagated_state_and_a_fresh_copy(flight_120s, make_estimator):
    """estimate() asked again before the state changes gives the same doubles as computing it, in new
    arrays (a caller that writes into one does not change the next); an IMU sample moves it on."""
    log = flight_120s
    est = make_estimator(log)
    initialize_from_truth(est, log)
    replay(est, log, truth_fixes(log)[:4], until_s=4.03)
    first = est.estimate()
    fresh = est._propagated_estimate()
    first.p_ned[:] = 0.0
    first.cov[:] = 0.0
    again = est.estimate()
    for name in ("p_ned", "v_ned", "q_nb", "b_a", "b_g", "cov", "omega_b"):
        assert getattr(again, name).tobytes() == getattr(fresh, name).tobytes(), name
    i = int(np.searchsorted(log.imu["t"], est.estimate().t, side="right"))
    est.feed_imu(ImuSample(float(log.imu["t"][i]), tuple(log.imu["f_b"][i]), tuple(log.imu["omega_b"][i])))
    moved = est.estimate()
    assert moved.t == float(log.imu["t"][i]) > again.t
    assert moved.cov.tobytes() == est._propagated_estimate().cov.tobytes()
