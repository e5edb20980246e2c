"""``obd-scan``: an ISO 15765-4 OBD-II scan tool; one small module per subcommand."""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence

from scantool import (
    clear_cli,
    dtc_cli,
    freeze_cli,
    info_cli,
    live_cli,
    monitors_cli,
    sniff_cli,
)
from scantool.client import BusWriteError
from scantool.command import BusUnavailable, ExitCode
from scantool.elm327 import cli as elm327_cli


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="obd-scan",
        description="OBD-II scan tool for ISO 15765-4 CAN (11-bit IDs, 0x7DF / 0x7E0-0x7EF).",
        epilog="Exit status: 0 success, 1 error, 2 bad options, 3 no answer, "
        "4 negative response, 5 bus unavailable, 6 clear not confirmed.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in (
        info_cli,
        live_cli,
        dtc_cli,
        freeze_cli,
        monitors_cli,
        clear_cli,
        sniff_cli,
        elm327_cli,
    ):
        module.add_parser(sub)
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG
        if args.verbose > 1
        else logging.INFO
        if args.verbose
        else logging.WARNING,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    try:
        return int(args.func(args) or 0)
    except (BusUnavailable, BusWriteError) as exc:
        print(f"obd-scan: {exc}", file=sys.stderr)
        return int(ExitCode.BUS_ERROR)
    except KeyboardInterrupt:
        return int(ExitCode.OK)


if __name__ == "__main__":
    raise SystemExit(main())
