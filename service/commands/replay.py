"""``fdi-service replay LOG``: diagnose a recorded drive into a report and a plot."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from infra.atomic_file import write_bytes_atomically, write_text_atomically
from service.classifier.model_io import ModelFileError
from service.commands.replay_fleet import add_fleet_arguments, is_fleet, run_fleet_command
from service.commands.run import add_settings_arguments, settings_from_args
from service.replay.log_source import SUFFIXES, LogReadError
from service.replay.plot import PlotUnavailable, plot_replay
from service.replay.run import FORMATS, replay_log
from service.settings import LIVE_ONLY_SETTINGS, SettingsError

__all__ = ["add_parser", "run"]


def add_parser(sub: Any, summary: str) -> argparse.ArgumentParser:
    parser: argparse.ArgumentParser = sub.add_parser(
        "replay",
        help=summary,
        description=(
            "Feed the sensor frames of a recorded CAN log through the live service's pipeline "
            "(checks, signal map, sampler on the log's time stamps, classifier with on-line "
            "adaptation, DTC memory), as fast as possible, and write the DTC timeline, the "
            "counters and the samples as JSON and a PNG plot. Any log python-can reads: "
            f"{', '.join(SUFFIXES)} (.mf4 needs asammdf), also gzipped; or an OBD-II PID log "
            "(a CSV of polled PIDs, as OBD loggers and apps write them), its columns given "
            "by the settings file's [fdi-service.pid_log] table (docs/hardware.md)."
        ),
        epilog="example: engine-sim run -i virtual --speed max --duration 120 "
        "--fault leak:0.1@30s --log drive.blf && fdi-service replay drive.blf",
    )
    parser.add_argument(
        "log",
        type=Path,
        nargs="+",
        metavar="LOG",
        help="the CAN log or OBD-II PID log to diagnose; or many, folders, globs: a fleet",
    )
    parser.add_argument(
        "--format",
        choices=FORMATS,
        default="auto",
        dest="log_format",
        help="the log's format: 'can' (python-can's formats, by suffix), 'pid-csv' (an OBD-II "
        "PID log), or 'auto' (default): a .csv file whose header is not python-can's CAN log "
        "header is a PID log",
    )
    parser.add_argument(
        "--report",
        type=Path,
        metavar="FILE",
        help="the JSON report (default: LOG with .report.json)",
    )
    parser.add_argument(
        "--plot", type=Path, metavar="FILE", help="the PNG plot (default: LOG with .report.png)"
    )
    parser.add_argument("--no-plot", action="store_true", help="write no plot")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_settings_arguments(parser, skip=LIVE_ONLY_SETTINGS)
    add_fleet_arguments(parser)
    parser.set_defaults(func=run)
    return parser


def _beside(log: Path, suffix: str) -> Path:
    return log.with_name(log.name + suffix)


def run(args: argparse.Namespace) -> int:
    name = "fdi-service replay"
    try:
        # No state directory is read or written; the field is required of live settings.
        settings = settings_from_args(args, state_dir=Path("."))
    except SettingsError as exc:
        print(f"{name}: {exc}", file=sys.stderr)
        return 2
    if is_fleet(args):
        return run_fleet_command(args, settings)
    args.log = args.log[0]
    try:
        report = replay_log(
            args.log,
            settings,
            progress=not args.no_progress and sys.stderr.isatty(),
            log_format_name=args.log_format,
        )
    except (LogReadError, ModelFileError, SettingsError) as exc:
        print(f"{name}: {exc}", file=sys.stderr)
        return 2
    report_path = args.report or _beside(args.log, ".report.json")
    try:
        text = json.dumps(report.to_dict(), indent=1, allow_nan=False) + "\n"
        write_text_atomically(report_path, text)
    except OSError as exc:
        print(f"{name}: --report {report_path}: {exc}", file=sys.stderr)
        return 1
    plot_path = None if args.no_plot else args.plot or _beside(args.log, ".report.png")
    if plot_path is not None:
        try:
            write_bytes_atomically(plot_path, plot_replay(report))
        except PlotUnavailable as exc:
            print(f"{name}: {exc}", file=sys.stderr)
            return 1
        except OSError as exc:
            print(f"{name}: --plot {plot_path}: {exc}", file=sys.stderr)
            return 1
    if args.json:
        print(json.dumps(report.to_dict(), indent=2))
    else:
        print("\n".join(report.text_lines()))
        print(f"report     {report_path}" + (f"\nplot       {plot_path}" if plot_path else ""))
    return 0
