"""``obd-scan info``: which ECUs answer, their name, VIN, monitor status and supported PIDs."""

from __future__ import annotations

import argparse

from scantool import render
from scantool.command import add_obd_options, open_client, outcome, print_json
from scantool.scan import ScanResult, read_info


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "info",
        help="ECUs on the bus: name, VIN, MIL and readiness, supported PIDs",
        description="Ask every ECU (functional requests on 0x7DF) who it is and what it supports.",
    )
    add_obd_options(parser, ecu=False)
    parser.set_defaults(func=run)


def format_info(result: ScanResult) -> list[str]:
    lines = [f"bus: {result.bus}"]
    for ecu_id in sorted(result.ecus):
        report = result.ecus[ecu_id]
        lines.append(render.ecu_heading(report))
        if report.vin:
            lines.append(f"  VIN             {report.vin}")
        if report.obd_standard:
            lines.append(f"  OBD standard    {report.obd_standard}")
        if report.status is not None:
            lines.append(f"  status          {render.status_line(report.status)}")
            lines.extend(
                f"  monitor         {line}" for line in render.readiness_lines(report.status)
            )
        if report.supported_pids:
            pids = " ".join(f"{p:02X}" for p in report.supported_pids)
            lines.append(f"  supported PIDs  {pids}")
        lines.extend(f"  {line}" for line in render.refusal_lines(report))
    return lines


def run(args: argparse.Namespace) -> int:
    with open_client(args) as client:
        result = read_info(client)
    if args.json:
        print_json(result.as_dict())
    elif result.answered:
        print("\n".join(format_info(result)))
    return int(outcome(result, "mode 01/09 requests", args.timeout))
