"""Diagnostic trouble codes: the two-byte SAE J2012 encoding and the standard descriptions.

Pure functions. The table holds the codes this project's service sets (P2279, P0401, P0106,
P0111 and their relatives) and the ones a scan tool meets most often on petrol engines; a
code outside it is shown as the code alone, since a wrong text is worse than none.
"""

from __future__ import annotations

import re

__all__ = ["DESCRIPTIONS", "decode_dtc", "encode_dtc", "describe", "split_dtcs"]

_LETTERS = "PCBU"
_CODE_RE = re.compile(r"^([PCBU])([0-3])([0-9A-F])([0-9A-F]{2})$")

# SAE J2012 / ISO 15031-6 generic (ISO/SAE controlled) codes.
DESCRIPTIONS: dict[str, str] = {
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
    "P2279": "Intake Air System Leak",
    "P2135": "Throttle/Pedal Position Sensor/Switch A / B Voltage Correlation",
    "U0001": "High Speed CAN Communication Bus",
    "U0073": "Control Module Communication Bus A Off",
    "U0100": "Lost Communication With ECM/PCM A",
    "U0101": "Lost Communication With TCM",
    "U0121": "Lost Communication With Anti-Lock Brake System (ABS) Control Module",
    "U0140": "Lost Communication With Body Control Module",
    "U0155": "Lost Communication With Instrument Panel Cluster (IPC) Control Module",
}


def decode_dtc(high: int, low: int) -> str:
    """The code of a two-byte DTC: ``0x04 0x01`` is P0401, ``0xC1 0x00`` is U0100."""
    letter = _LETTERS[(high >> 6) & 0x03]
    return f"{letter}{(high >> 4) & 0x03}{high & 0x0F:X}{low:02X}"


def encode_dtc(code: str) -> bytes:
    """The two bytes of a code such as ``P0401``; raises ValueError on a malformed code."""
    match = _CODE_RE.match(code.strip().upper())
    if match is None:
        raise ValueError(f"not a DTC: {code!r} (expected e.g. P0401)")
    letter, second, third, last = match.groups()
    high = (_LETTERS.index(letter) << 6) | (int(second) << 4) | int(third, 16)
    return bytes([high, int(last, 16)])


def describe(code: str) -> str | None:
    """The standard description of a code, or None when the table does not hold it."""
    return DESCRIPTIONS.get(code.upper())


def split_dtcs(data: bytes) -> list[str]:
    """Codes of a run of two-byte DTCs; ``00 00`` entries (padding by some ECUs) are dropped."""
    codes = []
    for i in range(0, len(data) - 1, 2):
        if data[i] == 0 and data[i + 1] == 0:
            continue
        codes.append(decode_dtc(data[i], data[i + 1]))
    return codes
