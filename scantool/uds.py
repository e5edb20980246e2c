"""The scan tool's UDS side: udsoncan's :class:`~udsoncan.client.Client` over a can-isotp
stack on the python-can bus, configured from the ECU's contract (dbc/uds.py).

udsoncan (same author as can-isotp) does the ISO 14229 encoding, the P2/P2* timing and the
NRC 0x78 handling; this module only gives it the DID codecs and the key algorithm, and turns
its answers into plain data for the ``obd-scan uds`` commands. Imported only by them (the
``uds`` extra).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import can
import isotp
import udsoncan
from udsoncan.client import Client
from udsoncan.connections import PythonIsoTpConnection

from dbc.j2012 import Dtc as J2012Dtc
from dbc.uds import (
    DID_BY_NAME,
    DIDS,
    EXTENDED_DATA_RECORDS,
    EXTENDED_DATA_SIZE,
    KEY_ALGORITHMS,
    ROUTINES,
    DidSpec,
    DtcStatusBit,
    split_dtc24,
)

__all__ = [
    "SECRET_ENV",
    "SpecCodec",
    "client_config",
    "open_uds",
    "parse_did",
    "parse_routine",
    "dtc_entry",
    "status_names",
]

SECRET_ENV = "OBD_SCAN_UDS_SECRET"
"""Where ``--unlock`` takes the security secret from by default (never a command line)."""


class SpecCodec(udsoncan.DidCodec):
    """A udsoncan codec for one DID of dbc/uds.py (decode only: the tool only reads)."""

    def __init__(self, spec: DidSpec) -> None:
        self.spec = spec

    def encode(self, *args: Any, **kwargs: Any) -> bytes:
        raise NotImplementedError(f"DID 0x{self.spec.did:04X} is read-only")

    def decode(self, data: bytes) -> Any:
        return self.spec.decode(bytes(data))

    def __len__(self) -> int:
        return self.spec.length


def client_config(timeout_s: float, secret: bytes | None, algorithm: str) -> dict[str, Any]:
    config: dict[str, Any] = dict(udsoncan.configs.default_client_config)
    config.update(
        data_identifiers={did: SpecCodec(spec) for did, spec in DIDS.items()},
        extended_data_size=EXTENDED_DATA_SIZE,
        # P2 from the server is 50 ms; a tester on a general-purpose OS may be slower to
        # read the answer, so the tool waits --timeout (P2* after NRC 0x78 stays 5 s).
        use_server_timing=False,
        p2_timeout=timeout_s,
        request_timeout=timeout_s + 10.0,
    )
    if secret is not None:
        key = KEY_ALGORITHMS[algorithm]
        config["security_algo"] = lambda level, seed, params: key(secret, bytes(seed), len(seed))
    return config


@contextmanager
def open_uds(
    bus: can.BusABC,
    request_id: int,
    *,
    timeout_s: float,
    secret: bytes | None = None,
    algorithm: str = "hmac-sha256",
) -> Iterator[Client]:
    """A udsoncan Client on the physical pair ``request_id`` / ``request_id + 8``."""
    notifier = can.Notifier(bus, [], timeout=0.05)
    stack = isotp.NotifierBasedCanStack(
        bus,
        notifier,
        address=isotp.Address(
            isotp.AddressingMode.Normal_11bits, txid=request_id, rxid=request_id + 8
        ),
        params={"tx_data_min_length": 8, "tx_padding": 0xAA, "blocking_send": True},
    )
    try:
        config = client_config(timeout_s, secret, algorithm)
        with Client(PythonIsoTpConnection(stack), config=config) as client:  # type: ignore[arg-type]
            yield client
    finally:
        notifier.stop()


def secret_from_env(name: str = SECRET_ENV) -> bytes | None:
    value = os.environ.get(name)
    return None if not value else value.encode("utf-8")


def parse_did(text: str) -> int:
    """A DID by name (``vin``, ``engine_speed``) or hex number (``F190``, ``0x0102``)."""
    spec = DID_BY_NAME.get(text.lower().replace("-", "_"))
    if spec is not None:
        return spec.did
    try:
        did = int(text, 16)
    except ValueError:
        raise ValueError(f"not a DID: {text!r} (a name of docs/uds.md or hex, e.g. F190)") from None
    if did not in DIDS:
        raise ValueError(f"DID {did:04X} is not one of this ECU (docs/uds.md)")
    return did


def parse_routine(text: str) -> int:
    for rid, routine in ROUTINES.items():
        if text.lower() == routine.name:
            return rid
    try:
        return int(text, 16)
    except ValueError:
        names = ", ".join(r.name for r in ROUTINES.values())
        raise ValueError(f"not a routine: {text!r} (one of {names}, or a hex RID)") from None


def status_names(status: int) -> list[str]:
    """The set bits of a DTC status byte by their ISO 14229-1 names (lower case)."""
    return [bit.name.lower() for bit in DtcStatusBit if bit.name and status & bit]


def dtc_entry(dtc: udsoncan.Dtc) -> dict[str, Any]:
    """One DTC of udsoncan's answer as plain data: code, failure type, status and any
    snapshot or extended data it carries."""
    code, failure_type = split_dtc24(dtc.id)
    status = dtc.status.get_byte_as_int()
    text = J2012Dtc(code).code if code else f"{dtc.id:06X}"
    entry: dict[str, Any] = {
        "dtc": text,
        "failure_type": f"0x{failure_type:02X}",
        "dtc24": f"{dtc.id:06X}",
        "description": J2012Dtc(code).text if code else "",
        "status": f"0x{status:02X}",
        "status_bits": status_names(status),
    }
    frozen = [s for s in dtc.snapshots if not isinstance(s, int)]
    numbers = [s for s in dtc.snapshots if isinstance(s, int)]  # 0x19 0x03: record numbers
    if numbers:
        entry["snapshot_records"] = numbers
    if frozen:
        entry["snapshot"] = {
            DIDS[s.did].name if s.did in DIDS else f"{s.did:04X}": s.data for s in frozen
        }
    if dtc.extended_data:
        size = DIDS[0x0132]
        records: dict[str, Any] = {}
        for record in dtc.extended_data:
            number, raw = int(record.record_number or 0), bytes(record.raw_data or b"")
            name = EXTENDED_DATA_RECORDS.get(number, f"{number:02X}")
            records[name] = size.decode(raw) if name == "fault_size" else int.from_bytes(raw)
        entry["extended_data"] = records
    return entry
