"""An OBD-II PID log (CSV) as rows of the classifier's inputs: what real users have of a real
engine, written by OBD loggers and phone apps (a Carloop, an ELM327 app, Torque), read by
``fdi-service replay`` beside CAN logs (and by ``calibrate`` later: :func:`read_pid_log` is
the one reader).

Such a log has a time column and one column per polled PID, in the logger's units (which
column feeds which input, and its unit, is the settings' ``pid_log`` table: service/bus/
pid_map.py). The logger polls one PID after the other (each refreshes about every 1-2 s at
0.5-10 rows per second) and repeats each PID's latest value in every row until its next poll.

What the reader does with the files as they are (docs/hardware.md):

- **The whole file is read and checked first**, so that bad input stops the replay before
  anything is diagnosed or written: a missing file or column (the message lists the columns
  found), a non-numeric cell (the message names the line and column), a time going
  backwards, no running engine in the log: :class:`PidLogError`, naming the file.
- **Blank cells are held**: an empty cell (or ``nan``) of a mapped column means that PID has
  no new value in that row (loggers that write only the PIDs polled in a row); the input keeps
  its latest value and is counted. Any other text is an error, not skipped: a cell such as
  ``NO DATA`` or ``12,5`` means a wrong column or a wrong export, which skipping would hide.
- **Separators**: commas, or the semicolons or tabs that some apps write (whichever the
  header has most of); a decimal comma in a cell is not a number.
- **Rows of different lengths**: a trailing comma (one empty field more than the header) is
  ignored; a row shorter than the header has its missing cells blank; a last row cut short
  (the logger stopped while writing it) is dropped and counted; extra non-empty fields are an
  error.
- **Times**: seconds or milliseconds from any origin (engine run time, Unix time), or ISO
  8601 date-times. Where a stamp repeats in consecutive rows (a whole-second time column, or
  one that is itself a polled PID such as the run time 0x1F, refreshed every 1.8 s in the
  Carloop's logs), the rows between two changes of the stamp are spread evenly between them,
  as the logger writes its rows at a steady pace: times within about a second, in order.
  Strictly increasing stamps are used as they are.
- **Rows before engine start** (engine speed 0 or blank, manifold pressure at barometric)
  are kept: the diagnosis says the engine is not running there (no monitor runs, no DTC);
  a log in which the engine never runs is refused.
"""

from __future__ import annotations

import csv
import datetime as dt
import math
import statistics
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from service.bus.pid_map import PidMap
from service.engine_monitor import ENGINE_RUNNING_KRPM
from service.replay.log_source import LogReadError

__all__ = [
    "PYTHON_CAN_CSV_HEADER",
    "PidLog",
    "PidLogCounters",
    "PidLogError",
    "PidRow",
    "looks_like_pid_log",
    "read_pid_log",
]

PYTHON_CAN_CSV_HEADER = (
    "timestamp",
    "arbitration_id",
    "extended",
    "remote",
    "error",
    "dlc",
    "data",
)
"""The header python-can's CSV writer gives a CAN log; any other CSV header is a PID log."""

_BLANK = frozenset({"", "nan", "NaN", "NAN"})
_MAX_SNIFF_BYTES = 64 * 1024


class PidLogError(LogReadError):
    """The PID log cannot be used; the message names the file and what is wrong."""


@dataclass
class PidLogCounters:
    """What reading the log met."""

    rows: int = 0
    """Data rows used."""
    blank_cells: int = 0
    """Cells of mapped columns without a value: the input held its latest value."""
    short_rows: int = 0
    """Rows with fewer fields than the header (their missing cells blank)."""
    truncated_last_row: bool = False
    """The last row was cut short (the logger stopped while writing it): dropped."""
    engine_off_rows: int = 0
    """Rows in which the engine is not running (speed below the running threshold)."""


@dataclass(frozen=True)
class PidRow:
    """One row: its time (seconds) and the inputs it has a value for, in classifier units."""

    t_s: float
    inputs: dict[str, float]


@dataclass
class PidLog:
    """A PID log read and checked (see the module docstring)."""

    path: Path
    rows: list[PidRow]
    counters: PidLogCounters
    times: str
    """``as logged``, or how the times were spread (repeated stamps)."""
    refresh_s: dict[str, float | None] = field(default_factory=dict)
    """Per input, the median time between changes of its value: about its poll interval
    (None: it never changes)."""


def looks_like_pid_log(path: Path) -> bool:
    """A ``.csv`` file whose header is not python-can's CAN log header (the format sniff of
    ``replay --format auto``)."""
    if path.suffix.lower() != ".csv" or not path.is_file():
        return False
    try:
        with path.open(encoding="utf-8-sig", errors="replace", newline="") as file:
            first = file.readline(_MAX_SNIFF_BYTES)
    except OSError:
        return False
    header = tuple(cell.strip().lower() for cell in first.strip().split(","))
    return bool(first.strip()) and header != PYTHON_CAN_CSV_HEADER


def _number(text: str) -> float | None:
    """A cell's value; None for a blank one; ValueError for anything else not finite."""
    cell = text.strip()
    if cell in _BLANK:
        return None
    value = float(cell)
    if not math.isfinite(value):
        raise ValueError(cell)
    return value


def _time_s(text: str, unit: str) -> float:
    cell = text.strip()
    if unit == "datetime":
        stamp = dt.datetime.fromisoformat(cell)
        if stamp.tzinfo is None:
            stamp = stamp.replace(tzinfo=dt.UTC)  # only differences matter
        return stamp.timestamp()
    value = float(cell)
    if not math.isfinite(value):
        raise ValueError(cell)
    return value / 1000.0 if unit == "ms" else value


def _spread_repeated_stamps(stamps: Sequence[float]) -> tuple[list[float], bool]:
    """Rows sharing a stamp spread evenly up to the next new stamp (module docstring); the
    rows after the last new stamp at the log's median row interval. Returns the times and
    whether any stamp repeated."""
    starts = [i for i in range(len(stamps)) if i == 0 or stamps[i] != stamps[i - 1]]
    if len(starts) == len(stamps):
        return list(stamps), False
    times = list(stamps)
    steps: list[float] = []
    for a, b in zip(starts, starts[1:], strict=False):
        step = (stamps[b] - stamps[a]) / (b - a)
        steps.append(step)
        for i in range(a, b):
            times[i] = stamps[a] + step * (i - a)
    last = starts[-1]
    step = statistics.median(steps) if steps else 0.0
    for i in range(last, len(stamps)):
        times[i] = stamps[last] + step * (i - last)
    return times, True


def _refresh_intervals(rows: Sequence[PidRow], names: Sequence[str]) -> dict[str, float | None]:
    out: dict[str, float | None] = {}
    for name in names:
        changes: list[float] = []
        previous: float | None = None
        for row in rows:
            value = row.inputs.get(name)
            if value is not None and value != previous:
                if previous is not None:
                    changes.append(row.t_s)
                previous = value
        gaps = [b - a for a, b in zip(changes, changes[1:], strict=False)]
        out[name] = statistics.median(gaps) if gaps else None
    return out


def read_pid_log(path: Path, mapping: PidMap) -> PidLog:
    """The rows of the PID log at ``path`` with ``mapping``'s columns; see the module
    docstring. Raises :class:`PidLogError` naming the file and what is wrong."""
    if not path.is_file():
        raise PidLogError(f"{path}: no such file")
    try:
        with path.open(encoding="utf-8-sig", newline="") as file:
            delimiter = _delimiter(file.readline(_MAX_SNIFF_BYTES))
            file.seek(0)
            lines = _records(csv.reader(file, delimiter=delimiter))
    except UnicodeDecodeError as exc:
        raise PidLogError(
            f"{path}: not a text CSV file ({exc.reason} at byte {exc.start})"
        ) from None
    except csv.Error as exc:
        raise PidLogError(f"{path}: not a CSV file: {exc}") from None
    except OSError as exc:
        raise PidLogError(f"{path}: cannot read it: {exc.strerror}") from None
    if not lines:
        raise PidLogError(f"{path}: empty (no header, no rows)")
    _, header = lines[0]
    try:
        time_index, input_index = mapping.find(header)
    except ValueError as exc:
        raise PidLogError(f"{path}: {exc}") from None
    headers = [h.strip() for h in header]
    conversions = {s.input_name: s.conversion for s in mapping.sources}
    counters = PidLogCounters()
    body = lines[1:]
    if body and len(body[-1][1]) < len(header):
        # The logger stopped in the middle of writing its last row: its last cell may be cut.
        counters.truncated_last_row = True
        body = body[:-1]
    if not body:
        raise PidLogError(f"{path}: no data rows after the header")
    stamps: list[float] = []
    values: list[dict[str, float]] = []
    previous_s = -math.inf
    for number, fields in body:
        if len(fields) > len(header) and any(f.strip() for f in fields[len(header) :]):
            raise PidLogError(
                f"{path}: line {number} has {len(fields)} fields with values beyond the "
                f"header's {len(header)} columns"
            )
        if len(fields) < len(header):
            counters.short_rows += 1
        cell = fields[time_index] if time_index < len(fields) else ""
        try:
            t_s = _time_s(cell, mapping.time_unit)
        except ValueError:
            expected = "an ISO 8601 date-time" if mapping.time_unit == "datetime" else "a number"
            raise PidLogError(
                f"{path}: line {number}, column {headers[time_index]!r}: time {cell.strip()!r} "
                f"is not {expected} (time_unit {mapping.time_unit!r})"
            ) from None
        if t_s < previous_s:
            raise PidLogError(
                f"{path}: line {number}, column {headers[time_index]!r}: the time goes "
                f"backwards ({cell.strip()} after {_shown(previous_s, mapping.time_unit)}); "
                "one drive per file, in time order"
            )
        previous_s = t_s
        row: dict[str, float] = {}
        for name, index in input_index.items():
            text = fields[index] if index < len(fields) else ""
            try:
                value = _number(text)
            except ValueError:
                raise PidLogError(
                    f"{path}: line {number}, column {headers[index]!r} ({name}): "
                    f"{text.strip()!r} is not a number"
                ) from None
            if value is None:
                counters.blank_cells += 1
            else:
                row[name] = conversions[name](value)
        stamps.append(t_s)
        values.append(row)
    times, spread = _spread_repeated_stamps(stamps)
    rows = [PidRow(t, inputs) for t, inputs in zip(times, values, strict=True)]
    counters.rows = len(rows)
    _check_engine_runs(path, rows, counters, headers[input_index["engine_speed_krpm"]])
    return PidLog(
        path,
        rows,
        counters,
        "spread between changes of a repeated stamp" if spread else "as logged",
        _refresh_intervals(rows, list(input_index)),
    )


def _delimiter(header: str) -> str:
    """The header's field separator: a comma, or the semicolon or tab of exports made for a
    locale with a decimal comma, whichever the header has most of."""
    return max((",", ";", "\t"), key=header.count)


def _records(reader: Any) -> list[tuple[int, list[str]]]:
    """The non-blank records of a ``csv.reader`` with the line each ends on."""
    return [(reader.line_num, fields) for fields in reader if any(f.strip() for f in fields)]


def _shown(t_s: float, unit: str) -> str:
    if unit == "datetime":
        return dt.datetime.fromtimestamp(t_s, dt.UTC).isoformat()
    return f"{t_s * 1000.0:g}" if unit == "ms" else f"{t_s:g}"


def _check_engine_runs(
    path: Path, rows: Sequence[PidRow], counters: PidLogCounters, column: str
) -> None:
    speed = math.nan
    highest = -math.inf
    for row in rows:
        speed = row.inputs.get("engine_speed_krpm", speed)
        if math.isfinite(speed):
            highest = max(highest, speed)
        if not speed >= ENGINE_RUNNING_KRPM:  # NaN: no speed yet
            counters.engine_off_rows += 1
    if not highest >= ENGINE_RUNNING_KRPM:
        seen = f"highest {1000.0 * highest:g} rpm" if math.isfinite(highest) else "no value"
        raise PidLogError(
            f"{path}: no running engine: the engine speed (column {column!r}) never reaches "
            f"{1000.0 * ENGINE_RUNNING_KRPM:g} rpm in {len(rows)} rows ({seen})"
        )
