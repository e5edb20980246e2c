"""``obd-scan``: an ISO 15765-4 OBD-II scan tool; one small module per subcommand."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from infra.logs import add_verbose_argument, configure_logging
from scantool.client import BusWriteError
from scantool.command import BusUnavailable, ExitCode
from scantool.commands import clear, dtc, elm327, freeze, info, live, monitors, sniff


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="obd-scan",
        description="OBD-II scan tool for ISO 15765-4 CAN (11-bit IDs, 0x7DF / 0x7E0-0x7EF).",
        epilog="Exit status: 0 success, 1 error, 2 bad options, 3 no answer, "
        "4 negative response, 5 bus unavailable, 6 clear not confirmed.",
    )
    add_verbose_argument(parser)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in (info, live, dtc, freeze, monitors, clear, sniff, elm327):
        module.add_parser(sub)
    args = parser.parse_args(argv)
    configure_logging(args.verbose)
    try:
        return int(args.func(args) or 0)
    except (BusUnavailable, BusWriteError) as exc:
        print(f"obd-scan: {exc}", file=sys.stderr)
        return int(ExitCode.BUS_ERROR)
    except KeyboardInterrupt:
        return int(ExitCode.OK)


if __name__ == "__main__":
    raise SystemExit(main())
