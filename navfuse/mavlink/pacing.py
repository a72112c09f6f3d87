"""Pacing: real time (scenario time follows the wall clock) or as fast as possible."""

from __future__ import annotations

import time
from typing import Callable

from navfuse.mavlink.config import PacingConfig


class Pacer:
    """:meth:`wait_until` returns when scenario time ``t`` is due on the wall clock.

    Real time anchors the first ``t`` to the wall clock and then waits until
    ``wall0 + (t − t0) / speed``; "afap" returns at once. Returns the lateness (s, ≥ 0).
    """

    def __init__(
        self,
        config: PacingConfig,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.config = config
        self.clock = clock
        self.sleep = sleep
        self._anchor: tuple[float, float] | None = None
        self.max_lateness_s = 0.0

    def wall_time_of(self, t: float) -> float:
        wall0, t0 = self._anchor  # type: ignore[misc]
        return wall0 + (t - t0) / self.config.speed

    def wait_until(self, t: float) -> float:
        if self.config.mode == "afap":
            return 0.0
        if self._anchor is None:
            self._anchor = (self.clock(), t)
        target = self.wall_time_of(t)
        remaining = target - self.clock()
        if remaining > 0:
            self.sleep(remaining)
        lateness = max(self.clock() - target, 0.0)
        self.max_lateness_s = max(self.max_lateness_s, lateness)
        return lateness
