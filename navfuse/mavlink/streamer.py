"""The streamer: at each estimate, send the messages that are due at their own rates."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Iterable

from navfuse.mavlink.config import LinkConfig, OutputConfig
from navfuse.mavlink.link import Link
from navfuse.mavlink.pacing import Pacer
from navfuse.mavlink.profiles import ProfileEncoder
from navfuse.records import NavEstimate


class RateSchedule:
    """Per-message due times on the scenario clock.

    A message of rate r is due at t0, t0 + 1/r, t0 + 2/r …; it goes out with the first
    estimate at or after its due time. A message that fell more than one period behind
    (estimates sparser than its rate) restarts from the current time instead of bursting.
    """

    def __init__(self, rates_hz: dict[str, float]) -> None:
        self.periods_s = {name: 1.0 / rate for name, rate in rates_hz.items()}
        self.next_due: dict[str, float] = {}

    def due(self, t: float) -> list[str]:
        names = []
        for name, period in self.periods_s.items():
            due_t = self.next_due.setdefault(name, t)
            if t + 1e-9 >= due_t:
                names.append(name)
                due_t += period
                self.next_due[name] = due_t if due_t > t else t + period
        return names


class Streamer:
    """Encodes each estimate's due messages (:class:`ProfileEncoder`) and sends them (:class:`Link`)."""

    def __init__(self, output: OutputConfig, link: Link) -> None:
        self.encoder = ProfileEncoder(output)
        self.link = link
        self.schedule = RateSchedule(self.encoder.rates_hz)
        self.estimates = 0

    @classmethod
    def open(cls, output: OutputConfig, link_config: LinkConfig) -> "Streamer":
        """A streamer on a new :class:`Link` with the profile's system and component ids."""
        encoder = ProfileEncoder(output)
        return cls(output, Link(link_config, output.system_id, encoder.component_id))

    def publish(self, est: NavEstimate) -> list[str]:
        """Send the messages due at ``est.t``; returns the names of those handed to the link."""
        self.estimates += 1
        names = self.schedule.due(est.t)
        if not names:
            return names
        derived = self.encoder.derive(est)
        for name in names:
            self.link.send(self.encoder.encode(name, est, derived))
        return names


@dataclass
class StreamReport:
    """What a streaming run did: estimates published, scenario and wall time, pacing, link counts."""

    estimates: int
    scenario_s: float
    wall_s: float
    max_lateness_s: float
    link: dict

    def as_dict(self) -> dict:
        return {
            "estimates": self.estimates,
            "scenario_s": self.scenario_s,
            "wall_s": self.wall_s,
            "max_lateness_s": self.max_lateness_s,
            "link": self.link,
        }


def run_stream(
    estimates: Iterable[NavEstimate],
    streamer: Streamer,
    pacer: Pacer,
    after_each: Callable[[NavEstimate], None] | None = None,
) -> StreamReport:
    """Publish every estimate at its pace. Link failures are counted, never raised."""
    wall0 = time.monotonic()
    count, t_first, t_last = 0, None, None
    for est in estimates:
        pacer.wait_until(est.t)
        streamer.publish(est)
        if after_each is not None:
            after_each(est)
        count += 1
        t_first = est.t if t_first is None else t_first
        t_last = est.t
    scenario_s = 0.0 if t_first is None else float(t_last - t_first)
    return StreamReport(count, scenario_s, time.monotonic() - wall0, pacer.max_lateness_s, streamer.link.stats.as_dict())
