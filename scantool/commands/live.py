"""``obd-scan live [PID ...]``: live values at a chosen rate, as a table that updates in place
on a terminal and as plain lines (or JSON lines) otherwise."""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import TextIO

from scantool.command import ExitCode, add_obd_options, open_client, outcome
from scantool.decoders import PIDS, lookup_pid
from scantool.scan import ScanResult, read_live, read_supported_pids

# Manifold pressure, engine speed, intake air temperature, throttle: the classifier's inputs.
DEFAULT_PIDS = ("INTAKE_PRESSURE", "RPM", "INTAKE_TEMP", "THROTTLE_POS")


def _pid(text: str) -> int:
    try:
        return lookup_pid(text)
    except KeyError as exc:
        raise argparse.ArgumentTypeError(str(exc.args[0])) from None


def add_parser(subparsers: argparse._SubParsersAction, summary: str) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "live",
        help=summary,
        description="Poll mode 01 PIDs, given by name (rpm, map, INTAKE_TEMP) or hex number "
        "(0C), from every ECU that supports them.",
    )
    parser.add_argument("pids", nargs="*", type=_pid, metavar="PID", help="PIDs to show")
    add_obd_options(parser)
    parser.add_argument(
        "--rate", type=float, default=2.0, metavar="HZ", help="refreshes per second (default 2)"
    )
    parser.add_argument(
        "--count", type=int, default=0, metavar="N", help="stop after N refreshes (0: never)"
    )
    parser.set_defaults(func=run)
    return parser


class InPlaceTable:
    """Rewrites its previous lines on a terminal (ANSI cursor-up and erase-line)."""

    def __init__(self, stream: TextIO) -> None:
        self.stream = stream
        self.height = 0

    def show(self, lines: list[str]) -> None:
        if self.height:
            self.stream.write(f"\x1b[{self.height}F")
        for line in lines:
            self.stream.write(f"\x1b[2K{line}\n")
        self.height = len(lines)
        self.stream.flush()


def table_lines(sample: ScanResult, elapsed_s: float) -> list[str]:
    lines = [f"{'ECU':<5} {'PID':<3} {'name':<24} value      (t = {elapsed_s:.1f} s)"]
    for ecu_id in sorted(sample.ecus):
        for value in sample.ecus[ecu_id].values:
            lines.append(f"{ecu_id:03X}   {value.pid:02X}  {value.name:<24} {value.text}")
    return lines


def plain_lines(sample: ScanResult, elapsed_s: float) -> list[str]:
    return [
        f"{elapsed_s:.3f} {ecu_id:03X} {value.name} {value.text}"
        for ecu_id in sorted(sample.ecus)
        for value in sample.ecus[ecu_id].values
    ]


def run(args: argparse.Namespace) -> int:
    if args.rate <= 0:
        print("obd-scan: --rate must be positive", file=sys.stderr)
        return int(ExitCode.USAGE)
    wanted = args.pids or [lookup_pid(name) for name in DEFAULT_PIDS]
    with open_client(args) as client:
        found = ScanResult(client.bus_name)
        read_supported_pids(client, found, args.ecu)
        targets = {
            ecu_id: [p for p in wanted if p in report.supported_pids]
            for ecu_id, report in found.ecus.items()
        }
        for pid in wanted:
            if not any(pid in pids for pids in targets.values()):
                name = PIDS[pid].name if pid in PIDS else f"PID {pid:02X}"
                print(f"obd-scan: no ECU supports {name} (0x{pid:02X})", file=sys.stderr)
        targets = {ecu: pids for ecu, pids in targets.items() if pids}
        if not targets:
            return int(outcome(found, "mode 01 PIDs 00", args.timeout)) or int(ExitCode.NO_ANSWER)
        table = InPlaceTable(sys.stdout) if sys.stdout.isatty() and not args.json else None
        start = time.monotonic()
        refresh = 0
        last = found
        while args.count <= 0 or refresh < args.count:
            sample = read_live(client, targets)
            elapsed = time.monotonic() - start
            if args.json:
                print(json.dumps({"t_s": round(elapsed, 3), **sample.as_dict()}), flush=True)
            elif table is not None:
                table.show(table_lines(sample, elapsed))
            elif lines := plain_lines(sample, elapsed):
                print("\n".join(lines), flush=True)
            last = sample
            refresh += 1
            time.sleep(max(0.0, start + refresh / args.rate - time.monotonic()))
    return int(outcome(last, "mode 01", args.timeout))
