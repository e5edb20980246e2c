"""Mode 06 on-board monitoring test results (SAE J1979 on CAN): records, units and scaling.

A positive answer ``46`` carries 9-byte records ``MID TID UASID Vhi Vlo MINhi MINlo MAXhi
MAXlo``; the unit-and-scaling ID (UASID) says how to read the three 16-bit numbers, signed
for IDs >= 0x80. Requests for MID 0x00, 0x20, ... answer with support bitmaps instead.
Pure functions; python-OBD's ``UnitsAndScaling`` table agrees with the values below.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

__all__ = [
    "UnitScaling",
    "UNITS_AND_SCALING",
    "MONITOR_NAMES",
    "TestResult",
    "monitor_name",
    "decode_test_results",
]

RECORD_LENGTH = 9


@dataclass(frozen=True)
class UnitScaling:
    """How one UASID reads a 16-bit test value: ``raw * scale + offset`` in ``unit``."""

    scale: float
    unit: str
    offset: float = 0.0
    signed: bool = False

    def value(self, raw: int) -> float:
        if self.signed and raw >= 0x8000:
            raw -= 0x10000
        # rounded so that 0x0747 * 0.01 reads 18.63, not 18.630000000000003
        return round(raw * self.scale + self.offset, 9)


def _table() -> dict[int, UnitScaling]:
    unsigned: dict[int, tuple[float, str] | tuple[float, str, float]] = {
        0x01: (1, ""),
        0x02: (0.1, ""),
        0x03: (0.01, ""),
        0x04: (0.001, ""),
        0x05: (0.0000305, ""),
        0x06: (0.000305, ""),
        0x07: (0.25, "rpm"),
        0x08: (0.01, "km/h"),
        0x09: (1, "km/h"),
        0x0A: (0.122, "mV"),
        0x0B: (0.001, "V"),
        0x0C: (0.01, "V"),
        0x0D: (0.00390625, "mA"),
        0x0E: (0.001, "A"),
        0x0F: (0.01, "A"),
        0x10: (1, "ms"),
        0x11: (100, "ms"),
        0x12: (1, "s"),
        0x13: (1, "mOhm"),
        0x14: (1, "Ohm"),
        0x15: (1, "kOhm"),
        0x16: (0.1, "degC", -40.0),
        0x17: (0.01, "kPa"),
        0x18: (0.0117, "kPa"),
        0x19: (0.079, "kPa"),
        0x1A: (1, "kPa"),
        0x1B: (10, "kPa"),
        0x1C: (0.01, "deg"),
        0x1D: (0.5, "deg"),
        0x1E: (0.0000305, "lambda"),
        0x1F: (0.05, "A/F"),
        0x20: (0.00390625, "ratio"),
        0x21: (1, "mHz"),
        0x22: (1, "Hz"),
        0x23: (1, "kHz"),
        0x24: (1, "counts"),
        0x25: (1, "km"),
        0x26: (0.1, "mV/ms"),
        0x27: (0.01, "g/s"),
        0x28: (1, "g/s"),
        0x29: (0.25, "Pa/s"),
        0x2A: (0.001, "kg/h"),
        0x2B: (1, "switches"),
        0x2C: (0.01, "g/cyl"),
        0x2D: (0.01, "mg/stroke"),
        0x2F: (0.01, "%"),
        0x30: (0.001526, "%"),
        0x31: (0.001, "L"),
        0x32: (0.0000305, "in"),
        0x33: (0.00024414, "ratio"),
        0x34: (1, "min"),
        0x35: (10, "ms"),
        0x36: (0.01, "g"),
        0x37: (0.1, "g"),
        0x38: (1, "g"),
        0x39: (0.01, "%", -327.68),
        0x3A: (0.001, "g"),
        0x3B: (0.0001, "g"),
        0x3C: (0.1, "us"),
        0x3D: (0.01, "mA"),
        0x3E: (0.00006103516, "mm2"),
        0x3F: (0.01, "L"),
        0x40: (1, "ppm"),
        0x41: (0.01, "uA"),
    }
    signed: dict[int, tuple[float, str]] = {
        0x81: (1, ""),
        0x82: (0.1, ""),
        0x83: (0.01, ""),
        0x84: (0.001, ""),
        0x85: (0.0000305, ""),
        0x86: (0.000305, ""),
        0x87: (1, "ppm"),
        0x8A: (0.122, "mV"),
        0x8B: (0.001, "V"),
        0x8C: (0.01, "V"),
        0x8D: (0.00390625, "mA"),
        0x8E: (0.001, "A"),
        0x90: (1, "ms"),
        0x96: (0.1, "degC"),
        0x99: (0.1, "kPa"),
        0x9C: (0.01, "deg"),
        0x9D: (0.5, "deg"),
        0xA8: (1, "g/s"),
        0xA9: (0.25, "Pa/s"),
        0xAD: (0.01, "mg/stroke"),
        0xAE: (0.1, "mg/stroke"),
        0xAF: (0.01, "%"),
        0xB0: (0.003052, "%"),
        0xB1: (2, "mV/s"),
        0xFC: (0.01, "kPa"),
        0xFD: (0.001, "kPa"),
        0xFE: (0.25, "Pa"),
    }
    table = {uas: UnitScaling(*spec) for uas, spec in unsigned.items()}
    table.update({uas: UnitScaling(s, u, signed=True) for uas, (s, u) in signed.items()})
    return table


UNITS_AND_SCALING: dict[int, UnitScaling] = _table()
"""SAE J1979 Appendix E unit-and-scaling IDs (0x2E, a boolean, is read as a raw count)."""

MONITOR_NAMES: dict[int, str] = {
    0x01: "O2 Sensor Monitor Bank 1 Sensor 1",
    0x02: "O2 Sensor Monitor Bank 1 Sensor 2",
    0x03: "O2 Sensor Monitor Bank 1 Sensor 3",
    0x04: "O2 Sensor Monitor Bank 1 Sensor 4",
    0x05: "O2 Sensor Monitor Bank 2 Sensor 1",
    0x06: "O2 Sensor Monitor Bank 2 Sensor 2",
    0x21: "Catalyst Monitor Bank 1",
    0x22: "Catalyst Monitor Bank 2",
    0x31: "EGR Monitor Bank 1",
    0x32: "EGR Monitor Bank 2",
    0x35: "VVT Monitor Bank 1",
    0x36: "VVT Monitor Bank 2",
    0x39: 'EVAP Monitor (Cap Off / 0.150")',
    0x3A: 'EVAP Monitor (0.090")',
    0x3B: 'EVAP Monitor (0.040")',
    0x3C: 'EVAP Monitor (0.020")',
    0x3D: "Purge Flow Monitor",
    0x41: "O2 Sensor Heater Monitor Bank 1 Sensor 1",
    0x42: "O2 Sensor Heater Monitor Bank 1 Sensor 2",
    0x61: "Heated Catalyst Monitor Bank 1",
    0x71: "Secondary Air Monitor 1",
    0x81: "Fuel System Monitor Bank 1",
    0x82: "Fuel System Monitor Bank 2",
    0x85: "Boost Pressure Control Monitor Bank 1",
    0xA1: "Misfire Monitor General Data",
    0xA2: "Misfire Cylinder 1 Data",
    0xA3: "Misfire Cylinder 2 Data",
    0xA4: "Misfire Cylinder 3 Data",
    0xA5: "Misfire Cylinder 4 Data",
}
"""Standard on-board monitor IDs (a subset of J1979 Appendix D)."""


def monitor_name(mid: int) -> str:
    if mid in MONITOR_NAMES:
        return MONITOR_NAMES[mid]
    if 0xE1 <= mid <= 0xFF:
        return f"Manufacturer Monitor 0x{mid:02X}"
    return f"Monitor 0x{mid:02X}"


@dataclass(frozen=True)
class TestResult:
    """One mode 06 record: a test's value against its limits, already scaled."""

    mid: int
    tid: int
    uas_id: int
    value: float
    minimum: float
    maximum: float
    unit: str
    raw: tuple[int, int, int]

    @property
    def monitor(self) -> str:
        return monitor_name(self.mid)

    @property
    def passed(self) -> bool:
        return self.minimum <= self.value <= self.maximum

    def as_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out.update(monitor=self.monitor, passed=self.passed, raw=list(self.raw))
        return out


def decode_test_results(records: bytes) -> list[TestResult]:
    """The records following the ``46`` byte; raises ValueError on a length that is not 9k."""
    if len(records) % RECORD_LENGTH:
        raise ValueError(f"mode 06 answer of {len(records)} bytes is not a run of 9-byte records")
    results = []
    for i in range(0, len(records), RECORD_LENGTH):
        mid, tid, uas_id = records[i], records[i + 1], records[i + 2]
        raws = tuple(int.from_bytes(records[j : j + 2], "big") for j in (i + 3, i + 5, i + 7))
        scaling = UNITS_AND_SCALING.get(uas_id, UnitScaling(1, f"UAS 0x{uas_id:02X}"))
        results.append(
            TestResult(
                mid=mid,
                tid=tid,
                uas_id=uas_id,
                value=scaling.value(raws[0]),
                minimum=scaling.value(raws[1]),
                maximum=scaling.value(raws[2]),
                unit=scaling.unit,
                raw=(raws[0], raws[1], raws[2]),
            )
        )
    return results
