"""``obd-scan``: an ISO 15765-4 OBD-II scan tool; one small module per subcommand
(scantool/commands/).

Only the subcommand asked for is imported (:mod:`infra.cli`); the others appear in ``--help``
by name and summary.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from infra.cli import Subcommand, parse_command_line, run_subcommand
from infra.logs import add_verbose_argument, configure_logging
from scantool.client import BusWriteError
from scantool.command import BusUnavailable, ExitCode

COMMANDS: dict[str, Subcommand] = {
    "info": Subcommand(
        "scantool.commands.info:add_parser",
        "ECUs on the bus: name, VIN, MIL and readiness, supported PIDs",
    ),
    "live": Subcommand(
        "scantool.commands.live:add_parser",
        "live values (default: manifold pressure, engine speed, intake temperature, throttle)",
    ),
    "dtc": Subcommand(
        "scantool.commands.dtc:add_parser",
        "confirmed, pending and permanent DTCs, with the fault size the ECU reports",
    ),
    "freeze": Subcommand(
        "scantool.commands.freeze:add_parser",
        "freeze frames: the conditions stored when a DTC was set",
    ),
    "monitors": Subcommand(
        "scantool.commands.monitors:add_parser",
        "mode 06 test results: each monitor's test value against its limits",
    ),
    "clear": Subcommand(
        "scantool.commands.clear:add_parser",
        "clear DTCs and stored diagnostic values (mode 04)",
    ),
    "sniff": Subcommand(
        "scantool.commands.sniff:add_parser",
        "show the bus traffic decoded with the DBC (sensor and fault frames)",
    ),
    "uds": Subcommand(
        "scantool.commands.uds:add_parser",
        "UDS (ISO 14229) on one ECU through udsoncan: read-dtc, read-did, routine",
    ),
    "elm327": Subcommand(
        "scantool.commands.elm327:add_parser",
        "a virtual ELM327 adapter (serial pseudo-terminal and TCP) for OBD apps",
    ),
}
"""Subcommand -> its parser's module and function, and its one-line summary."""


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="obd-scan",
        description="OBD-II scan tool for ISO 15765-4 CAN (11-bit IDs, 0x7DF / 0x7E0-0x7EF).",
        epilog="Exit status: 0 success, 1 error, 2 bad options, 3 no answer, "
        "4 negative response, 5 bus unavailable, 6 clear not confirmed.",
    )
    add_verbose_argument(parser)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = _parser()
    args = parse_command_line(parser, COMMANDS, argv)
    configure_logging(args.verbose)
    try:
        return run_subcommand(parser, args)
    except (BusUnavailable, BusWriteError) as exc:
        print(f"obd-scan: {exc}", file=sys.stderr)
        return int(ExitCode.BUS_ERROR)
    except KeyboardInterrupt:
        return int(ExitCode.OK)


if __name__ == "__main__":
    raise SystemExit(main())
