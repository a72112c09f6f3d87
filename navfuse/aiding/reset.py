"""Re-acquisition: when a run of fix rejections means the *estimate* is off (both backends).

The autopilots' EKFs judge a failing position source in time, not in counts: PX4 EKF2
resets the horizontal position to GNSS once its fusion has failed for longer than
``EKF2_NOAID_TOUT``-style timeouts (``isTimedOut(time_last_fuse, reset_timeout_max)``), and
ArduPilot EKF3 declares ``posTimeout`` after ``gpsRetryTime`` ms without a passing
innovation test, then calls ``ResetPosition()`` at the next GNSS sample. A fix source with
outliers (CVGL: wrong matches 50–300 m off) needs one more test: a run of rejections is a
lost track only when the rejected fixes **agree with one another** — a single moving
position explains them — while disagreeing with the state. Scattered outliers never do.

The rule (:class:`FixResetRule`, configured by :class:`~navfuse.estimators.base.ResetConfig`):

* every gate-rejected fix since the last fused one is kept (innovation ``y_i`` m NE, its
  covariance ``R_i``, time ``t_i``), at most ``window_s`` seconds back;
* once the run spans ``min_span_s`` seconds, the innovations are fitted by the lowest-order
  polynomial in time that explains them — constant (a position offset), line (a velocity
  error too: dead-reckoning drift) or quadratic (an acceleration error: a tilt or yaw error
  turns specific force into horizontal acceleration, so the drift is quadratic) — each axis
  by weighted least squares. A fit explains them when its residual χ² (with each residual's
  covariance ``R_i + consistency_m²·I``: the dead-reckoning error is not exactly a
  polynomial) stays below the ``consistency_probability`` quantile for its degrees of freedom;
* outliers among the rejections are removed by consensus: the fit is repeated leaving out the
  worst-fitting fix while at least ``min_fixes`` remain and span ``min_span_s``;
* a consistent subset of ≥ ``min_fixes`` fixes gives a :class:`FixReset`: the polynomial's
  value and slope at the backend's time shift position and velocity, with the fit's
  covariance. A run of consistent rejections proves the covariance overconfident, and the
  drift's likely source is the attitude (a quadratic drift says so outright), so the backends
  also reopen the attitude and accelerometer-bias covariance to
  :class:`~navfuse.estimators.base.ResetConfig`'s floors for the next fixes to re-observe
  them — an honest covariance after the reset, not the ≈ fix σ of a position-only reset with
  tilt and yaw still off (measured on a 3° roll error believed to 0.05°: five resets in 45 s
  when only the position was reset, one when the attitude is reopened too).

The same consensus recovers a *diverged* estimator (:meth:`FixResetRule.observe_diverged`):
no gate can be trusted then, so the fixes must agree among themselves — never the next fix
alone, which may be an outlier.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from navfuse.aiding.gate import BA_IDX, TH_IDX
from navfuse.estimators.base import ResetConfig, chi2_threshold
from navfuse.records import AidStatus

#: The newest fixes of a run searched over all their pairs for a consensus (66 pairs at 12).
_MAX_SEARCH_FIXES = 12

#: Names of the polynomial orders, for the reset's detail.
_ORDER_NAME = {0: "offset", 1: "drift", 2: "quadratic drift"}


@dataclass(frozen=True)
class FixReset:
    """A due reset: ``shift_ne`` (m) to add to the position at ``t_ref``, ``R_ne`` (m²) its new
    covariance; ``shift_v_ne`` (m/s) to add to the velocity and ``R_v_ne`` (m²/s²) its
    covariance — zero and None when the velocity is kept; ``accel_ne`` (m/s², zero unless the
    drift was quadratic). ``reopen_attitude``: the backend widens attitude and
    accelerometer-bias covariances to the configured floors. A backend at time ``t`` shifts
    the position by :meth:`position_shift_at` and the velocity by :meth:`velocity_shift_at`."""

    shift_ne: np.ndarray
    R_ne: np.ndarray
    detail: str
    t_ref: float = 0.0
    shift_v_ne: np.ndarray = field(default_factory=lambda: np.zeros(2))
    R_v_ne: np.ndarray | None = None
    accel_ne: np.ndarray = field(default_factory=lambda: np.zeros(2))
    order: int = 0
    n_fixes: int = 0
    reopen_attitude: bool = False
    #: Times of validity of the fixes that agreed (s).
    fix_times: tuple[float, ...] = ()

    def position_shift_at(self, t: float) -> np.ndarray:
        dt = float(t) - self.t_ref
        return self.shift_ne + self.shift_v_ne * dt + 0.5 * self.accel_ne * dt * dt

    def velocity_shift_at(self, t: float) -> np.ndarray:
        return self.shift_v_ne + self.accel_ne * (float(t) - self.t_ref)


def reacquisition_due(gap_s: float, innovation_ne: np.ndarray, rule: ResetConfig) -> bool:
    """Whether a fix fused after ``gap_s`` seconds without fused fixes reopens the attitude.

    The first fix after a dropout corrects the position by the dead-reckoning drift. A drift
    beyond ``attitude_reopen_shift_m`` after at least ``reacquisition_gap_s`` says the sources
    of that drift — attitude (a 2° yaw error in a 2 m/s² turn drifts 120 m in 60 s) and
    accelerometer bias — were worse than the covariance claimed, or at least that the
    fix cannot tell; their covariance is reopened to the reset floors so the next fixes
    re-observe them, instead of a filter claiming ≈ fix σ with tilt and yaw still off.
    """
    return bool(gap_s >= rule.reacquisition_gap_s and float(np.hypot(*np.asarray(innovation_ne)[:2])) > rule.attitude_reopen_shift_m)


def consensus_hold_due(rule: ResetConfig, gap_s: float, fused_since_init: bool, S_ne: np.ndarray,
                       gate_threshold: float) -> bool:
    """Whether a fix is held for a consensus instead of gated alone (both backends).

    After a long gap without fused fixes (``gap_s ≥ reacquisition_gap_s``: a dropout, a run of
    rejections) or before the first fix fused after a self-initialisation, the prediction may have drifted
    far, and its innovation covariance ``S_ne`` (2×2, m², with the fix's reported covariance)
    makes the χ² gate of radius ``√(gate_threshold·λ_max(S))`` wider than
    ``consensus_gate_radius_m``: a wrong match 50–300 m off then passes it as easily as a good
    fix, and fused alone it pulls the state off and shrinks its covariance (measured, ESKF, seed 4
    of ``benchmarks/reacquisition.py``: the first fix after the 60 s dropout was a wrong match
    697 m off the prediction at σ 381 m, test ratio 0.73; fused, the error stayed 437 m with
    σ 30 m and the next good fixes were gated out for 30 s). Such fixes are held until
    ``min_fixes`` of them over ``min_span_s`` agree on one motion (:meth:`FixResetRule.observe_held`),
    never the next fix alone.
    """
    if not rule.consensus_after_gap or (fused_since_init and gap_s < rule.reacquisition_gap_s):
        return False
    lam = float(np.max(np.linalg.eigvalsh(0.5 * (S_ne + S_ne.T))))
    return bool(np.sqrt(max(lam, 0.0) * gate_threshold) > rule.consensus_gate_radius_m)


@dataclass(frozen=True)
class _Rejected:
    t: float
    y: np.ndarray  # innovation (m, NE)
    R: np.ndarray  # its covariance (m²)


def fit_innovations(items: list[_Rejected], order: int, t_ref: float, model_sigma_m: float):
    """Weighted least-squares polynomial of ``order`` through the innovations, per axis.

    Returns ``(coef [order+1, 2], cov [order+1, order+1, 2], chi2, residual norms)``; the
    coefficients are the value, slope and second derivative / 2 at ``t_ref``.
    """
    dt = np.array([it.t - t_ref for it in items])
    A = np.vander(dt, order + 1, increasing=True)  # [1, dt, dt²]
    coef = np.zeros((order + 1, 2))
    cov = np.zeros((order + 1, order + 1, 2))
    resid = np.zeros((len(items), 2))
    chi2_total = 0.0
    for axis in range(2):
        var = np.array([it.R[axis, axis] for it in items]) + model_sigma_m**2
        W = 1.0 / var
        AtWA = A.T @ (A * W[:, None])
        y = np.array([it.y[axis] for it in items])
        c = np.linalg.solve(AtWA, A.T @ (W * y))
        coef[:, axis] = c
        cov[:, :, axis] = np.linalg.inv(AtWA)
        r = y - A @ c
        resid[:, axis] = r
        chi2_total += float(np.sum(W * r * r))
    return coef, cov, chi2_total, np.linalg.norm(resid, axis=1)


class FixResetRule:
    """Watches the fix gate decisions and says when a reset (or a divergence recovery) is due."""

    def __init__(self, rule: ResetConfig) -> None:
        self.rule = rule
        self._rejected: deque[_Rejected] = deque()

    def clear(self) -> None:
        self._rejected.clear()

    @property
    def run_span_s(self) -> float:
        """Time spanned by the current run of rejections, s (0 when none)."""
        return self._rejected[-1].t - self._rejected[0].t if len(self._rejected) > 1 else 0.0

    def observe(self, status: AidStatus, t: float, innovation_ne: np.ndarray, R_ne: np.ndarray,
                t_now: float | None = None) -> FixReset | None:
        """Feed one fix's gate decision (innovation m, NE; reported covariance m²); a :class:`FixReset` when due.

        A fused fix ends the run of rejections; a fix refused for another reason than the
        gate (bad input, stale) neither counts nor ends it. The run is cleared once a reset
        is returned. ``t_now``: the backend's time the reset will be applied at (default ``t``).
        """
        if status.fused:
            self._rejected.clear()
            return None
        if status.reason != "gate":
            return None
        return self._add_and_test(t, innovation_ne, R_ne, t_now)

    def observe_diverged(self, t: float, innovation_ne: np.ndarray, R_ne: np.ndarray,
                         t_now: float | None = None) -> FixReset | None:
        """A fix met while diverged (no gate): the recovery is due when several fixes agree."""
        return self._add_and_test(t, innovation_ne, R_ne, t_now, label="diverged; ")

    def observe_held(self, t: float, innovation_ne: np.ndarray, R_ne: np.ndarray,
                     t_now: float | None = None) -> FixReset | None:
        """A fix held for consensus (:func:`consensus_hold_due`: the gate is too wide to tell a
        wrong match from a good fix): a :class:`FixReset` once several held fixes agree."""
        return self._add_and_test(t, innovation_ne, R_ne, t_now, label="held; ")

    # ------------------------------------------------------------------------------

    def _add_and_test(self, t, innovation_ne, R_ne, t_now, label: str = "") -> FixReset | None:
        rule = self.rule
        self._rejected.append(_Rejected(float(t), np.array(innovation_ne[:2], dtype=float),
                                        np.array(R_ne[:2, :2], dtype=float)))
        while self._rejected and self._rejected[-1].t - self._rejected[0].t > rule.window_s:
            self._rejected.popleft()
        if len(self._rejected) < rule.min_fixes or self.run_span_s < rule.min_span_s:
            return None
        found = self._consensus(list(self._rejected))
        if found is None:
            return None
        subset, order, coef, cov = found
        self._rejected.clear()
        t_ref = subset[-1].t
        R_mean = np.mean([it.R for it in subset], axis=0)
        R_pos = np.diag(np.maximum(cov[0, 0, :], np.diag(R_mean) / len(subset)))
        span = subset[-1].t - subset[0].t
        shift = float(np.hypot(*coef[0]))
        detail = (f"{label}{len(subset)} fixes over {span:.1f} s agreed on a {_ORDER_NAME[order]}; "
                  f"shifted {shift:.1f} m")
        reopen = True  # the run proves the covariance was overconfident: whatever drifted is re-observed
        if order == 0:
            return FixReset(coef[0], R_pos, detail, t_ref=t_ref, order=0, n_fixes=len(subset), reopen_attitude=reopen,
                            fix_times=tuple(it.t for it in subset))
        R_v = np.diag(cov[1, 1, :])
        accel = 2.0 * coef[2] if order >= 2 else np.zeros(2)
        t_apply = t_ref if t_now is None else float(t_now)
        if order >= 2:  # the slope c1 + 2·c2·τ at the backend's time τ = t_apply − t_ref: variance gᵀCg, g = (0, 1, 2τ)
            tau = t_apply - t_ref
            R_v = R_v + np.diag(4.0 * tau * cov[1, 2, :] + 4.0 * cov[2, 2, :] * tau**2)
        return FixReset(coef[0], R_pos, detail + f", {float(np.hypot(*coef[1])):.1f} m/s", t_ref=t_ref,
                        shift_v_ne=coef[1], R_v_ne=R_v, accel_ne=accel, order=order, n_fixes=len(subset),
                        reopen_attitude=reopen, fix_times=tuple(it.t for it in subset))

    def _consensus(self, items: list[_Rejected]):
        """The largest subset explained by a low-order polynomial, and that polynomial (or None).

        A quadratic needs five fixes (two residual degrees of freedom per axis) and a plausible
        curvature (``max_drift_accel_mps2``): with fewer, a wrong match at the end of the run can
        be absorbed by the curvature. The fix left out first is the one the straight line
        explains worst (a line cannot bend around an outlier)."""
        found = self._greedy_consensus(items)
        if found is not None:
            return found
        for subset in self._line_candidates(items[-_MAX_SEARCH_FIXES:]):
            found = self._greedy_consensus(subset)
            if found is not None:
                return found
        return None

    def _line_candidates(self, items: list[_Rejected]) -> list[list[_Rejected]]:
        """Subsets of ``items`` near the line through some pair of them (within 3σ of each fix's
        covariance plus ``consistency_m``), largest first (then the newest): the outlier-robust
        start (RANSAC over all pairs) where leaving out the worst fix one at a time fails —
        three wrong matches before three good fixes pull a line fit through all six far enough
        that a good one fits worst (measured: seed 4 of ``benchmarks/reacquisition.py``)."""
        rule = self.rule
        t = np.array([it.t for it in items])
        y = np.array([it.y for it in items])
        tol = 3.0 * np.sqrt(np.array([float(np.max(np.diag(it.R))) for it in items]) + rule.consistency_m**2)
        seen, out = set(), []
        for i in range(len(items)):
            for j in range(i + 1, len(items)):
                if t[j] - t[i] <= 0.0:
                    continue
                slope = (y[j] - y[i]) / (t[j] - t[i])
                pred = y[i] + np.outer(t - t[i], slope)
                members = tuple(np.flatnonzero(np.linalg.norm(y - pred, axis=1) <= tol))
                if len(members) < rule.min_fixes or members in seen or t[members[-1]] - t[members[0]] < rule.min_span_s:
                    continue
                seen.add(members)
                out.append(members)
        out.sort(key=lambda m: (-len(m), -m[-1], -m[0]))
        return [[items[k] for k in m] for m in out]

    def _greedy_consensus(self, items: list[_Rejected]):
        rule = self.rule
        while len(items) >= rule.min_fixes and items[-1].t - items[0].t >= rule.min_span_s:
            t_ref = items[-1].t
            line_resid = None
            for order in (0, 1, 2):
                if order == 2 and len(items) < 5:
                    break
                coef, cov, x2, resid = fit_innovations(items, order, t_ref, rule.consistency_m)
                if order <= 1:
                    line_resid = resid
                dof = 2 * (len(items) - order - 1)
                if x2 > chi2_threshold(dof, rule.consistency_probability):
                    continue
                if order == 2 and float(np.hypot(*(2.0 * coef[2]))) > rule.max_drift_accel_mps2:
                    continue
                return items, order, coef, cov
            worst = int(np.argmax(line_resid))
            items = items[:worst] + items[worst + 1:]
        return None


def reopened_covariance(P: np.ndarray, floors: np.ndarray) -> np.ndarray:
    """``P`` (NavEstimate's error order; the ESKF's sensor-bias states may follow) with attitude and
    accelerometer bias reopened to at least ``floors`` (their 1σ: δθ_ned rad, δb_a m/s²), their
    cross terms dropped: what a reset and a re-acquisition do in both backends."""
    P = np.array(P, dtype=float, copy=True)
    idx = np.r_[TH_IDX:TH_IDX + 3, BA_IDX:BA_IDX + 3]
    var = np.maximum(np.diag(P)[idx], np.asarray(floors) ** 2)
    P[idx, :] = 0.0
    P[:, idx] = 0.0
    P[idx, idx] = var
    return P


def reset_covariance(P: np.ndarray, R_ne: np.ndarray, R_v_ne: np.ndarray | None = None,
                     floors: np.ndarray | None = None) -> np.ndarray:
    """``P`` after a reset to fixes (not after a divergence), in both backends: the horizontal
    position's rows and columns replaced by the fixes' ``R_ne``; when the fixes drifted
    (``R_v_ne``), the horizontal velocity's by a diagonal of at least ``R_v_ne``; with ``floors``,
    attitude and accelerometer bias reopened (:func:`reopened_covariance`). Everything else (the
    down position and velocity, the gyro bias, and what the state's covariance says about them) is kept."""
    P = np.array(P, dtype=float, copy=True)
    P[0:2, :] = 0.0
    P[:, 0:2] = 0.0
    P[0:2, 0:2] = R_ne
    if R_v_ne is not None:
        P_v = np.maximum(np.diag(P)[3:5], np.diag(R_v_ne))
        P[3:5, :] = 0.0
        P[:, 3:5] = 0.0
        P[3:5, 3:5] = np.diag(P_v)
    return P if floors is None else reopened_covariance(P, floors)
