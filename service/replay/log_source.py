"""A recorded CAN log as a stream of frames: any format python-can reads (``can.LogReader``:
candump ``.log``, Vector ``.asc`` and ``.blf``, PCAN ``.trc``, ``.csv``, ``.db``, ``.mf4`` with
its optional dependency asammdf, each also gzipped as ``.log.gz`` ...).

A record the reader cannot parse (a garbled line, a truncated object) is counted and logged
and reading goes on after it: python-can's readers raise from inside their iterator, which is
then restarted on the same file, past the bad record. Frames that parse but are broken (bad
CRC, wrong length) are the sensor listener's business, as on a live bus.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import can

__all__ = ["LogReadError", "LogCounters", "read_log", "SUFFIXES"]

log = logging.getLogger(__name__)

SUFFIXES = (".asc", ".blf", ".csv", ".db", ".log", ".mf4", ".trc")
"""What python-can reads (and the same gzipped)."""
MAX_ERRORS_IN_A_ROW = 1000
"""Unreadable records in a row after which the rest of the file is taken as unreadable."""


class LogReadError(RuntimeError):
    """The log cannot be read at all; the message names the file."""


@dataclass
class LogCounters:
    """What reading the log met."""

    records: int = 0
    """Frames read (data, remote and error frames)."""
    unreadable_records: int = 0
    """Records the reader could not parse, skipped."""
    unreadable_tail: bool = False
    """Reading stopped early: the rest of the file could not be parsed."""


def _open(path: Path) -> can.io.generic.MessageReader:
    if not path.is_file():
        raise LogReadError(f"{path}: no such file")
    suffixes = [s.lower() for s in path.suffixes]
    suffix = suffixes[-2] if suffixes[-1:] == [".gz"] and len(suffixes) >= 2 else path.suffix
    if suffix.lower() not in SUFFIXES:
        raise LogReadError(
            f"{path}: not a CAN log python-can reads (suffix {''.join(path.suffixes) or 'none'};"
            f" known: {', '.join(SUFFIXES)}, also gzipped)"
        )
    try:
        return can.LogReader(path)
    except ImportError as exc:
        raise LogReadError(f"{path}: reading {suffix} needs {exc.name or exc}") from None
    except (OSError, ValueError, EOFError, can.CanError) as exc:
        raise LogReadError(f"{path}: {exc}") from None
    except Exception as exc:  # a reader's own parse error in the file's header
        raise LogReadError(f"{path}: unreadable header ({type(exc).__name__}: {exc})") from None


def _file_position(reader: Any) -> int | None:
    """How far into the file the reader is, in bytes (text readers: of the buffer)."""
    file: IO[Any] | None = getattr(reader, "file", None)
    raw = getattr(file, "buffer", file)
    try:
        return int(raw.tell()) if raw is not None else None
    except (OSError, ValueError, AttributeError):
        return None


def read_log(
    path: Path, counters: LogCounters, progress: Any | None = None
) -> Iterator[can.Message]:
    """The frames of the log at ``path`` in file order.

    ``progress``: a tqdm bar whose total is the file's size, moved on as bytes are read.
    Raises :class:`LogReadError` when the file cannot be opened as a CAN log.
    """
    reader = _open(path)
    position = 0
    errors_in_a_row = 0
    try:
        while True:
            try:
                for msg in reader:
                    errors_in_a_row = 0
                    counters.records += 1
                    if progress is not None and counters.records % 512 == 0:
                        position = _advance(progress, reader, position)
                    yield msg
                break
            except Exception as exc:  # whatever a python-can reader raises on a bad record
                counters.unreadable_records += 1
                errors_in_a_row += 1
                if counters.unreadable_records <= 10:
                    log.warning(
                        "%s: unreadable record after frame %d skipped (%s: %s)",
                        path,
                        counters.records,
                        type(exc).__name__,
                        exc,
                    )
                if errors_in_a_row >= MAX_ERRORS_IN_A_ROW:
                    counters.unreadable_tail = True
                    log.warning("%s: the rest of the file is unreadable; stopped", path)
                    break
        if progress is not None and progress.total and not counters.unreadable_tail:
            # Read to the end (readers close their file there, so its position is gone).
            progress.update(max(0, progress.total - progress.n))
    finally:
        reader.stop()


def _advance(progress: Any, reader: Any, position: int) -> int:
    now = _file_position(reader)
    if now is not None and now > position:
        progress.update(now - position)
        return now
    return position


def file_size(path: Path) -> int | None:
    try:
        return os.path.getsize(path)
    except OSError:
        return None
