"""The fleet summary: one row per log (and vehicle), one row per DTC event that set a code,
written as CSV and Parquet, and a one-page HTML overview a person reads (pure but for the
writing; Parquet needs pyarrow, the ``fleet`` extra).

A row is made from a log's report JSON only (or the error of a log that could not be
replayed), in the logs' order, and every value is written the same way each time (floats as
Python's shortest repr, no time of the run anywhere), so the summary's bytes are the same
whatever ran the replays, and for a resumed run.

Per log: the vehicle (a VIN found in the log's path, else the file name), whether it was
replayed (``status`` ok or error) and ``problem``: what was wrong with it (the error of a
log that could not be replayed; else a truncated or corrupt tail, unreadable records, no
frame at all, no frame of the vehicle's signal map: a log of another DBC). Then the DTCs at
the end (confirmed, pending, permanent), the first pending and confirmed time and size of
each code (``dtc_timeline``), readiness per monitor, the samples and the share decided
(``decided_share``: of the samples of a running engine with all inputs, those the
classifier decided, not ``unknown``), unknown inputs, bad frames.
"""

from __future__ import annotations

import csv
import html
import io
import re
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from infra.atomic_file import write_bytes_atomically, write_text_atomically
from service.diagnostics.dtc_table import FAMILY_DTC
from service.replay.fleet import LogOutcome
from service.replay.report import ENGINE_OFF, EPOCH_LIKE_S, NO_SAMPLE, NOT_ENABLED, UNKNOWN

__all__ = [
    "DTC_COLUMNS",
    "FleetSummary",
    "LOG_COLUMNS",
    "ParquetUnavailable",
    "summarise",
    "vehicle_of",
    "write_summary",
]

_VIN = re.compile(r"(?<![A-HJ-NPR-Z0-9])[A-HJ-NPR-Z0-9]{17}(?![A-HJ-NPR-Z0-9])")
"""17 characters of a VIN (no I, O, Q), in a file or folder name."""
_DTC_KINDS = ("pending", "confirmed")
READINESS = tuple(f"readiness_{family.value}" for family in FAMILY_DTC)

# (name, type): str, int, float, bool; None is an empty CSV cell and a Parquet null
LOG_COLUMNS: tuple[tuple[str, str], ...] = (
    ("vehicle", "str"),
    ("log", "str"),
    ("status", "str"),
    ("problem", "str"),
    ("format", "str"),
    ("records", "int"),
    ("start_s", "float"),
    ("end_s", "float"),
    ("samples", "int"),
    ("decided_share", "float"),
    ("unknown_samples", "int"),
    ("no_sample_periods", "int"),
    ("engine_off_samples", "int"),
    ("unknown_inputs", "int"),
    ("frames", "int"),
    ("bad_frames", "int"),
    ("bad_frames_by_reason", "str"),
    ("ignored_frames", "int"),
    ("unreadable_records", "int"),
    ("confirmed", "str"),
    ("pending", "str"),
    ("permanent", "str"),
    ("dtc_timeline", "str"),
    *((name, "bool") for name in READINESS),
)
DTC_COLUMNS: tuple[tuple[str, str], ...] = (
    ("vehicle", "str"),
    ("log", "str"),
    ("code", "str"),
    ("kind", "str"),
    ("t_s", "float"),
    ("size_percent", "float"),
    ("description", "str"),
)


class ParquetUnavailable(RuntimeError):
    """pyarrow is not installed: the Parquet files are not written."""


@dataclass(frozen=True)
class FleetSummary:
    logs: list[dict[str, Any]]
    dtcs: list[dict[str, Any]]


def vehicle_of(log_path: str) -> str:
    """A VIN in the log's file or folder names (the nearest), else the file's name."""
    path = Path(log_path)
    for part in (path.name, *(p.name for p in path.parents)):
        match = _VIN.search(part.upper())
        if match:
            return match.group(0)
    return path.name


def summarise(outcomes: Iterable[LogOutcome]) -> FleetSummary:
    logs: list[dict[str, Any]] = []
    dtcs: list[dict[str, Any]] = []
    for outcome in outcomes:
        vehicle = vehicle_of(outcome.path)
        if outcome.report is None:
            row: dict[str, Any] = {name: None for name, _ in LOG_COLUMNS}
            row.update(
                vehicle=vehicle, log=outcome.path, status="error", problem=outcome.error or ""
            )
            logs.append(row)
            continue
        logs.append(_log_row(vehicle, outcome.path, outcome.report))
        dtcs.extend(_dtc_rows(vehicle, outcome.path, outcome.report))
    return FleetSummary(logs, dtcs)


def _origin(report: dict[str, Any]) -> float:
    start = report["log"].get("start_s")
    return float(start) if isinstance(start, int | float) and start >= EPOCH_LIKE_S else 0.0


def _log_row(vehicle: str, path: str, report: dict[str, Any]) -> dict[str, Any]:
    info, counters = report["log"], report["counters"]
    states = Counter(s["state"] for s in report["samples"])
    unknown = states[UNKNOWN]
    undecided = (UNKNOWN, NO_SAMPLE, ENGINE_OFF, NOT_ENABLED)
    decided = sum(n for state, n in states.items() if state not in undecided)
    by_reason = counters.get("bad_frames_by_reason") or {}
    origin = _origin(report)
    timeline = []
    for event in report["events"]:
        if event["code"] and event["kind"] in _DTC_KINDS:
            size = event["size_percent"]
            timeline.append(
                f"{event['code']} {event['kind']} t={event['t_s'] - origin:.1f} s"
                + ("" if size is None else f" {size:+.1f} %")
            )
    row: dict[str, Any] = {
        "vehicle": vehicle,
        "log": path,
        "status": "ok",
        "problem": "; ".join(
            note for note in (report.get("integrity"), _problem(info, counters)) if note
        ),
        "format": info.get("format"),
        "records": info.get("records"),
        "start_s": _float(info.get("start_s")),
        "end_s": _float(info.get("end_s")),
        "samples": len(report["samples"]),
        "decided_share": decided / (decided + unknown) if decided + unknown else None,
        "unknown_samples": unknown,
        "no_sample_periods": states[NO_SAMPLE],
        "engine_off_samples": states[ENGINE_OFF],
        "unknown_inputs": counters.get("unknown_inputs"),
        "frames": counters.get("frames"),
        "bad_frames": counters.get("bad_frames"),
        "bad_frames_by_reason": " ".join(f"{k}={v}" for k, v in sorted(by_reason.items())),
        "ignored_frames": counters.get("ignored_frames"),
        "unreadable_records": counters.get("unreadable_records"),
        "confirmed": " ".join(report["dtcs"].get("confirmed", [])),
        "pending": " ".join(report["dtcs"].get("pending", [])),
        "permanent": " ".join(report["dtcs"].get("permanent", [])),
        "dtc_timeline": "; ".join(timeline),
    }
    for family in FAMILY_DTC:
        row[f"readiness_{family.value}"] = report["readiness"].get(family.value)
    return row


def _problem(info: dict[str, Any], counters: dict[str, Any]) -> str:
    """What was wrong with a log that could be replayed ('' for nothing)."""
    notes = []
    records = info.get("records") or 0
    if info.get("unreadable_tail"):
        notes.append(
            f"truncated or corrupt: the rest of the file unreadable after {records} frames"
        )
    elif counters.get("unreadable_records"):
        notes.append(f"{counters['unreadable_records']} unreadable records skipped")
    if not records:
        notes.append("no frames" if info.get("format") != "pid-csv" else "no rows")
    elif info.get("format") != "pid-csv":
        frames, bad = counters.get("frames") or 0, counters.get("bad_frames") or 0
        if frames == 0 and bad == 0:
            notes.append(
                f"no frame of this vehicle's signal map among {records} frames "
                "(a log of another DBC?)"
            )
        elif bad > frames:
            notes.append(
                f"{bad} of {bad + frames} sensor frames bad (a log of another DBC, "
                "or another protection?)"
            )
    if info.get("format") != "pid-csv" and records and not counters.get("samples"):
        notes.append("no sample")
    return "; ".join(notes)


def _dtc_rows(vehicle: str, path: str, report: dict[str, Any]) -> list[dict[str, Any]]:
    origin = _origin(report)
    return [
        {
            "vehicle": vehicle,
            "log": path,
            "code": event["code"],
            "kind": event["kind"],
            "t_s": event["t_s"] - origin,
            "size_percent": event["size_percent"],
            "description": event["description"],
        }
        for event in report["events"]
        if event["code"] and event["kind"] in _DTC_KINDS
    ]


def _float(value: object) -> float | None:
    return float(value) if isinstance(value, int | float) else None


def _cell(value: object) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)  # a float as its shortest repr


def csv_text(rows: Sequence[dict[str, Any]], columns: Sequence[tuple[str, str]]) -> str:
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow([name for name, _ in columns])
    for row in rows:
        writer.writerow([_cell(row.get(name)) for name, _ in columns])
    return out.getvalue()


def parquet_bytes(rows: Sequence[dict[str, Any]], columns: Sequence[tuple[str, str]]) -> bytes:
    """The rows as a Parquet file (raises :class:`ParquetUnavailable` without pyarrow)."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise ParquetUnavailable(
            "the Parquet summary needs pyarrow: pip install 'airpath-fdi[fleet]'"
        ) from None
    types = {"str": pa.string(), "int": pa.int64(), "float": pa.float64(), "bool": pa.bool_()}
    schema = pa.schema([(name, types[kind]) for name, kind in columns])
    table = pa.Table.from_pylist([{n: r.get(n) for n, _ in columns} for r in rows], schema)
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink, compression="zstd")
    return bytes(sink.getvalue().to_pybytes())


FILES = {
    "logs_csv": "fleet-logs.csv",
    "dtcs_csv": "fleet-dtcs.csv",
    "logs_parquet": "fleet-logs.parquet",
    "dtcs_parquet": "fleet-dtcs.parquet",
    "overview": "fleet-overview.html",
}


def write_summary(summary: FleetSummary, folder: Path) -> tuple[list[Path], str | None]:
    """The summary's files in ``folder`` (created); and why the Parquet files are missing,
    if they are."""
    folder.mkdir(parents=True, exist_ok=True)
    tables = (("logs", summary.logs, LOG_COLUMNS), ("dtcs", summary.dtcs, DTC_COLUMNS))
    written = []
    for key, rows, columns in tables:
        path = folder / FILES[f"{key}_csv"]
        write_text_atomically(path, csv_text(rows, columns))
        written.append(path)
    missing = None
    try:
        parquet = [(key, parquet_bytes(rows, columns)) for key, rows, columns in tables]
    except ParquetUnavailable as exc:
        parquet, missing = [], str(exc)
    for key, data in parquet:
        path = folder / FILES[f"{key}_parquet"]
        write_bytes_atomically(path, data)
        written.append(path)
    path = folder / FILES["overview"]
    write_text_atomically(path, overview_html(summary))
    written.append(path)
    return written, missing


_STYLE = """
body{font:13px/1.35 system-ui,sans-serif;margin:1.2em;color:#222}
h1{font-size:18px;margin:0 0 .4em}h2{font-size:14px;margin:1em 0 .3em}
table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:2px 6px;text-align:left;
vertical-align:top}th{background:#f0f0f0}td.n{text-align:right}
tr.error td{background:#fde2e2}tr.warn td{background:#fff4d6}tr.dtc td{background:#e8f0fe}
.k{display:inline-block;margin-right:1.5em}
"""


def overview_html(summary: FleetSummary) -> str:
    """One page: the fleet's totals, the DTCs by code, and a line per log."""
    e = html.escape
    logs = summary.logs
    ok = [r for r in logs if r["status"] == "ok"]
    failed = len(logs) - len(ok)
    flagged = [r for r in ok if r["problem"]]
    vehicles = sorted({r["vehicle"] for r in logs})
    with_confirmed = [r for r in ok if r["confirmed"]]
    codes = Counter(
        (code, kind)
        for r in ok
        for kind in ("confirmed", "pending")
        for code in (r[kind] or "").split()
    )
    samples = sum(r["samples"] or 0 for r in ok)
    decided = [r["decided_share"] for r in ok if r["decided_share"] is not None]
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8"><title>Fleet replay</title>',
        f"<style>{_STYLE}</style></head><body>",
        "<h1>Fleet replay: air-path diagnosis of recorded drives</h1>",
        "<p>",
        f'<span class="k"><b>{len(logs)}</b> logs of <b>{len(vehicles)}</b> vehicles</span>',
        f'<span class="k"><b>{len(ok)}</b> replayed, <b>{failed}</b> not readable, '
        f"<b>{len(flagged)}</b> with a problem</span>",
        f'<span class="k"><b>{len(with_confirmed)}</b> with a confirmed DTC</span>',
        f'<span class="k"><b>{samples}</b> sample periods; decided '
        + (f"{min(decided):.1%}-{max(decided):.1%}" if decided else "-")
        + " of the samples per log</span>",
        "</p>",
        "<h2>DTCs at the end of the logs</h2>",
    ]
    if codes:
        parts.append("<table><tr><th>code</th><th>status</th><th>logs</th></tr>")
        for (code, kind), n in sorted(codes.items()):
            parts.append(f'<tr><td>{e(code)}</td><td>{e(kind)}</td><td class="n">{n}</td></tr>')
        parts.append("</table>")
    else:
        parts.append("<p>none</p>")
    parts += [
        "<h2>Logs</h2>",
        "<table><tr><th>vehicle</th><th>log</th><th>status / problem</th><th>DTCs "
        "(first pending, confirmed: time, size)</th><th>decided</th><th>unknown inputs</th>"
        "<th>bad frames</th><th>readiness (complete)</th></tr>",
    ]
    for r in logs:
        css = (
            "error"
            if r["status"] == "error"
            else "warn"
            if r["problem"]
            else "dtc"
            if r["confirmed"] or r["pending"]
            else ""
        )
        ready = " ".join(name.removeprefix("readiness_") for name in READINESS if r.get(name))
        share = "" if r["decided_share"] is None else f"{r['decided_share']:.1%}"
        parts.append(
            f'<tr class="{css}"><td>{e(r["vehicle"])}</td><td>{e(r["log"])}</td>'
            f"<td>{e(r['status'])}{': ' + e(r['problem']) if r['problem'] else ''}</td>"
            f'<td>{e(r["dtc_timeline"] or "")}</td><td class="n">{share}</td>'
            f'<td class="n">{_cell(r["unknown_inputs"])}</td>'
            f'<td class="n">{_cell(r["bad_frames"])}</td><td>{e(ready)}</td></tr>'
        )
    parts += ["</table>", "</body></html>", ""]
    return "\n".join(parts)
