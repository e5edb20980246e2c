"""The UDS (ISO 14229-1) contract of the service's ECU: data identifiers, routines, DTC
status bits and records; part of the bus contract, shared by the service and the scan tool.

One row per data identifier (DID): its number, name, length and scaling, as python-OBD's
command table has one row per PID. :meth:`DidSpec.encode` / :meth:`DidSpec.decode` are the one
codec of both sides. A numeric value that is not available (a stale frame, no diagnosis yet)
is sent as the type's "signal not available" raw value (:data:`NOT_AVAILABLE_RAW`) and
decoded as None. docs/uds.md gives the reasons for each choice.
"""

from __future__ import annotations

import enum
import hashlib
import hmac
import math
from collections.abc import Callable
from dataclasses import dataclass

__all__ = [
    "DidKind",
    "DidSpec",
    "DIDS",
    "DID_BY_NAME",
    "NOT_AVAILABLE_RAW",
    "SNAPSHOT_DIDS",
    "SNAPSHOT_RECORD",
    "EXTENDED_DATA_RECORDS",
    "EXTENDED_DATA_SIZE",
    "DTC_FORMAT_J2012_DA_04",
    "DtcStatusBit",
    "STATUS_AVAILABILITY_MASK",
    "Routine",
    "ROUTINES",
    "ROUTINE_RELEARN_TRIMS",
    "ROUTINE_END_OPERATION_CYCLE",
    "SESSION_DEFAULT",
    "SESSION_EXTENDED",
    "P2_SERVER_MAX_MS",
    "P2_STAR_SERVER_MAX_MS",
    "S3_SERVER_MS",
    "SECURITY_LEVEL",
    "dtc24",
    "split_dtc24",
    "KEY_ALGORITHMS",
    "hmac_sha256_key",
]

SESSION_DEFAULT = 0x01
SESSION_EXTENDED = 0x03

P2_SERVER_MAX_MS = 50
"""P2server_max: the server answers (or sends NRC 0x78) within 50 ms (ISO 14229-2 on CAN)."""
P2_STAR_SERVER_MAX_MS = 5000
"""P2*server_max: after NRC 0x78 the next answer comes within 5000 ms."""
S3_SERVER_MS = 5000
"""S3server: a non-default session without a request for this long ends (ISO 14229-2)."""

SECURITY_LEVEL = 0x01
"""The one security level: requestSeed 0x01, sendKey 0x02."""

KeyAlgorithm = Callable[[bytes, bytes, int], bytes]
"""``algorithm(secret, seed, key_length) -> key`` of SecurityAccess (tester and ECU)."""


def hmac_sha256_key(secret: bytes, seed: bytes, key_length: int) -> bytes:
    """HMAC-SHA256 of the seed under the secret, truncated to ``key_length`` bytes."""
    return hmac.new(secret, seed, hashlib.sha256).digest()[:key_length]


KEY_ALGORITHMS: dict[str, KeyAlgorithm] = {"hmac-sha256": hmac_sha256_key}
"""SecurityAccess key algorithms by the name the settings (and ``obd-scan uds``) use."""

DTC_FORMAT_J2012_DA_04 = 0x04
"""DTCFormatIdentifier of 0x19 0x01: SAE_J2012-DA_DTCFormat_04, the J2012 two-byte code and a
failure-type byte (ISO 14229-1 Table of DTCFormatIdentifier)."""

SNAPSHOT_RECORD = 0x01
"""DTCSnapshotRecordNumber of the freeze frame (mode 02 frame 0); 0xFF asks for all."""


class DtcStatusBit(enum.IntFlag):
    """The DTC status byte, ISO 14229-1 Annex D.2."""

    TEST_FAILED = 0x01
    TEST_FAILED_THIS_OPERATION_CYCLE = 0x02
    PENDING_DTC = 0x04
    CONFIRMED_DTC = 0x08
    TEST_NOT_COMPLETED_SINCE_LAST_CLEAR = 0x10
    TEST_FAILED_SINCE_LAST_CLEAR = 0x20
    TEST_NOT_COMPLETED_THIS_OPERATION_CYCLE = 0x40
    WARNING_INDICATOR_REQUESTED = 0x80


STATUS_AVAILABILITY_MASK = 0xFF
"""This ECU derives all eight status bits (docs/uds.md)."""


def dtc24(dtc_value: int, failure_type: int) -> int:
    """The 3-byte DTC: the J2012 two-byte code, then the failure-type byte."""
    return ((dtc_value & 0xFFFF) << 8) | (failure_type & 0xFF)


def split_dtc24(value: int) -> tuple[int, int]:
    """(J2012 two-byte code, failure-type byte) of a 3-byte DTC."""
    return (value >> 8) & 0xFFFF, value & 0xFF


class DidKind(enum.StrEnum):
    UINT8 = "uint8"
    UINT16 = "uint16"
    INT16 = "int16"
    ASCII = "ascii"
    BYTES = "bytes"


NOT_AVAILABLE_RAW: dict[DidKind, int] = {
    DidKind.UINT8: 0xFF,
    DidKind.UINT16: 0xFFFF,
    DidKind.INT16: -0x8000,
}
"""The raw value that says "not available" (stale frame, no diagnosis yet)."""

_RANGE = {
    DidKind.UINT8: (0, 0xFE),
    DidKind.UINT16: (0, 0xFFFE),
    DidKind.INT16: (-0x7FFF, 0x7FFF),
}
_LENGTH = {DidKind.UINT8: 1, DidKind.UINT16: 2, DidKind.INT16: 2}


@dataclass(frozen=True)
class DidSpec:
    """One data identifier: ``physical = raw * scale`` in ``unit`` for numbers; ASCII text
    NUL-padded to ``length``; or raw bytes."""

    did: int
    name: str
    kind: DidKind
    length: int
    scale: float = 1.0
    unit: str = ""
    description: str = ""

    @property
    def numeric(self) -> bool:
        return self.kind in _LENGTH

    def encode(self, value: float | str | bytes | None) -> bytes:
        """The DID's data bytes; None (or a non-finite number) is "not available"."""
        if self.kind is DidKind.ASCII:
            text = (value or "") if isinstance(value, str) else ""
            data = text.encode("ascii", "replace")[: self.length]
            return data.ljust(self.length, b"\0")
        if self.kind is DidKind.BYTES:
            data = bytes(value) if isinstance(value, bytes | bytearray) else b""
            return data[: self.length].ljust(self.length, b"\0")
        if isinstance(value, int | float) and math.isfinite(value):
            lo, hi = _RANGE[self.kind]
            raw = min(hi, max(lo, round(float(value) / self.scale)))
        else:
            raw = NOT_AVAILABLE_RAW[self.kind]
        return raw.to_bytes(self.length, "big", signed=self.kind is DidKind.INT16)

    def decode(self, data: bytes) -> float | str | bytes | None:
        """The physical value of the DID's data bytes (None: not available)."""
        if len(data) != self.length:
            raise ValueError(
                f"DID 0x{self.did:04X} ({self.name}) has {self.length} bytes, got {len(data)}"
            )
        if self.kind is DidKind.ASCII:
            return data.rstrip(b"\0").decode("ascii", "replace")
        if self.kind is DidKind.BYTES:
            return bytes(data)
        raw = int.from_bytes(data, "big", signed=self.kind is DidKind.INT16)
        if raw == NOT_AVAILABLE_RAW[self.kind]:
            return None
        value = raw * self.scale
        return int(value) if self.scale == 1 else value


_U16, _I16, _U8 = DidKind.UINT16, DidKind.INT16, DidKind.UINT8

# fmt: off
DIDS: dict[int, DidSpec] = {spec.did: spec for spec in (
    #       DID     name                        kind            len  scale    unit
    DidSpec(0xF186, "active_session",           _U8,             1,  1,       "",
            "active diagnostic session (0x01 default, 0x03 extended)"),
    DidSpec(0xF190, "vin",                      DidKind.ASCII,  17,  1,       "",
            "vehicle identification number (mode 09 02)"),
    DidSpec(0xF195, "software_version",         DidKind.ASCII,  16,  1,       "",
            "system supplier ECU software version: the airpath-fdi package version"),
    DidSpec(0xF197, "ecu_name",                 DidKind.ASCII,  20,  1,       "",
            "system name: the ECU name of mode 09 0A, ACRONYM-Name"),
    DidSpec(0xF1F0, "model_sha256",             DidKind.BYTES,  32,  1,       "",
            "SHA-256 of the base classifier model file (system supplier specific)"),
    DidSpec(0x0100, "manifold_pressure",        _U16,            2,  0.01,    "kPa"),
    DidSpec(0x0101, "manifold_temperature",     _U16,            2,  0.01,    "K"),
    DidSpec(0x0102, "engine_speed",             _U16,            2,  0.25,    "rpm"),
    DidSpec(0x0103, "throttle_angle",           _U16,            2,  0.01,    "deg"),
    DidSpec(0x0110, "residual_pressure",        _I16,            2,  0.01,    "%"),
    DidSpec(0x0111, "residual_temperature",     _I16,            2,  0.01,    "%"),
    DidSpec(0x0112, "residual_air_flow",        _I16,            2,  0.01,    "%"),
    DidSpec(0x0113, "residual_speed",           _I16,            2,  0.01,    "%"),
    DidSpec(0x0120, "trim_pressure",            _I16,            2,  0.01,    "%"),
    DidSpec(0x0121, "trim_temperature",         _I16,            2,  0.01,    "%"),
    DidSpec(0x0122, "trim_air_flow",            _I16,            2,  0.01,    "%"),
    DidSpec(0x0123, "trim_speed",               _I16,            2,  0.01,    "%"),
    DidSpec(0x0130, "decided_state",            _U8,             1,  1,       "",
            "the classifier's decided Table 1 state 0-16"),
    DidSpec(0x0131, "fault_type",               _U8,             1,  1,       "",
            "the fault family as the FdiFaultStatus FaultType signal codes it"),
    DidSpec(0x0132, "fault_size",               _I16,            2,  0.01,    "%",
            "the reported fault size (0 for no fault)"),
)}
# fmt: on
"""Every DID this ECU answers with 0x22 (docs/uds.md)."""

DID_BY_NAME: dict[str, DidSpec] = {spec.name: spec for spec in DIDS.values()}

SNAPSHOT_DIDS: tuple[int, ...] = (0x0100, 0x0101, 0x0102, 0x0103, 0x0132)
"""The DIDs of the freeze frame snapshot record (0x19 0x04): the four inputs, the fault size."""

EXTENDED_DATA_RECORDS: dict[int, str] = {
    0x01: "occurrence_counter",
    0x02: "aging_counter",
    0x03: "fault_size",
}
"""DTCExtendedDataRecordNumber -> content (0x19 0x06); each record is two bytes."""

EXTENDED_DATA_SIZE = 2
"""Bytes of every extended data record: counters as uint16, the fault size as int16 in
0.01 % (0x8000: no size, the DTC has none)."""


@dataclass(frozen=True)
class Routine:
    rid: int
    name: str
    description: str


ROUTINE_RELEARN_TRIMS = 0x0200
"""RoutineControl identifier: forget the baseline trims and learn them again (--relearn)."""
ROUTINE_END_OPERATION_CYCLE = 0x0201
"""RoutineControl identifier: close the operation cycle, as a key-off would (commissioning:
a monitor that ran without failing counts a passing run)."""

ROUTINES: dict[int, Routine] = {
    ROUTINE_RELEARN_TRIMS: Routine(
        ROUTINE_RELEARN_TRIMS,
        "relearn-trims",
        "forget the residual front end's baseline trims; a new learning phase starts",
    ),
    ROUTINE_END_OPERATION_CYCLE: Routine(
        ROUTINE_END_OPERATION_CYCLE,
        "end-operation-cycle",
        "close the operation cycle as a key-off would (passing runs, pending cleared)",
    ),
}
