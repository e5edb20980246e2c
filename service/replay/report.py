"""The report of a replayed log: the DTC timeline, the counters, the samples (pure).

Built from what the diagnosis pipeline reports after each sample period; written as JSON
for machines, as text lines for people, and drawn by :mod:`service.replay.plot`.
Times are the frames' own time stamps (engine time for a simulator's log), as the live
service uses them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

__all__ = ["TimelineEvent", "SamplePoint", "ReplayReport"]

CLASSIFIER_INPUT_NAMES = (
    "throttle_deg",
    "manifold_pressure_bar",
    "manifold_temperature_k",
    "engine_speed_krpm",
)
NO_SAMPLE = "no sample"
ENGINE_OFF = "engine off"
"""A sample of an engine not running (key on, engine off): no monitor ran on it."""
EPOCH_LIKE_S = 1e8
"""Stamps beyond this (1973 as Unix time) are wall-clock time: shown from the log's start."""
UNKNOWN = "unknown"
NOT_ENABLED = "not enabled"
"""A sample the classifier decided but no monitor ran on (engine_load "vehicle": the enable
conditions did not hold, service/features/vehicle_enable.py)."""
MAP_THROTTLE_STATE = "leak|pressure-sensor"
"""A sample that fails P0068 (engine_load "vehicle"): a leak or a MAP reading low."""


@dataclass(frozen=True)
class TimelineEvent:
    """One DTC status change, at the end of the sample period that caused it."""

    t_s: float
    kind: str  # pending, confirmed, pending-cleared (healed), mil-off, aged-out, ...
    code: str | None
    description: str | None = None
    size_percent: float | None = None
    """The fault size the monitor measured in that sample (its mode 06 test value)."""


@dataclass(frozen=True)
class SamplePoint:
    """One sample period: the inputs the classifier saw and what it decided."""

    t_s: float
    inputs: tuple[float, float, float, float] | None  # None: no sample (stale signals)
    state: str  # the fault family decided, "none", "unknown", "engine off" or "no sample"
    size_estimate_percent: float | None = None


@dataclass
class ReplayReport:
    """Everything the replay of one log found."""

    log: dict[str, Any]
    counters: dict[str, Any]
    events: list[TimelineEvent] = field(default_factory=list)
    samples: list[SamplePoint] = field(default_factory=list)
    dtcs: dict[str, list[str]] = field(default_factory=dict)
    """The DTC memory at the end: confirmed, pending, permanent codes."""
    readiness: dict[str, bool] = field(default_factory=dict)
    """Per air-path monitor (fault family), whether it completed in the log (PID 01's
    readiness: a passing run, or its fault detected)."""

    @property
    def time_origin_s(self) -> float:
        """What shown times count from: the log's first stamp when the stamps are wall-clock
        time (a recording of a real bus), else 0 (engine time, as a simulator's log)."""
        start = self.log.get("start_s")
        return float(start) if isinstance(start, int | float) and start >= EPOCH_LIKE_S else 0.0

    def first(self, code: str, kind: str) -> TimelineEvent | None:
        """The first event of ``kind`` for ``code``, if any."""
        return next((e for e in self.events if e.code == code and e.kind == kind), None)

    def to_dict(self) -> dict[str, Any]:
        return {
            "log": self.log,
            "counters": self.counters,
            "dtcs": self.dtcs,
            "readiness": self.readiness,
            "events": [_finite(asdict(e)) for e in self.events],
            "samples": [
                {
                    "t_s": s.t_s,
                    "inputs": None
                    if s.inputs is None
                    else dict(zip(CLASSIFIER_INPUT_NAMES, s.inputs, strict=True)),
                    "state": s.state,
                    "size_estimate_percent": s.size_estimate_percent,
                }
                for s in self.samples
            ],
        }

    def text_lines(self) -> list[str]:
        """The summary a person reads: the log, the DTC timeline, the counters."""
        log, counters = self.log, self.counters
        records = "row" if log.get("format") == "pid-csv" else "frame"
        lines = [
            f"log        {log['path']} ({log['format']}): {log['records']} {records}(s), "
            f"{log['start_s']:.3f}-{log['end_s']:.3f} s"
            if log.get("records")
            else f"log        {log['path']} ({log['format']}): no {records}s",
        ]
        origin = self.time_origin_s
        if origin:
            lines.append(f"times      from the log's first stamp, {origin:.6f}")
        if not self.events:
            lines.append("timeline   no DTC event")
        for event in self.events:
            size = "" if event.size_percent is None else f"  size {event.size_percent:+.1f} %"
            what = f"{event.code} {event.kind}" if event.code else event.kind
            text = f"  {event.description}" if event.description else ""
            lines.append(f"t={event.t_s - origin:9.2f} s  {what}{size}{text}")
        for status in ("confirmed", "pending", "permanent"):
            lines.append(f"{status:<10} {', '.join(self.dtcs.get(status, [])) or 'none'}")
        if self.readiness:
            lines.append(
                "readiness  "
                + " ".join(
                    f"{k}={'complete' if v else 'incomplete'}" for k, v in self.readiness.items()
                )
            )
        lines.append("counters   " + " ".join(f"{k}={v}" for k, v in counters.items()))
        return lines


def _finite(values: Mapping[str, Any]) -> dict[str, Any]:
    # JSON has no NaN: an unknown size is null.
    return {
        k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in values.items()
    }
