"""The mode 01 / 02 parameter IDs this tool decodes, one row each, as python-OBD's
``obd/commands.py`` lists its commands (the names are python-OBD's command names).

A row is PID, name, data bytes, decoder (from :mod:`scantool.pid_decoders`), unit,
description. A PID not in the table is shown as its raw bytes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from scantool.pid_decoders import (
    air_flow,
    bitmap_of,
    engine_speed,
    freeze_dtc,
    fuel_pressure,
    fuel_system,
    fuel_type,
    module_voltage,
    obd_standard,
    percent,
    temperature,
    timing_advance,
    trim,
    u8,
    u16,
)
from scantool.pid_decoders import decode_monitor_status as monitor_status

__all__ = ["PidSpec", "PIDS", "ALIASES", "BITMAP_PIDS", "lookup_pid"]


@dataclass(frozen=True)
class PidSpec:
    """One mode 01 / 02 parameter: its number, name, data length, decoder, unit, description."""

    pid: int
    name: str
    length: int
    decode: Callable[[bytes], Any] = field(repr=False)
    unit: str
    description: str


_ROWS = (
    PidSpec(0x00, "PIDS_A", 4, bitmap_of(0x00), "", "Supported PIDs 01-20"),
    PidSpec(0x01, "STATUS", 4, monitor_status, "", "Monitor status since DTCs cleared"),
    PidSpec(0x02, "FREEZE_DTC", 2, freeze_dtc, "", "DTC that stored the freeze frame"),
    PidSpec(0x03, "FUEL_STATUS", 2, fuel_system, "", "Fuel system status"),
    PidSpec(0x04, "ENGINE_LOAD", 1, percent, "%", "Calculated engine load"),
    PidSpec(0x05, "COOLANT_TEMP", 1, temperature, "degC", "Engine coolant temperature"),
    PidSpec(0x06, "SHORT_FUEL_TRIM_1", 1, trim, "%", "Short term fuel trim, bank 1"),
    PidSpec(0x07, "LONG_FUEL_TRIM_1", 1, trim, "%", "Long term fuel trim, bank 1"),
    PidSpec(0x08, "SHORT_FUEL_TRIM_2", 1, trim, "%", "Short term fuel trim, bank 2"),
    PidSpec(0x09, "LONG_FUEL_TRIM_2", 1, trim, "%", "Long term fuel trim, bank 2"),
    PidSpec(0x0A, "FUEL_PRESSURE", 1, fuel_pressure, "kPa", "Fuel pressure (gauge)"),
    PidSpec(0x0B, "INTAKE_PRESSURE", 1, u8, "kPa", "Intake manifold absolute pressure"),
    PidSpec(0x0C, "RPM", 2, engine_speed, "rpm", "Engine speed"),
    PidSpec(0x0D, "SPEED", 1, u8, "km/h", "Vehicle speed"),
    PidSpec(0x0E, "TIMING_ADVANCE", 1, timing_advance, "deg", "Timing advance before TDC"),
    PidSpec(0x0F, "INTAKE_TEMP", 1, temperature, "degC", "Intake air temperature"),
    PidSpec(0x10, "MAF", 2, air_flow, "g/s", "Mass air flow rate"),
    PidSpec(0x11, "THROTTLE_POS", 1, percent, "%", "Throttle position"),
    PidSpec(0x1C, "OBD_COMPLIANCE", 1, obd_standard, "", "OBD standard this vehicle conforms to"),
    PidSpec(0x1F, "RUN_TIME", 2, u16, "s", "Run time since engine start"),
    PidSpec(0x20, "PIDS_B", 4, bitmap_of(0x20), "", "Supported PIDs 21-40"),
    PidSpec(0x21, "DISTANCE_W_MIL", 2, u16, "km", "Distance travelled with MIL on"),
    PidSpec(0x2C, "COMMANDED_EGR", 1, percent, "%", "Commanded EGR"),
    PidSpec(0x2D, "EGR_ERROR", 1, trim, "%", "EGR error"),
    PidSpec(0x2F, "FUEL_LEVEL", 1, percent, "%", "Fuel tank level input"),
    PidSpec(0x30, "WARMUPS_SINCE_DTC_CLEAR", 1, u8, "", "Warm-ups since codes cleared"),
    PidSpec(0x31, "DISTANCE_SINCE_DTC_CLEAR", 2, u16, "km", "Distance since codes cleared"),
    PidSpec(0x33, "BAROMETRIC_PRESSURE", 1, u8, "kPa", "Absolute barometric pressure"),
    PidSpec(0x40, "PIDS_C", 4, bitmap_of(0x40), "", "Supported PIDs 41-60"),
    PidSpec(0x41, "STATUS_DRIVE_CYCLE", 4, monitor_status, "", "Monitor status this drive cycle"),
    PidSpec(0x42, "CONTROL_MODULE_VOLTAGE", 2, module_voltage, "V", "Control module voltage"),
    PidSpec(0x46, "AMBIANT_AIR_TEMP", 1, temperature, "degC", "Ambient air temperature"),
    PidSpec(0x4D, "RUN_TIME_MIL", 2, u16, "min", "Time run with MIL on"),
    PidSpec(0x4E, "TIME_SINCE_DTC_CLEARED", 2, u16, "min", "Time since codes cleared"),
    PidSpec(0x51, "FUEL_TYPE", 1, fuel_type, "", "Fuel type"),
    PidSpec(0x60, "PIDS_D", 4, bitmap_of(0x60), "", "Supported PIDs 61-80"),
    PidSpec(0x80, "PIDS_E", 4, bitmap_of(0x80), "", "Supported PIDs 81-A0"),
    PidSpec(0xA0, "PIDS_F", 4, bitmap_of(0xA0), "", "Supported PIDs A1-C0"),
    PidSpec(0xC0, "PIDS_G", 4, bitmap_of(0xC0), "", "Supported PIDs C1-E0"),
)

PIDS: dict[int, PidSpec] = {row.pid: row for row in _ROWS}
"""The table by PID number."""

ALIASES: dict[str, str] = {
    "load": "ENGINE_LOAD",
    "coolant": "COOLANT_TEMP",
    "map": "INTAKE_PRESSURE",
    "manifold-pressure": "INTAKE_PRESSURE",
    "engine-speed": "RPM",
    "speed-rpm": "RPM",
    "vehicle-speed": "SPEED",
    "iat": "INTAKE_TEMP",
    "intake-temperature": "INTAKE_TEMP",
    "throttle": "THROTTLE_POS",
    "baro": "BAROMETRIC_PRESSURE",
}
"""Other names ``obd-scan live`` accepts, lower case, for the table's names."""

BITMAP_PIDS = tuple(row.pid for row in _ROWS if row.name.startswith("PIDS_"))
"""The support bitmap PIDs 0x00, 0x20, ... 0xC0."""

_BY_NAME = {row.name: row.pid for row in _ROWS}


def lookup_pid(text: str) -> int:
    """A PID number from a name (``RPM``, ``rpm``, ``map``), or from a number in hex as PIDs
    are written (``0C``, ``0x0C``); raises KeyError with the accepted forms."""
    key = text.strip()
    name = key.upper() if key.upper() in _BY_NAME else ALIASES.get(key.lower())
    if name is not None:
        return _BY_NAME[name]
    try:
        number = int(key, 16)
    except ValueError:
        number = -1
    if 0 <= number <= 0xFF:
        return number
    names = ", ".join(sorted(name.lower() for name in _BY_NAME))
    raise KeyError(f"unknown PID {text!r}: give a hex number (0C) or a name ({names})")
