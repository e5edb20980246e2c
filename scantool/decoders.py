"""Pure decoding of OBD-II answers (SAE J1979 on ISO 15765-4): modes 01/02/03/07/09/0A,
monitor status and negative responses. Mode 06 records are in :mod:`scantool.monitors`,
DTC codes and texts in :mod:`dbc.j2012`.

Every function takes the bytes of one complete answer (ISO-TP already reassembled, padding
already removed) and returns plain data; nothing here touches a bus.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from dbc.j2012 import describe, split_dtcs

__all__ = [
    "DecodeError",
    "NEGATIVE_RESPONSE_SID",
    "NRC_MEANINGS",
    "NegativeResponse",
    "negative_response",
    "PidSpec",
    "PIDS",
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


class DecodeError(ValueError):
    """An answer whose bytes do not fit the layout its service byte announces."""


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


def supported_from_bitmap(base: int, bitmap: bytes) -> list[int]:
    """PIDs marked in a 4-byte support bitmap: bit 7 of A is ``base + 1`` ... bit 0 of D is
    ``base + 0x20`` (which also says the next bitmap is supported)."""
    bits = int.from_bytes(bitmap[:4], "big")
    return [base + 1 + i for i in range(32) if bits & (1 << (31 - i))]


_CONTINUOUS = ("misfire", "fuel system", "components")
_SPARK = (
    "catalyst",
    "heated catalyst",
    "evaporative system",
    "secondary air system",
    "reserved",  # A/C refrigerant in early J1979, reserved since
    "oxygen sensor",
    "oxygen sensor heater",
    "EGR/VVT system",
)
_COMPRESSION = (
    "NMHC catalyst",
    "NOx/SCR aftertreatment",
    "reserved",
    "boost pressure",
    "reserved",
    "exhaust gas sensor",
    "PM filter",
    "EGR/VVT system",
)


@dataclass(frozen=True)
class MonitorStatus:
    """PID 0x01 (since DTCs cleared) or 0x41 (this drive cycle): MIL, DTC count, readiness."""

    mil_on: bool
    dtc_count: int
    ignition: str
    monitors: dict[str, dict[str, bool | None]] = field(default_factory=dict)

    def __str__(self) -> str:
        incomplete = [n for n, m in self.monitors.items() if m["supported"] and not m["complete"]]
        ready = (
            "all supported monitors complete"
            if not incomplete
            else ("incomplete: " + ", ".join(incomplete))
        )
        return (
            f"MIL {'on' if self.mil_on else 'off'}, {self.dtc_count} confirmed DTC(s), "
            f"{self.ignition} ignition, {ready}"
        )


def _readiness(supported: bool, complete: bool) -> dict[str, bool | None]:
    # The not-complete bit of an unsupported monitor is 0 and means nothing: None.
    return {"supported": supported, "complete": complete if supported else None}


def decode_monitor_status(data: bytes) -> MonitorStatus:
    """The four bytes A-D of PID 0x01 (A bit 7 MIL, A & 0x7F DTCs, B bit 3 ignition type,
    B bits 0-2 / 4-6 continuous monitors supported / not complete, C / D the others)."""
    if len(data) < 4:
        raise DecodeError(f"monitor status needs 4 bytes, got {data.hex(' ')}")
    a, b, c, d = data[:4]
    compression = bool(b & 0x08)
    monitors: dict[str, dict[str, bool | None]] = {}
    for bit, name in enumerate(_CONTINUOUS):
        supported = bool(b & (1 << bit))
        monitors[name] = _readiness(supported, not b & (1 << (bit + 4)))
    for bit, name in enumerate(_COMPRESSION if compression else _SPARK):
        if name == "reserved":
            continue
        monitors[name] = _readiness(bool(c & (1 << bit)), not d & (1 << bit))
    return MonitorStatus(
        mil_on=bool(a & 0x80),
        dtc_count=a & 0x7F,
        ignition="compression" if compression else "spark",
        monitors=monitors,
    )


_FUEL_SYSTEM = {
    0x01: "open loop, not yet warm",
    0x02: "closed loop",
    0x04: "open loop, load or deceleration",
    0x08: "open loop, system failure",
    0x10: "closed loop, feedback fault",
}

_OBD_STANDARDS = {
    1: "OBD-II (CARB)",
    2: "OBD (EPA)",
    3: "OBD and OBD-II",
    4: "OBD-I",
    5: "not OBD compliant",
    6: "EOBD (Europe)",
    7: "EOBD and OBD-II",
    8: "EOBD and OBD",
    9: "EOBD, OBD and OBD-II",
    10: "JOBD (Japan)",
    11: "JOBD and OBD-II",
    12: "JOBD and EOBD",
    13: "JOBD, EOBD and OBD-II",
    17: "Engine Manufacturer Diagnostics (EMD)",
    18: "EMD+",
    21: "WWH-OBD",
}

_FUEL_TYPES = {
    1: "gasoline",
    2: "methanol",
    3: "ethanol",
    4: "diesel",
    5: "LPG",
    6: "CNG",
    8: "electric",
    9: "bifuel gasoline",
}


def _u8(data: bytes) -> int:
    return data[0]


def _u16(data: bytes) -> int:
    return (data[0] << 8) | data[1]


def _percent(data: bytes) -> float:
    return round(100.0 * data[0] / 255.0, 2)


def _trim(data: bytes) -> float:
    return round((data[0] - 128) * 100.0 / 128.0, 2)


def _temperature(data: bytes) -> int:
    return data[0] - 40


def _freeze_dtc(data: bytes) -> str | None:
    """PID 0x02 of mode 02: the DTC that stored the frame; ``00 00`` means no frame."""
    codes = split_dtcs(data[:2])
    return codes[0] if codes else None


def _fuel_system(data: bytes) -> str:
    return _FUEL_SYSTEM.get(data[0], f"0x{data[0]:02X}")


def _bitmap_of(base: int) -> Callable[[bytes], list[int]]:
    return lambda data: supported_from_bitmap(base, data)


@dataclass(frozen=True)
class PidSpec:
    """One mode 01 / 02 parameter: its number, names, data length, unit and decoder."""

    pid: int
    name: str
    description: str
    length: int
    unit: str
    decode: Callable[[bytes], Any] = field(repr=False)
    aliases: tuple[str, ...] = ()


def _specs() -> dict[int, PidSpec]:
    rows: list[PidSpec] = [
        PidSpec(0x00, "PIDS_A", "Supported PIDs 01-20", 4, "", _bitmap_of(0x00)),
        PidSpec(0x01, "STATUS", "Monitor status since DTCs cleared", 4, "", decode_monitor_status),
        PidSpec(
            0x02,
            "FREEZE_DTC",
            "DTC that stored the freeze frame",
            2,
            "",
            _freeze_dtc,
        ),
        PidSpec(0x03, "FUEL_STATUS", "Fuel system status", 2, "", _fuel_system),
        PidSpec(0x04, "ENGINE_LOAD", "Calculated engine load", 1, "%", _percent, ("load",)),
        PidSpec(
            0x05,
            "COOLANT_TEMP",
            "Engine coolant temperature",
            1,
            "degC",
            _temperature,
            ("coolant",),
        ),
        PidSpec(0x06, "SHORT_FUEL_TRIM_1", "Short term fuel trim, bank 1", 1, "%", _trim),
        PidSpec(0x07, "LONG_FUEL_TRIM_1", "Long term fuel trim, bank 1", 1, "%", _trim),
        PidSpec(0x08, "SHORT_FUEL_TRIM_2", "Short term fuel trim, bank 2", 1, "%", _trim),
        PidSpec(0x09, "LONG_FUEL_TRIM_2", "Long term fuel trim, bank 2", 1, "%", _trim),
        PidSpec(0x0A, "FUEL_PRESSURE", "Fuel pressure (gauge)", 1, "kPa", lambda d: 3 * d[0]),
        PidSpec(
            0x0B,
            "INTAKE_PRESSURE",
            "Intake manifold absolute pressure",
            1,
            "kPa",
            _u8,
            ("map", "manifold-pressure"),
        ),
        PidSpec(
            0x0C,
            "RPM",
            "Engine speed",
            2,
            "rpm",
            lambda d: _u16(d) / 4.0,
            ("engine-speed", "speed-rpm"),
        ),
        PidSpec(0x0D, "SPEED", "Vehicle speed", 1, "km/h", _u8, ("vehicle-speed",)),
        PidSpec(
            0x0E,
            "TIMING_ADVANCE",
            "Timing advance before TDC",
            1,
            "deg",
            lambda d: d[0] / 2.0 - 64.0,
        ),
        PidSpec(
            0x0F,
            "INTAKE_TEMP",
            "Intake air temperature",
            1,
            "degC",
            _temperature,
            ("iat", "intake-temperature"),
        ),
        PidSpec(0x10, "MAF", "Mass air flow rate", 2, "g/s", lambda d: _u16(d) / 100.0),
        PidSpec(0x11, "THROTTLE_POS", "Throttle position", 1, "%", _percent, ("throttle",)),
        PidSpec(
            0x1C,
            "OBD_COMPLIANCE",
            "OBD standard this vehicle conforms to",
            1,
            "",
            lambda d: _OBD_STANDARDS.get(d[0], f"code {d[0]}"),
        ),
        PidSpec(0x1F, "RUN_TIME", "Run time since engine start", 2, "s", _u16),
        PidSpec(0x20, "PIDS_B", "Supported PIDs 21-40", 4, "", _bitmap_of(0x20)),
        PidSpec(0x21, "DISTANCE_W_MIL", "Distance travelled with MIL on", 2, "km", _u16),
        PidSpec(0x2C, "COMMANDED_EGR", "Commanded EGR", 1, "%", _percent),
        PidSpec(0x2D, "EGR_ERROR", "EGR error", 1, "%", _trim),
        PidSpec(0x2F, "FUEL_LEVEL", "Fuel tank level input", 1, "%", _percent),
        PidSpec(0x30, "WARMUPS_SINCE_DTC_CLEAR", "Warm-ups since codes cleared", 1, "", _u8),
        PidSpec(0x31, "DISTANCE_SINCE_DTC_CLEAR", "Distance since codes cleared", 2, "km", _u16),
        PidSpec(
            0x33, "BAROMETRIC_PRESSURE", "Absolute barometric pressure", 1, "kPa", _u8, ("baro",)
        ),
        PidSpec(0x40, "PIDS_C", "Supported PIDs 41-60", 4, "", _bitmap_of(0x40)),
        PidSpec(
            0x41,
            "STATUS_DRIVE_CYCLE",
            "Monitor status this drive cycle",
            4,
            "",
            decode_monitor_status,
        ),
        PidSpec(
            0x42,
            "CONTROL_MODULE_VOLTAGE",
            "Control module voltage",
            2,
            "V",
            lambda d: _u16(d) / 1000.0,
        ),
        PidSpec(0x46, "AMBIANT_AIR_TEMP", "Ambient air temperature", 1, "degC", _temperature),
        PidSpec(0x4D, "RUN_TIME_MIL", "Time run with MIL on", 2, "min", _u16),
        PidSpec(0x4E, "TIME_SINCE_DTC_CLEARED", "Time since codes cleared", 2, "min", _u16),
        PidSpec(
            0x51, "FUEL_TYPE", "Fuel type", 1, "", lambda d: _FUEL_TYPES.get(d[0], f"code {d[0]}")
        ),
        PidSpec(0x60, "PIDS_D", "Supported PIDs 61-80", 4, "", _bitmap_of(0x60)),
        PidSpec(0x80, "PIDS_E", "Supported PIDs 81-A0", 4, "", _bitmap_of(0x80)),
        PidSpec(0xA0, "PIDS_F", "Supported PIDs A1-C0", 4, "", _bitmap_of(0xA0)),
        PidSpec(0xC0, "PIDS_G", "Supported PIDs C1-E0", 4, "", _bitmap_of(0xC0)),
    ]
    return {spec.pid: spec for spec in rows}


PIDS: dict[int, PidSpec] = _specs()
"""Mode 01 PIDs this tool decodes; names follow python-OBD's command names."""

BITMAP_PIDS = (0x00, 0x20, 0x40, 0x60, 0x80, 0xA0, 0xC0)


def lookup_pid(text: str) -> int:
    """A PID number from a name (``RPM``, ``rpm``, ``map``), or from a number in hex as PIDs
    are written (``0C``, ``0x0C``); raises KeyError with the accepted forms."""
    key = text.strip()
    for spec in PIDS.values():
        if key.upper() == spec.name or key.lower() in spec.aliases:
            return spec.pid
    try:
        number = int(key, 16)
    except ValueError:
        number = -1
    if 0 <= number <= 0xFF:
        return number
    names = ", ".join(sorted(s.name.lower() for s in PIDS.values()))
    raise KeyError(f"unknown PID {text!r}: give a hex number (0C) or a name ({names})")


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
        value = self.value
        if isinstance(value, MonitorStatus):
            value = {
                "mil_on": value.mil_on,
                "dtc_count": value.dtc_count,
                "ignition": value.ignition,
                "monitors": value.monitors,
            }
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
