"""service/bus/frame_time.py: how a frame time stamp reads in the service's log."""

from __future__ import annotations

import math
from datetime import UTC, datetime

from service.bus.frame_time import WALL_CLOCK_FROM_S, stamp_text


def test_engine_time_reads_as_seconds_since_the_start():
    assert stamp_text(0.0) == "t=0.00 s"
    assert stamp_text(16.5) == "t=16.50 s"
    assert stamp_text(WALL_CLOCK_FROM_S - 1) == f"t={WALL_CLOCK_FROM_S - 1:.2f} s"


def test_a_wall_clock_stamp_reads_as_its_utc_time():
    stamp = datetime(2026, 12, 15, 9, 48, 30, 90_000, tzinfo=UTC).timestamp()
    assert stamp_text(stamp) == "2026-12-15 09:48:30.09 UTC"
    assert stamp_text(1797324540.50) == "2026-12-15 08:49:00.50 UTC"  # the example


def test_no_sample_yet():
    assert stamp_text(-math.inf) == "before the first sample"
    assert stamp_text(math.nan) == "before the first sample"
