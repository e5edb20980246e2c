"""What every ``obd-scan`` command shares: options, the bus it opens, exit codes, output."""

from __future__ import annotations

import argparse
import enum
import json
import logging
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import can
import can.cli

from infra.reopening_bus import close_bus
from scantool.client import DEFAULT_TIMEOUT_S, RESPONSE_IDS, ObdClient
from scantool.scan import ScanResult

__all__ = [
    "ExitCode",
    "BusUnavailable",
    "add_bus_options",
    "add_obd_options",
    "parse_ecu",
    "open_bus",
    "open_client",
    "print_json",
    "outcome",
    "finish",
]


log = logging.getLogger(__name__)


class ExitCode(enum.IntEnum):
    """Exit status of ``obd-scan`` (docs/scantool.md lists them)."""

    OK = 0
    ERROR = 1  # an answer that cannot be decoded, or another failure
    USAGE = 2  # bad options (argparse's own code)
    NO_ANSWER = 3  # no ECU answered within the timeout
    NEGATIVE_RESPONSE = 4  # every ECU that answered refused (7F SID NRC)
    BUS_ERROR = 5  # the bus could not be opened or written
    ABORTED = 6  # clear not confirmed


class BusUnavailable(RuntimeError):
    pass


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text!r}")
    return value


def parse_ecu(text: str) -> int:
    """An ECU by its response ID (``7E8``) or its physical request ID (``7E0``), in hex."""
    try:
        number = int(text, 16)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a hex CAN ID: {text!r} (e.g. 7E8)") from None
    if 0x7E0 <= number <= 0x7E7:
        number += 8
    if number not in RESPONSE_IDS:
        raise argparse.ArgumentTypeError(
            f"--ecu {text}: OBD ECUs answer on 7E8-7EF (requests on 7E0-7E7)"
        )
    return number


def add_bus_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="machine-readable JSON output")
    # python-can's own options: -i/--interface, -c/--channel, -b/--bitrate, --bus-kwargs;
    # unset ones fall back to CAN_INTERFACE / CAN_CHANNEL / CAN_BITRATE and config files.
    can.cli.add_bus_arguments(parser)


def add_obd_options(parser: argparse.ArgumentParser, *, ecu: bool = True) -> None:
    add_bus_options(parser)
    parser.add_argument(
        "--timeout",
        type=_positive_float,
        default=DEFAULT_TIMEOUT_S,
        metavar="S",
        help=f"seconds to wait for answers after each request (default {DEFAULT_TIMEOUT_S}; "
        "ECUs answer within P2CAN = 0.05 s)",
    )
    if ecu:
        parser.add_argument(
            "--ecu",
            type=parse_ecu,
            default=None,
            metavar="ID",
            help="ask one ECU physically (7E8 or its request ID 7E0) instead of all",
        )


@contextmanager
def open_bus(args: argparse.Namespace) -> Iterator[can.BusABC]:
    try:
        bus = can.cli.create_bus_from_namespace(args)
    except (argparse.ArgumentError, can.CanError, OSError, ValueError) as exc:
        cause = exc.__cause__ or exc
        raise BusUnavailable(f"cannot open the CAN bus: {cause}") from exc
    try:
        yield bus
    finally:
        problem = close_bus(bus)  # e.g. a remote hub that went away first
        if problem is not None:
            log.warning("closing the bus: %s", problem)


# Answers come on 0x7E8-0x7EF: 0x7E8 with the low three bits free.
RESPONSE_FILTER: can.typechecking.CanFilter = {"can_id": 0x7E8, "can_mask": 0x7F8}


@contextmanager
def open_client(args: argparse.Namespace) -> Iterator[ObdClient]:
    with open_bus(args) as bus:
        try:
            # On a busy bus (sensor frames every 10 ms) the ISO-TP stacks need not see the rest.
            bus.set_filters([{**RESPONSE_FILTER, "extended": False}])
        except (can.CanError, NotImplementedError) as exc:
            log.info("no bus filters (%s): filtering in software", exc)
        with ObdClient(bus, timeout=args.timeout) as client:
            yield client


def print_json(data: Any) -> None:
    print(json.dumps(data, indent=2, default=str))


def finish(
    args: argparse.Namespace,
    result: ScanResult,
    text: Callable[[ScanResult], list[str]],
    what: str,
) -> int:
    """Print ``result`` (JSON with ``--json``, else ``text`` lines) and return the exit code."""
    if args.json:
        print_json(result.as_dict())
    elif result.answered:
        print("\n".join(text(result)))
    return int(outcome(result, what, args.timeout))


def outcome(result: ScanResult, what: str, timeout: float) -> ExitCode:
    """The exit code of a command's result; says on stderr when nothing answered."""
    if not result.answered:
        print(
            f"obd-scan: no answer to {what} from any ECU on {result.bus} (waited {timeout:g} s)",
            file=sys.stderr,
        )
        return ExitCode.NO_ANSWER
    if result.all_refused:
        return ExitCode.NEGATIVE_RESPONSE
    if any(r.errors for r in result.ecus.values()):
        return ExitCode.ERROR
    return ExitCode.OK
