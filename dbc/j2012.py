"""SAE J2012 diagnostic trouble codes: the one two-byte codec and the standard descriptions.

A DTC is one letter (P powertrain, C chassis, B body, U network) and four hex digits. On the
wire (SAE J1979 modes 03/07/0A, the fault frame of dbc/engine.dbc) it is two bytes: bits 7-6
of the high byte give the letter (00 P, 01 C, 10 B, 11 U), bits 5-4 the first digit (0-3),
bits 3-0 the second digit and the low byte the last two digits: P0401 = ``04 01``,
U0100 = ``C1 00``. The service encodes with it, the scan tool decodes with it.

Pure functions. The table holds the codes this project's service sets (P2279, P0401, P0106,
P0111, U0100, P2226-P2230 barometric pressure, P0070-P0074 ambient air temperature, and their
relatives) and the ones a scan tool meets most often on petrol engines; a code outside it is
shown as the code alone, since a wrong text is worse than none.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

__all__ = ["DESCRIPTIONS", "Dtc", "DtcFormatError", "describe", "split_dtcs"]

_LETTERS = "PCBU"
_DTC_TEXT_RE = re.compile(r"^([PCBU])([0-3])([0-9A-F]{3})$")

# SAE J2012 / ISO 15031-6 generic (ISO/SAE controlled) codes.
DESCRIPTIONS: dict[str, str] = {
    "P0068": "MAP/MAF - Throttle Position Correlation",
    "P0070": "Ambient Air Temperature Sensor Circuit",
    "P0071": "Ambient Air Temperature Sensor Range/Performance",
    "P0072": "Ambient Air Temperature Sensor Circuit Low",
    "P0073": "Ambient Air Temperature Sensor Circuit High",
    "P0074": "Ambient Air Temperature Sensor Circuit Intermittent",
    "P0100": "Mass or Volume Air Flow Circuit",
    "P0101": "Mass or Volume Air Flow Circuit Range/Performance",
    "P0102": "Mass or Volume Air Flow Circuit Low Input",
    "P0103": "Mass or Volume Air Flow Circuit High Input",
    "P0105": "Manifold Absolute Pressure/Barometric Pressure Circuit",
    "P0106": "Manifold Absolute Pressure/Barometric Pressure Circuit Range/Performance",
    "P0107": "Manifold Absolute Pressure/Barometric Pressure Circuit Low Input",
    "P0108": "Manifold Absolute Pressure/Barometric Pressure Circuit High Input",
    "P0110": "Intake Air Temperature Sensor 1 Circuit",
    "P0111": "Intake Air Temperature Sensor 1 Circuit Range/Performance",
    "P0112": "Intake Air Temperature Sensor 1 Circuit Low",
    "P0113": "Intake Air Temperature Sensor 1 Circuit High",
    "P0115": "Engine Coolant Temperature Circuit",
    "P0116": "Engine Coolant Temperature Circuit Range/Performance",
    "P0117": "Engine Coolant Temperature Circuit Low",
    "P0118": "Engine Coolant Temperature Circuit High",
    "P0120": "Throttle/Pedal Position Sensor/Switch A Circuit",
    "P0121": "Throttle/Pedal Position Sensor/Switch A Circuit Range/Performance",
    "P0122": "Throttle/Pedal Position Sensor/Switch A Circuit Low",
    "P0123": "Throttle/Pedal Position Sensor/Switch A Circuit High",
    "P0125": "Insufficient Coolant Temperature for Closed Loop Fuel Control",
    "P0128": "Coolant Thermostat (Coolant Temperature Below Thermostat Regulating Temperature)",
    "P0130": "O2 Sensor Circuit (Bank 1 Sensor 1)",
    "P0131": "O2 Sensor Circuit Low Voltage (Bank 1 Sensor 1)",
    "P0132": "O2 Sensor Circuit High Voltage (Bank 1 Sensor 1)",
    "P0133": "O2 Sensor Circuit Slow Response (Bank 1 Sensor 1)",
    "P0134": "O2 Sensor Circuit No Activity Detected (Bank 1 Sensor 1)",
    "P0135": "O2 Sensor Heater Circuit (Bank 1 Sensor 1)",
    "P0141": "O2 Sensor Heater Circuit (Bank 1 Sensor 2)",
    "P0171": "System Too Lean (Bank 1)",
    "P0172": "System Too Rich (Bank 1)",
    "P0174": "System Too Lean (Bank 2)",
    "P0175": "System Too Rich (Bank 2)",
    "P0300": "Random/Multiple Cylinder Misfire Detected",
    "P0301": "Cylinder 1 Misfire Detected",
    "P0302": "Cylinder 2 Misfire Detected",
    "P0303": "Cylinder 3 Misfire Detected",
    "P0304": "Cylinder 4 Misfire Detected",
    "P0305": "Cylinder 5 Misfire Detected",
    "P0306": "Cylinder 6 Misfire Detected",
    "P0325": "Knock Sensor 1 Circuit (Bank 1 or Single Sensor)",
    "P0335": "Crankshaft Position Sensor A Circuit",
    "P0340": "Camshaft Position Sensor A Circuit (Bank 1 or Single Sensor)",
    "P0400": "Exhaust Gas Recirculation Flow",
    "P0401": "Exhaust Gas Recirculation Flow Insufficient Detected",
    "P0402": "Exhaust Gas Recirculation Flow Excessive Detected",
    "P0403": "Exhaust Gas Recirculation Control Circuit",
    "P0404": "Exhaust Gas Recirculation Control Circuit Range/Performance",
    "P0405": "Exhaust Gas Recirculation Sensor A Circuit Low",
    "P0406": "Exhaust Gas Recirculation Sensor A Circuit High",
    "P0420": "Catalyst System Efficiency Below Threshold (Bank 1)",
    "P0430": "Catalyst System Efficiency Below Threshold (Bank 2)",
    "P0440": "Evaporative Emission System",
    "P0442": "Evaporative Emission System Leak Detected (small leak)",
    "P0455": "Evaporative Emission System Leak Detected (large leak)",
    "P0456": "Evaporative Emission System Leak Detected (very small leak)",
    "P0500": "Vehicle Speed Sensor A",
    "P0505": "Idle Air Control System",
    "P0506": "Idle Air Control System RPM Lower Than Expected",
    "P0507": "Idle Air Control System RPM Higher Than Expected",
    "P0562": "System Voltage Low",
    "P0563": "System Voltage High",
    "P0600": "Serial Communication Link",
    "P0601": "Internal Control Module Memory Check Sum Error",
    "P0606": "Control Module Processor",
    "P0700": "Transmission Control System (MIL Request)",
    "P2226": "Barometric Pressure Circuit",
    "P2227": "Barometric Pressure Circuit Range/Performance",
    "P2228": "Barometric Pressure Circuit Low",
    "P2229": "Barometric Pressure Circuit High",
    "P2230": "Barometric Pressure Circuit Intermittent/Erratic",
    "P2279": "Intake Air System Leak",
    "P2135": "Throttle/Pedal Position Sensor/Switch A / B Voltage Correlation",
    "U0001": "High Speed CAN Communication Bus",
    "U0073": "Control Module Communication Bus A Off",
    "U0100": 'Lost Communication With ECM/PCM "A"',
    "U0101": "Lost Communication With TCM",
    "U0121": "Lost Communication With Anti-Lock Brake System (ABS) Control Module",
    "U0140": "Lost Communication With Body Control Module",
    "U0155": "Lost Communication With Instrument Panel Cluster (IPC) Control Module",
}


class DtcFormatError(ValueError):
    """A DTC that is not a valid J2012 code or two-byte encoding."""


@dataclass(frozen=True, order=True)
class Dtc:
    """One diagnostic trouble code, held as its 16-bit J2012 encoding (``0x0401``)."""

    value: int

    def __post_init__(self) -> None:
        if not 0 < self.value <= 0xFFFF:
            # 0x0000 is "no DTC" in every list and frame, never a code.
            raise DtcFormatError(f"DTC encoding {self.value:#06x} outside 0x0001..0xFFFF")

    @classmethod
    def parse(cls, text: str) -> Dtc:
        """``Dtc.parse("P0401")``; raises :class:`DtcFormatError` naming the bad text."""
        match = _DTC_TEXT_RE.match(text.strip().upper())
        if match is None:
            raise DtcFormatError(
                f"bad DTC {text!r}: expected a letter P/C/B/U, a digit 0-3 and three hex digits"
            )
        letter, first, rest = match.groups()
        return cls((_LETTERS.index(letter) << 14) | (int(first) << 12) | int(rest, 16))

    @classmethod
    def from_bytes(cls, data: bytes) -> Dtc:
        if len(data) != 2:
            raise DtcFormatError(f"a DTC is two bytes, got {len(data)}: {data.hex(' ')}")
        return cls(int.from_bytes(data, "big"))

    def to_bytes(self) -> bytes:
        return self.value.to_bytes(2, "big")

    @property
    def code(self) -> str:
        """The five-character code, e.g. ``"P0401"``."""
        return f"{_LETTERS[self.value >> 14]}{(self.value >> 12) & 0x3}{self.value & 0xFFF:03X}"

    @property
    def text(self) -> str:
        """The J2012 description, "" for a code outside :data:`DESCRIPTIONS`."""
        return DESCRIPTIONS.get(self.code, "")

    def __str__(self) -> str:
        return self.code


def describe(code: str) -> str | None:
    """The standard description of a code, or None when the table does not hold it."""
    return DESCRIPTIONS.get(code.upper())


def split_dtcs(data: bytes) -> list[str]:
    """Codes of a run of two-byte DTCs; ``00 00`` entries (padding by some ECUs) are dropped."""
    return [
        Dtc.from_bytes(data[i : i + 2]).code
        for i in range(0, len(data) - 1, 2)
        if data[i : i + 2] != b"\x00\x00"
    ]
