"""How the data bytes of one mode 01 / 02 PID read as a value (SAE J1979 scalings, support
bitmaps, monitor status): the decoders the table in :mod:`scantool.pids` names.

Each takes exactly the PID's data bytes (those after ``41 PID`` or ``42 PID FRAME``; the caller
checks the length) and returns plain data.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from dbc.j2012 import split_dtcs
from dbc.obd_pids import supported_in_bitmap

__all__ = [
    "DecodeError",
    "MonitorStatus",
    "decode_monitor_status",
    "supported_from_bitmap",
    "bitmap_of",
    "u8",
    "u16",
    "percent",
    "trim",
    "temperature",
    "freeze_dtc",
    "fuel_system",
    "fuel_pressure",
    "engine_speed",
    "timing_advance",
    "air_flow",
    "obd_standard",
    "module_voltage",
    "fuel_type",
]


class DecodeError(ValueError):
    """An answer whose bytes do not fit the layout its service byte announces."""


def supported_from_bitmap(base: int, bitmap: bytes) -> list[int]:
    """PIDs marked in a 4-byte support bitmap (the bus contract's reading, dbc/obd_pids.py)."""
    return supported_in_bitmap(base, bitmap)


def bitmap_of(base: int) -> Callable[[bytes], list[int]]:
    """The decoder of the support bitmap PID ``base`` (0x00, 0x20, ...)."""
    return lambda data: supported_from_bitmap(base, data)


# -- monitor status (PIDs 0x01 and 0x41) ---------------------------------------------------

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

    def as_dict(self) -> dict[str, Any]:
        return {
            "mil_on": self.mil_on,
            "dtc_count": self.dtc_count,
            "ignition": self.ignition,
            "monitors": self.monitors,
        }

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


# -- enumerations --------------------------------------------------------------------------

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


def fuel_system(data: bytes) -> str:
    """PID 0x03, fuel system 1 (byte A)."""
    return _FUEL_SYSTEM.get(data[0], f"0x{data[0]:02X}")


def obd_standard(data: bytes) -> str:
    return _OBD_STANDARDS.get(data[0], f"code {data[0]}")


def fuel_type(data: bytes) -> str:
    return _FUEL_TYPES.get(data[0], f"code {data[0]}")


def freeze_dtc(data: bytes) -> str | None:
    """PID 0x02 of mode 02: the DTC that stored the frame; ``00 00`` means no frame."""
    codes = split_dtcs(data[:2])
    return codes[0] if codes else None


# -- scalings ------------------------------------------------------------------------------


def u8(data: bytes) -> int:
    """A."""
    return data[0]


def u16(data: bytes) -> int:
    """256 A + B."""
    return (data[0] << 8) | data[1]


def percent(data: bytes) -> float:
    """100 A / 255 %."""
    return round(100.0 * data[0] / 255.0, 2)


def trim(data: bytes) -> float:
    """(A - 128) 100 / 128 %: fuel trims, EGR error."""
    return round((data[0] - 128) * 100.0 / 128.0, 2)


def temperature(data: bytes) -> int:
    """A - 40 degC."""
    return data[0] - 40


def fuel_pressure(data: bytes) -> int:
    """3 A kPa (gauge)."""
    return 3 * data[0]


def engine_speed(data: bytes) -> float:
    """(256 A + B) / 4 rpm."""
    return u16(data) / 4.0


def timing_advance(data: bytes) -> float:
    """A / 2 - 64 deg before TDC."""
    return data[0] / 2.0 - 64.0


def air_flow(data: bytes) -> float:
    """(256 A + B) / 100 g/s."""
    return u16(data) / 100.0


def module_voltage(data: bytes) -> float:
    """(256 A + B) / 1000 V."""
    return u16(data) / 1000.0
