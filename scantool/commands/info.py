"""``obd-scan info``: which ECUs answer, their name, VIN, monitor status and supported PIDs."""

from __future__ import annotations

import argparse

from scantool import render
from scantool.command import add_obd_options, finish, open_client
from scantool.scan import EcuReport, ScanResult, read_info


def add_parser(subparsers: argparse._SubParsersAction, summary: str) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "info",
        help=summary,
        description="Ask every ECU (functional requests on 0x7DF) who it is and what it supports.",
    )
    add_obd_options(parser, ecu=False)
    parser.set_defaults(func=run)
    return parser


def _info(report: EcuReport) -> list[str]:
    lines = []
    if report.vin:
        lines.append(f"VIN             {report.vin}")
    if report.obd_standard:
        lines.append(f"OBD standard    {report.obd_standard}")
    if report.status is not None:
        lines.append(f"status          {render.status_line(report.status)}")
        lines.extend(f"monitor         {line}" for line in render.readiness_lines(report.status))
    if report.supported_pids:
        lines.append("supported PIDs  " + " ".join(f"{p:02X}" for p in report.supported_pids))
    return lines


def format_info(result: ScanResult) -> list[str]:
    return render.report_lines(result, _info)


def run(args: argparse.Namespace) -> int:
    with open_client(args) as client:
        result = read_info(client)
    return finish(args, result, format_info, "mode 01/09 requests")
