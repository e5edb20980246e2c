"""Diagnostic trouble codes: the SAE J2012 codes of this ECU and their two-byte encoding.

A DTC is one letter (P powertrain, C chassis, B body, U network) and four hex digits. On the
wire (SAE J1979 modes 03/07/0A, J1939-style fault frames) it is two bytes: bits 7-6 of the
high byte give the letter (00 P, 01 C, 10 B, 11 U), bits 5-4 the first digit (0-3), bits
3-0 the second digit and the low byte the last two digits: P0401 = ``04 01``,
U0100 = ``C1 00``.

The table of this ECU (docs/obd.md gives the reasons):

=================  =====  ============================================================
fault family       code   SAE J2012 text
=================  =====  ============================================================
leak               P2279  Intake Air System Leak
egr                P0401  Exhaust Gas Recirculation Flow Insufficient Detected
pressure-sensor    P0106  Manifold Absolute Pressure/Barometric Pressure Circuit
                          Range/Performance
temp-sensor        P0111  Intake Air Temperature Sensor 1 Circuit Range/Performance
(stale frames)     U0100  Lost Communication With ECM/PCM "A"
=================  =====  ============================================================
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from simulator.faults import FaultFamily

__all__ = [
    "Dtc",
    "DtcFormatError",
    "FAMILY_DTC",
    "LOST_COMMUNICATION_DTC",
    "DTC_TEXT",
    "dtc_for_family",
    "family_for_dtc",
]

_LETTERS = "PCBU"
_DTC_TEXT_RE = re.compile(r"^([PCBU])([0-3])([0-9A-F]{3})$")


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
        return DTC_TEXT.get(self, "")

    def __str__(self) -> str:
        return self.code


FAMILY_DTC: dict[FaultFamily, Dtc] = {
    FaultFamily.LEAK: Dtc.parse("P2279"),
    FaultFamily.EGR: Dtc.parse("P0401"),
    FaultFamily.PRESSURE_SENSOR: Dtc.parse("P0106"),
    FaultFamily.TEMP_SENSOR: Dtc.parse("P0111"),
}
"""The DTC each fault family of Sec. 2.2 sets."""

# The sensor frames come from the ENGINE node of dbc/engine.dbc, the engine control module;
# J2012 names a lost link to it U0100 "Lost Communication With ECM/PCM A". (U0107, throttle
# actuator module, would claim a module this network does not have.)
LOST_COMMUNICATION_DTC = Dtc.parse("U0100")

DTC_TEXT: dict[Dtc, str] = {
    FAMILY_DTC[FaultFamily.LEAK]: "Intake Air System Leak",
    FAMILY_DTC[FaultFamily.EGR]: "Exhaust Gas Recirculation Flow Insufficient Detected",
    FAMILY_DTC[FaultFamily.PRESSURE_SENSOR]: (
        "Manifold Absolute Pressure/Barometric Pressure Circuit Range/Performance"
    ),
    FAMILY_DTC[FaultFamily.TEMP_SENSOR]: (
        "Intake Air Temperature Sensor 1 Circuit Range/Performance"
    ),
    LOST_COMMUNICATION_DTC: 'Lost Communication With ECM/PCM "A"',
}


def dtc_for_family(family: FaultFamily) -> Dtc:
    """The DTC a fault family sets; ``ValueError`` for ``FaultFamily.NONE``."""
    try:
        return FAMILY_DTC[family]
    except KeyError:
        raise ValueError(f"fault family {family.value!r} sets no DTC") from None


def family_for_dtc(dtc: Dtc) -> FaultFamily | None:
    """The fault family behind a DTC, None for the lost-communication code."""
    for family, code in FAMILY_DTC.items():
        if code == dtc:
            return family
    return None
