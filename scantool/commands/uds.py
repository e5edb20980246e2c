"""``obd-scan uds``: UDS (ISO 14229) on one ECU's physical address through udsoncan.

``read-dtc`` (0x19: DTCs by status mask, with ``--details`` their snapshot and extended
data), ``read-did DID...`` (0x22, several DIDs in one request), ``routine start|results
ROUTINE`` (0x31, in the extended session after SecurityAccess). ``--session extended`` and
``--unlock`` (0x27 with the secret of ``$OBD_SCAN_UDS_SECRET``) apply to any of them.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import udsoncan
from udsoncan.client import Client
from udsoncan.exceptions import NegativeResponseException, TimeoutException
from udsoncan.ResponseCode import ResponseCode

from dbc.uds import DIDS, KEY_ALGORITHMS, ROUTINES, SESSION_DEFAULT, SESSION_EXTENDED
from scantool.command import ExitCode, add_bus_options, open_bus, parse_ecu, print_json
from scantool.uds import (
    SECRET_ENV,
    dtc_entry,
    open_uds,
    parse_did,
    parse_routine,
    secret_from_env,
)

__all__ = ["add_parser"]

SESSIONS = {"default": SESSION_DEFAULT, "extended": SESSION_EXTENDED}
ROUTINE_STATUS = {0x01: "learning", 0x02: "learnt"}


def _hex_byte(text: str) -> int:
    value = int(text, 16)  # ValueError: argparse's "invalid value"
    if not 0 <= value <= 0xFF:
        raise ValueError(f"not a byte: {text!r}")
    return value


def _typed(parse: Any) -> Any:
    """An argparse type from a parser whose ValueError names what is wrong."""

    def convert(text: str) -> Any:
        try:
            return parse(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    return convert


def _common(parser: argparse.ArgumentParser) -> None:
    add_bus_options(parser)
    parser.add_argument(
        "--ecu",
        type=parse_ecu,
        default=0x7E8,
        metavar="ID",
        help="the ECU: response ID 7E8 or request ID 7E0 (default 7E8)",
    )
    parser.add_argument(
        "--timeout",
        type=float,
        default=1.0,
        metavar="S",
        help="seconds to wait for each answer (P2; after NRC 0x78, 5 s) (default 1.0)",
    )
    parser.add_argument("--session", choices=sorted(SESSIONS), default=None)
    parser.add_argument(
        "--unlock",
        action="store_true",
        help=f"SecurityAccess (0x27) first, key from the secret in ${SECRET_ENV} "
        "(implies --session extended)",
    )
    parser.add_argument("--algorithm", choices=sorted(KEY_ALGORITHMS), default="hmac-sha256")


def add_parser(subparsers: argparse._SubParsersAction, summary: str) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "uds",
        help=summary,
        description="UDS (ISO 14229-1) requests to one ECU over ISO-TP, through udsoncan.",
    )
    actions = parser.add_subparsers(dest="uds_command", required=True, metavar="ACTION")
    dtc = actions.add_parser("read-dtc", help="DTCs by status mask (0x19 0x02)")
    _common(dtc)
    dtc.add_argument(
        "--mask",
        type=_typed(_hex_byte),
        default=0xFF,
        help="status mask, hex (default FF: any bit)",
    )
    dtc.add_argument(
        "--details", action="store_true", help="each DTC's snapshot (0x19 04) and extended data"
    )
    dtc.set_defaults(func=run_read_dtc)
    did = actions.add_parser("read-did", help="data identifiers (0x22), names or hex")
    _common(did)
    did.add_argument("dids", nargs="+", type=_typed(parse_did), metavar="DID")
    did.set_defaults(func=run_read_did)
    routine = actions.add_parser("routine", help="RoutineControl (0x31): start or results")
    _common(routine)
    routine.add_argument("action", choices=["start", "results"])
    routine.add_argument("routine", type=_typed(parse_routine), metavar="ROUTINE")
    routine.set_defaults(func=run_routine)
    return parser


@contextmanager
def _client(args: argparse.Namespace, *, extended: bool = False) -> Iterator[Client]:
    secret = secret_from_env() if args.unlock else None
    if args.unlock and secret is None:
        raise _Refusal(f"--unlock needs the security secret in ${SECRET_ENV}", ExitCode.USAGE)
    with open_bus(args) as bus:
        request_id = args.ecu - 8
        with open_uds(
            bus, request_id, timeout_s=args.timeout, secret=secret, algorithm=args.algorithm
        ) as client:
            session = SESSIONS[args.session] if args.session else None
            if extended or args.unlock:
                session = SESSION_EXTENDED
            if session is not None:
                client.change_session(session)
            if args.unlock:
                client.unlock_security_access(0x01)
            yield client
            if session not in (None, SESSION_DEFAULT):
                client.change_session(SESSION_DEFAULT)


class _Refusal(Exception):
    def __init__(self, message: str, code: ExitCode) -> None:
        super().__init__(message)
        self.code = code


def _guarded(args: argparse.Namespace, body: Any) -> int:
    """Run ``body()``; an NRC, a timeout or a bad answer is a message and an exit code."""
    where = f"ECU 0x{args.ecu:03X}"
    try:
        return int(body())
    except NegativeResponseException as exc:
        response = exc.response
        code = int(response.code or 0)
        name = ResponseCode.get_name(code)
        service = response.service.get_name() if response.service else "?"
        print(f"obd-scan: {where} refused {service}: NRC 0x{code:02X} {name}",
              file=sys.stderr)  # fmt: skip
        return int(ExitCode.NEGATIVE_RESPONSE)
    except TimeoutException as exc:
        print(f"obd-scan: no UDS answer from {where}: {exc}", file=sys.stderr)
        return int(ExitCode.NO_ANSWER)
    except udsoncan.exceptions.InvalidResponseException as exc:
        print(f"obd-scan: {where}: answer not understood: {exc}", file=sys.stderr)
        return int(ExitCode.ERROR)
    except _Refusal as exc:
        print(f"obd-scan: {exc}", file=sys.stderr)
        return int(exc.code)


def _answered(reply: Any) -> Any:
    """udsoncan returns None only for a suppressed positive answer, which is never asked."""
    if reply is None:
        raise _Refusal("no answer data", ExitCode.ERROR)
    return reply.service_data


def _heading(args: argparse.Namespace) -> str:
    return f"ECU 0x{args.ecu:03X} (requests on 0x{args.ecu - 8:03X}), UDS"


def _value_text(value: Any, unit: str) -> str:
    if value is None:
        return "not available"
    if isinstance(value, bytes):
        return value.hex()
    if isinstance(value, float):
        return f"{value:.2f} {unit}".rstrip()
    return f"{value} {unit}".rstrip()


def run_read_dtc(args: argparse.Namespace) -> int:
    def body() -> int:
        with _client(args) as client:
            found = _answered(client.get_dtc_by_status_mask(args.mask)).dtcs
            entries = []
            for dtc in found:
                entry = dtc_entry(dtc)
                if args.details:
                    for reply in (
                        client.get_dtc_snapshot_by_dtc_number(dtc.id, record_number=0xFF),
                        client.get_dtc_extended_data_by_dtc_number(dtc.id, 0xFF),
                    ):
                        (detail,) = _answered(reply).dtcs
                        entry.update({k: v for k, v in dtc_entry(detail).items() if k not in entry})
                entries.append(entry)
        if args.json:
            print_json({"ecu": f"0x{args.ecu:03X}", "mask": f"0x{args.mask:02X}", "dtcs": entries})
            return 0
        print(f"{_heading(args)}, DTCs with status mask 0x{args.mask:02X}:")
        if not entries:
            print("  none")
        for entry in entries:
            bits = " ".join(entry["status_bits"])
            print(f"  {entry['dtc']}-{entry['failure_type'][2:]}  status {entry['status']} "
                  f"({bits})  {entry['description']}".rstrip())  # fmt: skip
            if "snapshot" in entry:
                shown = ", ".join(
                    f"{name} {_value_text(value, _unit(name))}"
                    for name, value in entry["snapshot"].items()
                )
                print(f"      freeze frame: {shown}")
            if "extended_data" in entry:
                data = entry["extended_data"]
                shown = ", ".join(
                    f"{name} {_value_text(value, '%' if name == 'fault_size' else '')}"
                    for name, value in data.items()
                )
                print(f"      extended data: {shown}")
        return 0

    return _guarded(args, body)


def _unit(name: str) -> str:
    return next((s.unit for s in DIDS.values() if s.name == name), "")


def run_read_did(args: argparse.Namespace) -> int:
    def body() -> int:
        with _client(args) as client:
            values = _answered(client.read_data_by_identifier(list(args.dids))).values
        rows = [
            {
                "did": f"{did:04X}",
                "name": DIDS[did].name,
                "value": values[did].hex() if isinstance(values[did], bytes) else values[did],
                "unit": DIDS[did].unit,
            }
            for did in args.dids
            if did in values
        ]
        if args.json:
            print_json({"ecu": f"0x{args.ecu:03X}", "dids": rows})
            return 0
        print(f"{_heading(args)}:")
        for did, row in zip(args.dids, rows, strict=False):
            print(f"  {row['did']}  {row['name']:<22} {_value_text(values[did], row['unit'])}")
        return 0

    return _guarded(args, body)


def run_routine(args: argparse.Namespace) -> int:
    rid = args.routine
    name = ROUTINES[rid].name if rid in ROUTINES else f"0x{rid:04X}"

    def body() -> int:
        start = args.action == "start"
        if start and not args.unlock:
            args.unlock = True  # RoutineControl start needs SecurityAccess
        with _client(args, extended=start) as client:
            reply = client.start_routine(rid) if start else client.get_routine_result(rid)
        record = bytes(_answered(reply).routine_status_record or b"")
        status = ROUTINE_STATUS.get(record[0]) if record and not start else None
        if args.json:
            print_json(
                {
                    "ecu": f"0x{args.ecu:03X}",
                    "routine": name,
                    "rid": f"0x{rid:04X}",
                    "action": args.action,
                    "status_record": record.hex(),
                    "status": status,
                }
            )
            return 0
        outcome = "started" if start else f"results: {status or record.hex() or 'none'}"
        print(f"{_heading(args)}: routine {name} (0x{rid:04X}) {outcome}")
        return 0

    return _guarded(args, body)
