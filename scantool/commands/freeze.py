"""``obd-scan freeze``: the freeze frames (mode 02) each ECU stored with its DTCs."""

from __future__ import annotations

import argparse

from scantool import render
from scantool.command import add_obd_options, finish, open_client
from scantool.scan import EcuReport, ScanResult, read_freeze_frames


def add_parser(subparsers: argparse._SubParsersAction, summary: str) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "freeze",
        help=summary,
        description="Read mode 02 frames 0, 1, ... from each ECU that answers.",
    )
    add_obd_options(parser)
    parser.set_defaults(func=run)
    return parser


def _frames(report: EcuReport) -> list[str]:
    if not report.freeze_frames:
        return ["no freeze frame stored"]
    lines = []
    for frame, values in report.freeze_frames.items():
        lines.append(f"frame {frame}")
        lines.extend(f"  {render.value_line(v)}" for v in values)
    return lines


def format_frames(result: ScanResult) -> list[str]:
    return render.report_lines(result, _frames)


def run(args: argparse.Namespace) -> int:
    with open_client(args) as client:
        result = ScanResult(client.bus_name)
        if args.ecu is not None:
            ecus = [args.ecu]
        else:
            ecus = [a.ecu_id for a in client.request(b"\x02\x00\x00")]
        for ecu_id in ecus:
            read_freeze_frames(client, result, ecu_id)
    return finish(args, result, format_frames, "mode 02")
