"""``obd-scan dtc``: confirmed, pending and permanent DTCs with their description and size."""

from __future__ import annotations

import argparse

from scantool import render
from scantool.command import add_obd_options, finish, open_client
from scantool.scan import DTC_MODES, EcuReport, ScanResult, read_dtcs


def add_parser(subparsers: argparse._SubParsersAction, summary: str) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "dtc",
        help=summary,
        description="Read modes 03, 07 and 0A; for an ECU with DTCs also its freeze frames "
        "(mode 02) and on-board test results (mode 06), which give the fault's size.",
    )
    add_obd_options(parser, ecu=False)
    parser.add_argument(
        "--no-details", action="store_true", help="codes only: skip freeze frames and mode 06"
    )
    parser.set_defaults(func=run)
    return parser


def _dtc_lines(report: EcuReport, kind: str, detailed: set[str]) -> list[str]:
    """Lines of one DTC list; a code's size and freeze frame only where it is first listed."""
    entries = report.dtcs.get(kind)
    if entries is None:
        return [f"{kind:<10} (no answer)"]
    if not entries:
        return [f"{kind:<10} none"]
    lines = []
    for dtc in entries:
        # A code outside the table is shown alone: a guessed text would mislead.
        lines.append(f"{kind:<10} {dtc['code']}  {dtc['description'] or ''}".rstrip())
        if dtc["code"] in detailed:
            continue
        detailed.add(dtc["code"])
        for test in report.related_tests(dtc["code"]):
            lines.append(f"{'':<10}   size: {render.test_line(test)}")
        frame = report.freeze_frame_of(dtc["code"])
        if frame is not None:
            shown = ", ".join(f"{v.name} {v.text}" for v in frame[1] if v.pid != 0x02)
            lines.append(f"{'':<10}   freeze frame {frame[0]}: {shown}")
    return lines


def _dtcs(report: EcuReport) -> list[str]:
    lines = []
    if report.status is not None:
        lines.append(f"status     {render.status_line(report.status)}")
    detailed: set[str] = set()
    for kind in DTC_MODES:
        lines.extend(_dtc_lines(report, kind, detailed))
    return lines


def format_dtcs(result: ScanResult) -> list[str]:
    return render.report_lines(result, _dtcs)


def run(args: argparse.Namespace) -> int:
    with open_client(args) as client:
        result = read_dtcs(client, details=not args.no_details)
    return finish(args, result, format_dtcs, "modes 03/07/0A")
