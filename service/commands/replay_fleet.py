"""``fdi-service replay`` over many logs (files, folders, globs): a report per log and the
fleet summary, in this process, local worker processes (``--workers N``) or on a Dask cluster
(``--scheduler``); service/replay/fleet.py and summary.py, docs/fleet.md."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from infra.workers import SweepError, add_options, open_sweep
from service.classifier.model_io import ModelFileError
from service.replay.fleet import PRELOAD, find_logs, plan, quiet_worker, run_fleet
from service.replay.summary import summarise, write_summary
from service.settings import ServiceSettings

__all__ = ["add_fleet_arguments", "is_fleet", "run_fleet_command"]

DEFAULT_SUMMARY = Path("fleet-summary")


def add_fleet_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group(
        "many logs (a fleet)",
        "given more than one LOG, a folder or a glob, or any of these options: a report per log "
        "(LOG.report.json, no plot) and the fleet summary (docs/fleet.md)",
    )
    group.add_argument(
        "--summary",
        type=Path,
        metavar="DIR",
        help=f"the fleet summary's folder (default: ./{DEFAULT_SUMMARY}): fleet-logs and "
        "fleet-dtcs as .csv and .parquet (the fleet extra: pyarrow), fleet-overview.html",
    )
    group.add_argument(
        "--report-dir",
        type=Path,
        metavar="DIR",
        help="the per-log reports in DIR, at the logs' places under their common folder "
        "(default: beside each log)",
    )
    group.add_argument(
        "--force",
        action="store_true",
        help="replay every log, also those whose report is up to date (same log, model, "
        "settings and software version)",
    )
    add_options(parser, 1, "fleet replay")


def is_fleet(args: argparse.Namespace) -> bool:
    logs: list[Path] = args.log
    return (
        len(logs) > 1
        or args.summary is not None
        or args.report_dir is not None
        or args.workers != 1
        or args.scheduler is not None
        or any(p.is_dir() or (not p.exists() and any(c in str(p) for c in "*?[")) for p in logs)
    )


def run_fleet_command(args: argparse.Namespace, settings: ServiceSettings) -> int:
    name = "fdi-service replay"
    if args.report is not None or args.plot is not None:
        print(f"{name}: --report and --plot are for one log; many: --report-dir", file=sys.stderr)
        return 2
    if args.workers < 1:
        print(f"{name}: --workers {args.workers}: need at least 1", file=sys.stderr)
        return 2
    logs = find_logs(args.log)
    if not logs:
        print(f"{name}: no log in {' '.join(map(str, args.log))}", file=sys.stderr)
        return 2
    try:
        tasks = plan(
            logs,
            settings,
            report_dir=args.report_dir,
            log_format=args.log_format,
            force=args.force,
            fast=not args.per_frame,
        )
    except ModelFileError as exc:
        print(f"{name}: {exc}", file=sys.stderr)
        return 2
    started = time.perf_counter()
    outcomes = []
    try:
        with open_sweep(args.workers, args.scheduler, quiet_worker, preload=PRELOAD) as sweep:
            print(f"{len(tasks)} log(s), {sweep.where}", file=sys.stderr)
            for k, outcome in enumerate(run_fleet(tasks, sweep.map), 1):
                outcomes.append(outcome)
                what = "up to date" if outcome.reused else outcome.error or "replayed"
                if not args.no_progress:
                    print(f"[{k}/{len(tasks)}] {outcome.path}: {what}", file=sys.stderr)
    except SweepError as exc:
        print(f"{name}: --scheduler: {exc}", file=sys.stderr)
        return 2
    summary = summarise(outcomes)
    folder = args.summary or DEFAULT_SUMMARY
    try:
        written, missing = write_summary(summary, folder)
    except OSError as exc:
        print(f"{name}: --summary {folder}: {exc}", file=sys.stderr)
        return 1
    if missing:
        print(f"{name}: {missing}", file=sys.stderr)
    failed = sum(1 for o in outcomes if o.report is None)
    reused = sum(1 for o in outcomes if o.reused)
    print(
        f"{len(outcomes)} log(s): {len(outcomes) - failed - reused} replayed, {reused} up to "
        f"date, {failed} not readable; {time.perf_counter() - started:.1f} s"
    )
    for path in written:
        print(f"summary    {path}")
    return 0
