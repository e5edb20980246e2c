"""Which column of an OBD-II PID log feeds which classifier input, and how its unit converts
(pure: the reader is service/replay/pid_log.py).

A PID log is what OBD loggers and phone apps write: a CSV file with a time column and one
column per polled PID (engine speed 0x0C, manifold pressure 0x0B, intake air temperature 0x0F,
throttle position 0x11, ...), in the units the logger chose. :class:`PidMap` names, for each of
the four classifier inputs, its column and the conversion to the classifier's unit, with the
units of ``sensor_signals`` (service/bus/signal_map.py: a named unit, or scale and offset).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from service.bus.signal_map import CLASSIFIER_INPUTS, Conversion, SignalMapError, conversion_of

__all__ = ["TIME_UNITS", "PidColumnSource", "PidMap", "PidMapError", "build_pid_map"]

TIME_UNITS = ("s", "ms", "datetime")
"""Seconds or milliseconds (from any origin: engine run time, Unix time), or ISO 8601 text."""

_UNIT_SUFFIX = re.compile(r"\s*\([^()]*\)\s*$")


class PidMapError(SignalMapError):
    """A mapping that cannot be used; the message names the input and what is wrong."""


def column_key(header: str) -> str:
    """A header as a mapping matches it: stripped, without a trailing ``(unit)``
    (``"ENGINE_RPM ()"``, ``"Engine RPM (rpm)"``)."""
    return _UNIT_SUFFIX.sub("", header.strip()).strip()


@dataclass(frozen=True)
class PidColumnSource:
    """Where one classifier input comes from in the log."""

    input_name: str
    column: str
    conversion: Conversion


@dataclass(frozen=True)
class PidMap:
    """The time column and the four inputs' columns (build it with :func:`build_pid_map`)."""

    time_column: str
    time_unit: str
    sources: tuple[PidColumnSource, ...]
    stale_timeout_s: float

    def find(self, headers: Sequence[str]) -> tuple[int, dict[str, int]]:
        """The index of the time column and of each input's column in ``headers``: the
        exact header, else the one whose :func:`column_key` is the mapped name's.

        Raises :class:`PidMapError` naming the missing columns and the columns found."""
        exact = {h.strip(): i for i, h in enumerate(headers)}
        loose: dict[str, int] = {}
        for i, h in enumerate(headers):
            loose.setdefault(column_key(h), i)

        def index(name: str) -> int | None:
            found = exact.get(name.strip())
            return found if found is not None else loose.get(column_key(name))

        wanted = [("time", self.time_column)] + [(s.input_name, s.column) for s in self.sources]
        missing = [f"{what} column {name!r}" for what, name in wanted if index(name) is None]
        if missing:
            raise PidMapError(
                f"no {', no '.join(missing)} (the columns are: "
                f"{', '.join(repr(h.strip()) for h in headers if h.strip())})"
            )
        time_index = index(self.time_column)
        assert time_index is not None
        inputs: dict[str, int] = {}
        for s in self.sources:
            found = index(s.column)
            assert found is not None
            inputs[s.input_name] = found
        return time_index, inputs

    def describe(self) -> str:
        return (
            ", ".join(
                f"{s.input_name}={s.column!r} (x{s.conversion.scale:g}{s.conversion.offset:+g})"
                for s in self.sources
            )
            + f"; time {self.time_column!r} ({self.time_unit})"
        )


def build_pid_map(
    columns: Mapping[str, Mapping[str, Any]],
    *,
    time_column: str,
    time_unit: str = "s",
    stale_timeout_s: float = 5.0,
    throttle_full_travel_deg: float | None = None,
) -> PidMap:
    """Check ``columns`` (input name -> ``{column, unit | scale/offset}``): every one of the
    four inputs mapped, known units, a throttle in percent with its full travel."""
    unknown = sorted(set(columns) - set(CLASSIFIER_INPUTS))
    if unknown:
        raise PidMapError(
            f"unknown classifier input(s) {', '.join(unknown)} "
            f"(the inputs are: {', '.join(CLASSIFIER_INPUTS)})"
        )
    missing = [name for name in CLASSIFIER_INPUTS if name not in columns]
    if missing:
        raise PidMapError(f"classifier input(s) without a column: {', '.join(missing)}")
    if time_unit not in TIME_UNITS:
        raise PidMapError(f"time unit {time_unit!r} (known: {', '.join(TIME_UNITS)})")
    if not (math.isfinite(stale_timeout_s) and stale_timeout_s > 0):
        raise PidMapError(f"stale timeout {stale_timeout_s!r} s must be > 0")
    sources = []
    for name in CLASSIFIER_INPUTS:
        entry = columns[name]
        column = entry.get("column")
        if not isinstance(column, str) or not column.strip():
            raise PidMapError(f"{name}: column must be a column's header, got {column!r}")
        sources.append(
            PidColumnSource(name, column, conversion_of(name, entry, throttle_full_travel_deg))
        )
    return PidMap(time_column, time_unit, tuple(sources), stale_timeout_s)
