"""Pure decoding of OBD-II answers (SAE J1979 on ISO 15765-4): modes 01/02/03/07/09/0A and
negative responses. The mode 01 / 02 PID table is :mod:`scantool.pids`, the decoding of one
PID's data bytes (monitor status included) :mod:`scantool.pid_decoders`, mode 06 records
:mod:`scantool.monitors`, DTC codes and texts :mod:`dbc.j2012`.

Every function takes the bytes of one complete answer (ISO-TP already reassembled, padding
already removed) and returns plain data; nothing here touches a bus.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from dbc.j2012 import describe, split_dtcs
from scantool.pid_decoders import (
    DecodeError,
    MonitorStatus,
    decode_monitor_status,
    supported_from_bitmap,
)
from scantool.pids import BITMAP_PIDS, PIDS, PidSpec, lookup_pid

__all__ = [
    "DecodeError",
    "NEGATIVE_RESPONSE_SID",
    "NRC_MEANINGS",
    "NegativeResponse",
    "negative_response",
    "answers_request",
    "PidSpec",
    "PIDS",
    "BITMAP_PIDS",
    "PidValue",
    "MonitorStatus",
    "lookup_pid",
    "supported_from_bitmap",
    "decode_monitor_status",
    "decode_pid",
    "decode_current_data",
    "FreezeFrameValue",
    "decode_freeze_frame",
    "decode_dtc_list",
    "VehicleInfo",
    "decode_vehicle_info",
    "MODE_NAMES",
]

NEGATIVE_RESPONSE_SID = 0x7F
POSITIVE_OFFSET = 0x40

MODE_NAMES = {
    0x01: "current data",
    0x02: "freeze frame data",
    0x03: "confirmed DTCs",
    0x04: "clear DTCs",
    0x06: "on-board monitoring test results",
    0x07: "pending DTCs",
    0x09: "vehicle information",
    0x0A: "permanent DTCs",
}


# ISO 14229-1 / ISO 15031-5 negative response codes, by the meaning a technician reads.
NRC_MEANINGS: dict[int, str] = {
    0x10: "general reject",
    0x11: "service not supported",
    0x12: "sub-function not supported or invalid format",
    0x13: "incorrect message length or invalid format",
    0x14: "response too long",
    0x21: "busy, repeat request",
    0x22: "conditions not correct",
    0x24: "request sequence error",
    0x31: "request out of range",
    0x33: "security access denied",
    0x78: "request received, response pending",
    0x7E: "sub-function not supported in active session",
    0x7F: "service not supported in active session",
}


@dataclass(frozen=True)
class NegativeResponse:
    """``7F SID NRC``: the ECU refused the request of service ``sid``."""

    sid: int
    nrc: int

    @property
    def meaning(self) -> str:
        return NRC_MEANINGS.get(self.nrc, f"negative response code 0x{self.nrc:02X}")

    @property
    def pending(self) -> bool:
        """NRC 0x78: not a refusal; the real answer follows later (P2*CAN)."""
        return self.nrc == 0x78

    def __str__(self) -> str:
        return f"{self.meaning} (service 0x{self.sid:02X}, NRC 0x{self.nrc:02X})"


def negative_response(payload: bytes) -> NegativeResponse | None:
    """The negative response an answer is, or None for any other answer."""
    if len(payload) >= 3 and payload[0] == NEGATIVE_RESPONSE_SID:
        return NegativeResponse(payload[1], payload[2])
    return None


# Modes whose answer echoes the request's first byte after the mode (PID, MID, InfoType);
# mode 02 requests come as (PID, frame) pairs.
_ECHOING_MODES = {0x01: 1, 0x02: 2, 0x05: 1, 0x06: 1, 0x08: 1, 0x09: 1}


def answers_request(request: bytes, answer: bytes) -> bool:
    """Whether ``answer`` can be the answer to ``request`` (SAE J1979): its mode + 0x40 and,
    for the modes that echo one, a requested PID / MID / InfoType; or a negative response to
    the request's service. An answer that is not is a late answer to an earlier request.
    A mode 01 answer to several PIDs starts with the first of them the ECU supports."""
    if not request or not answer:
        return False
    mode = request[0]
    if answer[0] == NEGATIVE_RESPONSE_SID:
        return len(answer) >= 2 and answer[1] == mode
    if answer[0] != (mode + POSITIVE_OFFSET) & 0xFF:
        return False
    stride = _ECHOING_MODES.get(mode)
    if stride is None or len(request) < 2:
        return True
    return len(answer) >= 2 and answer[1] in request[1::stride]


def _expect(payload: bytes, mode: int, minimum: int) -> None:
    if not payload or payload[0] != mode + POSITIVE_OFFSET:
        got = f"0x{payload[0]:02X}" if payload else "nothing"
        raise DecodeError(f"expected a mode 0x{mode:02X} answer (0x{mode + 0x40:02X}), got {got}")
    if len(payload) < minimum:
        raise DecodeError(
            f"mode 0x{mode:02X} answer {payload.hex(' ')} is shorter than {minimum} bytes"
        )


# -- mode 01 / 02 parameter IDs ------------------------------------------------------------


@dataclass(frozen=True)
class PidValue:
    """One decoded parameter; ``value`` is None for a PID this tool cannot decode."""

    pid: int
    name: str
    description: str
    value: Any
    unit: str
    raw: bytes

    @property
    def text(self) -> str:
        if self.value is None:
            return self.raw.hex(" ").upper()
        if isinstance(self.value, float):
            shown = f"{self.value:.2f}".rstrip("0").rstrip(".")
        elif isinstance(self.value, list):
            shown = " ".join(f"{p:02X}" for p in self.value)
        else:
            shown = str(self.value)
        return f"{shown} {self.unit}".rstrip()

    def as_dict(self) -> dict[str, Any]:
        value = self.value.as_dict() if isinstance(self.value, MonitorStatus) else self.value
        return {
            "pid": self.pid,
            "name": self.name,
            "description": self.description,
            "value": value,
            "unit": self.unit,
            "raw": self.raw.hex(),
        }


def decode_pid(pid: int, data: bytes) -> PidValue:
    """Decode the data bytes of one PID (those after ``41 PID``)."""
    spec = PIDS.get(pid)
    if spec is None:
        return PidValue(pid, f"PID_{pid:02X}", f"PID 0x{pid:02X}", None, "", bytes(data))
    if len(data) < spec.length:
        raise DecodeError(f"PID 0x{pid:02X} needs {spec.length} bytes, got {data.hex(' ')}")
    raw = bytes(data[: spec.length])
    return PidValue(pid, spec.name, spec.description, spec.decode(raw), spec.unit, raw)


def _split_pids(body: bytes, header: int) -> list[tuple[bytes, bytes]]:
    """Split ``PID [FRAME] data PID [FRAME] data ...`` (an answer may carry several PIDs) into
    (header bytes, data) pairs; a PID this tool does not know takes the rest of the answer."""
    parts = []
    i = 0
    while i < len(body):
        pid = body[i]
        head = bytes(body[i : i + header])
        spec = PIDS.get(pid)
        end = len(body) if spec is None else i + header + spec.length
        if end > len(body):
            raise DecodeError(f"PID 0x{pid:02X} truncated in {body.hex(' ')}")
        parts.append((head, bytes(body[i + header : end])))
        i = end
    return parts


def decode_current_data(payload: bytes) -> list[PidValue]:
    """A mode 01 answer ``41 PID data [PID data ...]``."""
    _expect(payload, 0x01, 2)
    return [decode_pid(head[0], data) for head, data in _split_pids(payload[1:], 1)]


@dataclass(frozen=True)
class FreezeFrameValue:
    frame: int
    value: PidValue


def decode_freeze_frame(payload: bytes) -> list[FreezeFrameValue]:
    """A mode 02 answer ``42 PID FRAME data [PID FRAME data ...]``."""
    _expect(payload, 0x02, 3)
    return [
        FreezeFrameValue(head[1], decode_pid(head[0], data))
        for head, data in _split_pids(payload[1:], 2)
    ]


# -- modes 03 / 07 / 0A -------------------------------------------------------------------


def decode_dtc_list(payload: bytes) -> list[dict[str, Any]]:
    """A mode 03 / 07 / 0A answer ``43|47|4A N`` + N two-byte DTCs (the count byte is there on
    CAN). Returns code and standard description (None when unknown) for each."""
    if not payload or payload[0] not in (0x43, 0x47, 0x4A):
        raise DecodeError(f"not a DTC answer: {payload.hex(' ')}")
    if len(payload) < 2:
        raise DecodeError(f"DTC answer without its count byte: {payload.hex(' ')}")
    count = payload[1]
    body = payload[2:]
    if len(body) < 2 * count:
        raise DecodeError(f"DTC answer announces {count} DTC(s) but holds {len(body) // 2}")
    return [{"code": c, "description": describe(c)} for c in split_dtcs(body[: 2 * count])]


# -- mode 09 -------------------------------------------------------------------------------

_INFO_NAMES = {
    0x00: "supported info types",
    0x02: "VIN",
    0x04: "calibration ID",
    0x06: "calibration verification number",
    0x0A: "ECU name",
}


@dataclass(frozen=True)
class VehicleInfo:
    info_type: int
    name: str
    value: Any

    def as_dict(self) -> dict[str, Any]:
        return {"info_type": self.info_type, "name": self.name, "value": self.value}


def _text(data: bytes) -> str:
    """ASCII with NUL padding removed (ECU names hold a NUL between acronym and '-')."""
    return data.replace(b"\x00", b"").decode("ascii", errors="replace").strip()


def decode_vehicle_info(payload: bytes) -> VehicleInfo:
    """A mode 09 answer ``49 INFOTYPE [N] data``; VIN and ECU name as text, calibration IDs as
    a list of texts, CVNs as hex strings, the support bitmap as a list of info types."""
    _expect(payload, 0x09, 3)
    info_type = payload[1]
    name = _INFO_NAMES.get(info_type, f"info type 0x{info_type:02X}")
    if info_type == 0x00:
        return VehicleInfo(info_type, name, supported_from_bitmap(0x00, payload[2:6]))
    count, data = payload[2], bytes(payload[3:])
    value: Any
    if info_type in (0x02, 0x0A):
        value = _text(data)
    elif info_type == 0x04:
        value = [_text(data[i : i + 16]) for i in range(0, len(data), 16)][:count]
    elif info_type == 0x06:
        value = [data[i : i + 4].hex().upper() for i in range(0, len(data), 4)][:count]
    else:
        value = data.hex()
    return VehicleInfo(info_type, name, value)
