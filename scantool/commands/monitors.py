"""``obd-scan monitors``: on-board monitoring test results (mode 06) with units and limits."""

from __future__ import annotations

import argparse

from scantool import render
from scantool.command import add_obd_options, finish, open_client
from scantool.scan import EcuReport, ScanResult, read_monitor_results


def add_parser(subparsers: argparse._SubParsersAction, summary: str) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "monitors",
        help=summary,
        description="Read the supported monitor IDs, then every monitor's test results.",
    )
    add_obd_options(parser)
    parser.set_defaults(func=run)
    return parser


def _tests(report: EcuReport) -> list[str]:
    return [render.test_line(t) for t in report.tests] or ["no test results"]


def format_tests(result: ScanResult) -> list[str]:
    return render.report_lines(result, _tests)


def run(args: argparse.Namespace) -> int:
    with open_client(args) as client:
        result = ScanResult(client.bus_name)
        read_monitor_results(client, result, args.ecu)
    return finish(args, result, format_tests, "mode 06")
