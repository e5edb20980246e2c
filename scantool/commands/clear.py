"""``obd-scan clear``: mode 04, clear DTCs, freeze frames and test results (not permanent
DTCs, which only the ECU itself erases), after asking the user unless ``--yes``."""

from __future__ import annotations

import argparse
import sys

from scantool import render
from scantool.command import ExitCode, add_obd_options, open_client, outcome, print_json
from scantool.scan import clear_dtcs


def add_parser(subparsers: argparse._SubParsersAction, summary: str) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "clear",
        help=summary,
        description="Clear confirmed and pending DTCs, freeze frames and mode 06 results. "
        "The MIL goes off and readiness monitors restart; permanent DTCs stay.",
    )
    add_obd_options(parser)
    parser.add_argument("-y", "--yes", action="store_true", help="do not ask for confirmation")
    parser.set_defaults(func=run)
    return parser


def confirmed(target: str) -> bool:
    if not sys.stdin.isatty():
        print("obd-scan: clear needs --yes when not run from a terminal", file=sys.stderr)
        return False
    answer = input(f"Clear DTCs, freeze frames and test results on {target}? [y/N] ")
    return answer.strip().lower() in ("y", "yes")


def run(args: argparse.Namespace) -> int:
    target = "all ECUs" if args.ecu is None else f"ECU 0x{args.ecu:03X}"
    if not args.yes and not confirmed(target):
        print("obd-scan: nothing cleared", file=sys.stderr)
        return int(ExitCode.ABORTED)
    with open_client(args) as client:
        result = clear_dtcs(client, args.ecu)
    if args.json:
        print_json(result.as_dict())
    else:
        for ecu_id in sorted(result.ecus):
            report = result.ecus[ecu_id]
            state = "cleared" if report.cleared else "NOT cleared"
            print(f"{render.ecu_heading(report)}: {state}")
            for line in render.refusal_lines(report):
                print(f"  {line}")
    return int(outcome(result, "mode 04", args.timeout))
