"""A fleet's drives: many logs replayed, each into its own report, in this process, in local
worker processes or on a Dask cluster (:mod:`infra.workers`), and one fleet summary of them
(:mod:`service.replay.summary`).

Each log is one task, a pure function of the log's bytes, the model, the settings and the
software version: its report (the single-log replay's JSON) carries a ``provenance`` table
with the SHA-256 of each and a ``fingerprint`` of them all, and a log whose report has the
fingerprint it would get now is not replayed again (a resumed run reads its report). What
goes into the summary is taken from the report's JSON in both cases, so a resumed run gives
the same summary as a fresh one, and the results come back in the logs' order, so it is the
same whatever ran the tasks.

A log that cannot be replayed (not a log, truncated, empty, a CSV of other columns) is a
row saying what was wrong; it writes no report, and is tried again by the next run.
"""

from __future__ import annotations

import glob
import hashlib
import json
import logging
import os
import re
import traceback
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import suppress
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

from infra.atomic_file import write_text_atomically
from service.classifier.model_io import ModelFileError, default_model_path
from service.replay.log_source import SUFFIXES, LogReadError
from service.replay.run import replay_log
from service.settings import ServiceSettings, SettingsError

__all__ = [
    "LogTask",
    "LogOutcome",
    "PRELOAD",
    "find_logs",
    "fingerprint_inputs",
    "plan",
    "replay_one",
    "report_path_for",
    "run_fleet",
]

log = logging.getLogger(__name__)

PRELOAD = ("service.replay.run",)
"""What the local workers' forkserver imports once (the pipeline, numpy, cantools)."""
REPORT_SUFFIX = ".report.json"
_GLOB_CHARS = re.compile(r"[*?\[]")
_CHUNK = 1 << 20


@dataclass(frozen=True)
class LogTask:
    """One log to replay: where, its report, and what the report must have been made of."""

    path: str
    report: str
    settings: ServiceSettings
    config_fingerprint: str
    """SHA-256 of the model file, the settings and the software version (not of the log)."""
    provenance: dict[str, str]
    log_format: str = "auto"
    force: bool = False
    name: str = ""
    fast: bool = True
    """The fast replay path (False: frame by frame; the same report, so not in the
    fingerprint)."""
    """The log as given (the summary's ``log``); ``path`` and ``report`` are absolute, for
    workers in other folders or on other machines."""

    @property
    def shown(self) -> str:
        return self.name or self.path


@dataclass(frozen=True)
class LogOutcome:
    """What a task gives back: the report's JSON (None for a log that could not be
    replayed, with ``error`` saying why) and whether it was an up-to-date report read back."""

    path: str
    report: dict[str, Any] | None
    error: str | None = None
    reused: bool = False


def is_log_name(path: Path) -> bool:
    """A file name of a log ``replay`` reads: python-can's suffixes (also gzipped)."""
    suffixes = [s.lower() for s in path.suffixes]
    if suffixes[-1:] == [".gz"]:
        suffixes = suffixes[:-1]
    return bool(suffixes) and suffixes[-1] in SUFFIXES


def find_logs(specs: Iterable[str | Path]) -> list[Path]:
    """The logs that ``specs`` name, each once, in sorted order: a file as it is (whatever its
    name: it is then a row saying what it is not); a directory's log files, recursively (by
    suffix, reports and plots left out); a glob pattern's matches (``**`` recursive).
    A spec that names nothing is a file that does not exist (a row saying so)."""
    found: set[Path] = set()
    for spec in specs:
        path = Path(spec)
        if path.is_dir():
            found.update(p for p in path.rglob("*") if p.is_file() and is_log_name(p))
        elif not path.exists() and _GLOB_CHARS.search(str(spec)):
            for match in glob.glob(str(spec), recursive=True):
                p = Path(match)
                if p.is_file() and is_log_name(p):
                    found.add(p)
                elif p.is_dir():
                    found.update(f for f in p.rglob("*") if f.is_file() and is_log_name(f))
        else:
            found.add(path)
    return sorted(found, key=lambda p: str(p))


def report_path_for(log_path: Path, report_dir: Path | None, root: Path | None = None) -> Path:
    """``LOG.report.json`` beside the log, or under ``report_dir`` at the log's place
    relative to ``root`` (the logs' common folder)."""
    if report_dir is None:
        return log_path.with_name(log_path.name + REPORT_SUFFIX)
    relative = log_path.name
    if root is not None:
        with suppress(ValueError):  # not under the root: by its name
            relative = str(log_path.resolve().relative_to(root.resolve()))
    return report_dir / (relative + REPORT_SUFFIX)


def software_version() -> str:
    try:
        return metadata.version("airpath-fdi")
    except metadata.PackageNotFoundError:
        return "unknown"


def _sha256_file(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as file:
        while chunk := file.read(_CHUNK):
            digest.update(chunk)
    return digest.hexdigest()


def _sha256_text(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def fingerprint_inputs(settings: ServiceSettings, log_format: str = "auto") -> dict[str, str]:
    """The SHA-256 of what a report is made of besides the log: the model file, the settings
    (as JSON, the state directory left out: replay reads none) and the software version.
    Raises :class:`ModelFileError` for a missing model."""
    model = settings.model or default_model_path(settings.features or "residual")
    if not model.is_file():
        raise ModelFileError(model, "no such file")
    settings_json = settings.model_dump_json(exclude={"state_dir"})
    version = software_version()
    return {
        "model_sha256": _sha256_file(model),
        "settings_sha256": _sha256_text(settings_json + f"\nformat={log_format}"),
        "software_version": version,
        "software_sha256": _sha256_text(version),
    }


def _fingerprint(parts: dict[str, str]) -> str:
    return _sha256_text(json.dumps(parts, sort_keys=True))


def plan(
    logs: Sequence[Path],
    settings: ServiceSettings,
    *,
    report_dir: Path | None = None,
    log_format: str = "auto",
    force: bool = False,
    fast: bool = True,
) -> list[LogTask]:
    """One task per log, in the logs' order."""
    provenance = fingerprint_inputs(settings, log_format)
    config = _fingerprint(provenance)
    root = _common_root(logs) if report_dir is not None else None
    return [
        LogTask(
            str(p.absolute()),
            str(report_path_for(p, report_dir, root).absolute()),
            settings,
            config,
            provenance,
            log_format,
            force,
            name=str(p),
            fast=fast,
        )
        for p in logs
    ]


def _common_root(logs: Sequence[Path]) -> Path | None:
    folders = {str(p.resolve().parent) for p in logs}
    if not folders:
        return None
    return Path(os.path.commonpath(sorted(folders)))


def replay_one(task: LogTask) -> LogOutcome:
    """The report of one log: read back if up to date, else replayed and written. Never
    raises for a bad log (the outcome's ``error``); a module-level function, for the
    workers."""
    path = Path(task.path)
    if not path.is_file():
        return LogOutcome(task.shown, None, "no such file")
    try:
        log_sha = _sha256_file(path)
        size = path.stat().st_size
    except OSError as exc:
        return LogOutcome(task.shown, None, _error_text(path, exc))
    if size == 0:
        return LogOutcome(task.shown, None, "empty file (0 bytes)")
    fingerprint = _fingerprint({**task.provenance, "log_sha256": log_sha})
    report_path = Path(task.report)
    if not task.force:
        existing = _read_report(report_path)
        if existing is not None and existing.get("provenance", {}).get("fingerprint") == (
            fingerprint
        ):
            return LogOutcome(task.shown, existing, reused=True)
    try:
        report = replay_log(path, task.settings, log_format_name=task.log_format, fast=task.fast)
    except (LogReadError, SettingsError, ModelFileError) as exc:
        return LogOutcome(task.shown, None, _error_text(path, exc))
    except Exception as exc:  # a reader or a part failing on a broken file: a row, not a stop
        log.warning("%s: replay failed\n%s", path, traceback.format_exc())
        return LogOutcome(task.shown, None, f"replay failed: {type(exc).__name__}: {exc}")
    data = report.to_dict()
    data["integrity"] = integrity_problem(path, size, report.log.get("records"))
    data["provenance"] = {
        **task.provenance,
        "log_sha256": log_sha,
        "fingerprint": fingerprint,
    }
    text = json.dumps(data, indent=1, allow_nan=False) + "\n"
    try:
        report_path.parent.mkdir(parents=True, exist_ok=True)
        write_text_atomically(report_path, text)
    except OSError as exc:
        return LogOutcome(task.shown, None, f"cannot write the report {report_path}: {exc}")
    # what the summary reads is the JSON, as a resumed run reads it back
    return LogOutcome(task.shown, json.loads(text))


def integrity_problem(path: Path, size: int, records: object) -> str | None:
    """What the file's own header says is missing, where it says it: a .blf's header gives
    the file's size and its number of objects when it was closed (python-can's reader stops
    at a cut without an error). None: nothing found missing."""
    if path.suffix.lower() != ".blf":
        return None
    try:
        import can

        reader = can.BLFReader(path)
        header_size, objects = int(reader.file_size), int(reader.object_count)
        reader.stop()
    except Exception:  # the replay has read it: what cannot be read here is not a finding
        return None
    if header_size and size < header_size:
        return (
            f"truncated: {size} of the {header_size} bytes its header gives, "
            f"{records} of its {objects} objects read"
        )
    return None


def _error_text(path: Path, exc: BaseException) -> str:
    """The message without the log's path in front (the row names the log)."""
    text = str(exc)
    for prefix in (f"{path}: ", f"{path} "):
        if text.startswith(prefix):
            return text[len(prefix) :]
    return text


def quiet_worker() -> None:
    """A worker's setup: the replays' log records (a bad frame, a stale signal: thousands in
    a fleet) go nowhere instead of to the worker's stderr; the summary counts them."""
    logging.getLogger().addHandler(logging.NullHandler())


def _read_report(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def run_fleet(
    tasks: Sequence[LogTask],
    mapper: Callable[[Callable[[LogTask], LogOutcome], Sequence[LogTask]], Iterator[LogOutcome]]
    | None = None,
) -> Iterator[LogOutcome]:
    """The outcomes of ``tasks`` in their order; ``mapper``: a :class:`infra.workers.Sweep`'s
    ``map`` (default: here, one after the other)."""
    if mapper is None:
        return map(replay_one, tasks)
    return mapper(replay_one, tasks)
