"""Feed a FlightLog (+ fixes) into an estimator in arrival order — the tests' small driver."""

from __future__ import annotations

import numpy as np

from navfuse.records import Fix, FixProvenance, FlightLog, ImuSample
from navfuse.runner import feed_log_row


def truth_fixes(log: FlightLog, *, every_s: float = 1.0, sigma_m: float = 1.0, latency_s: float = 0.0,
                start_s: float = 1.0, rng: np.random.Generator | None = None, noise_m: float = 0.0) -> list[Fix]:
    """Fixes at the truth position every ``every_s`` s, reported σ ``sigma_m``, optional drawn noise."""
    t = log.truth["t"]
    idx = np.searchsorted(t, np.arange(start_s, t[-1], every_s) - 1e-9)
    fixes = []
    for i in idx:
        p = log.truth["p_ned"][i].copy()
        if noise_m > 0:
            p[:2] += rng.normal(0.0, noise_m, 2)
        lat, lon, _ = log.origin.to_geodetic(p)
        fixes.append(Fix(float(t[i]), float(t[i] + latency_s), float(lat), float(lon), np.eye(2) * sigma_m**2, 1.0,
                         FixProvenance("test")))
    return fixes


def initialize_from_truth(est, log: FlightLog, index: int = 0, cov=None) -> None:
    row = log.truth[index]
    if cov is None:
        cov = np.diag([1.0] * 3 + [0.1] * 3 + [1e-4] * 3 + [1e-4] * 3 + [1e-6] * 3)
    est.initialize(float(row["t"]), row["p_ned"], row["v_ned"], row["q_nb"], cov)


def replay(est, log: FlightLog, fixes: list[Fix] = (), *, aids: tuple[str, ...] = ("baro", "heading", "odometry"),
           until_s: float | None = None, on_step=None, start_index: int = 1) -> None:
    """IMU samples from ``start_index``; each aid fed right after the IMU sample at/after its time,
    each fix right after the sample at/after its ``t_arrival``. ``on_step(i)`` after each sample."""
    imu = log.imu
    end = len(imu) if until_s is None else int(np.searchsorted(imu["t"], until_s, side="right"))
    queue = []
    for kind in aids:
        stream = getattr(log, kind)
        queue += [(float(r["t"]), kind, r) for r in stream]
    queue += [(f.t_arrival, "fix", f) for f in fixes]
    queue.sort(key=lambda item: item[0])
    q = 0
    while q < len(queue) and queue[q][0] < imu["t"][start_index] - 1e-9:
        q += 1
    for i in range(start_index, end):
        t = float(imu["t"][i])
        est.feed_imu(ImuSample(t, imu["f_b"][i], imu["omega_b"][i]))
        while q < len(queue) and queue[q][0] <= t + 1e-9:
            _, kind, item = queue[q]
            feed_log_row(est, kind, item)
            q += 1
        if on_step is not None:
            on_step(i)
