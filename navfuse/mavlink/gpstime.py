"""Scenario clock → GPS time and UNIX time.

The scenario clock is float seconds since the scenario start; a configured UTC start
epoch anchors it. GPS time runs ahead of UTC by the leap seconds (18 s since
2017-01-01); GPS weeks count from 1980-01-06 00:00:00 (GPS).
"""

from __future__ import annotations

from datetime import datetime, timezone

GPS_EPOCH_UTC = datetime(1980, 1, 6, tzinfo=timezone.utc)
SECONDS_PER_WEEK = 7 * 24 * 3600


def unix_time_s(utc_start: datetime, t: float) -> float:
    """UNIX time (s since 1970-01-01 UTC) of scenario time ``t`` (s)."""
    return utc_start.timestamp() + t


def gps_week_ms(utc_start: datetime, t: float, leap_seconds: int = 18) -> tuple[int, int]:
    """(GPS week, ms of the week) of scenario time ``t`` (s)."""
    gps_s = (utc_start - GPS_EPOCH_UTC).total_seconds() + t + leap_seconds
    week = int(gps_s // SECONDS_PER_WEEK)
    ms = int(round((gps_s - week * SECONDS_PER_WEEK) * 1000.0))
    if ms >= SECONDS_PER_WEEK * 1000:  # rounding up into the next week
        week, ms = week + 1, ms - SECONDS_PER_WEEK * 1000
    return week, ms
