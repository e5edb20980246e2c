"""``obd-scan monitors``: on-board monitoring test results (mode 06) with units and limits."""

from __future__ import annotations

import argparse

from scantool import render
from scantool.command import add_obd_options, open_client, outcome, print_json
from scantool.scan import ScanResult, read_monitor_results


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "monitors",
        help="mode 06 test results: each monitor's test value against its limits",
        description="Read the supported monitor IDs, then every monitor's test results.",
    )
    add_obd_options(parser)
    parser.set_defaults(func=run)


def format_tests(result: ScanResult) -> list[str]:
    lines = [f"bus: {result.bus}"]
    for ecu_id in sorted(result.ecus):
        report = result.ecus[ecu_id]
        lines.append(render.ecu_heading(report))
        if not report.tests:
            lines.append("  no test results")
        lines.extend(f"  {render.test_line(t)}" for t in report.tests)
        lines.extend(f"  {line}" for line in render.refusal_lines(report))
    return lines


def run(args: argparse.Namespace) -> int:
    with open_client(args) as client:
        result = ScanResult(client.bus_name)
        read_monitor_results(client, result, args.ecu)
    if args.json:
        print_json(result.as_dict())
    elif result.answered:
        print("\n".join(format_tests(result)))
    return int(outcome(result, "mode 06", args.timeout))
