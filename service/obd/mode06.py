"""Service 06: on-board monitoring test results (SAE J1979 / ISO 15031-5 on CAN).

``06 MID`` -> ``46`` followed by one 9-byte record per test of that monitor,
``MID TID UASID Vhi Vlo MINhi MINlo MAXhi MAXlo``; ``06 00`` / ``06 20`` ... ``06 E0`` (up to six
in one request) -> support bitmaps. Each monitor has one test, TID 0x80 (manufacturer-defined
range), whose value is the monitor's estimated fault size against the limits a size test would
apply, with unit-and-scaling ID 0xAF (signed, 0.01 %: python-OBD's ``UAS_IDS[0xAF]``), since the
sensor faults are signed (over/under reading). Before a monitor has produced a result since the
last clear the value and both limits are zero, as J1979 asks.

====  ===============================  =====================================================
MID   monitor                          why this MID
====  ===============================  =====================================================
0x31  EGR monitor bank 1 (P0401)       the J1979 standard MID
0xE1  intake air system leak (P2279)   no J1979 MID; 0xE1-0xFF are manufacturer-defined
0xE2  MAP sensor rationality (P0106)   no J1979 MID (comprehensive components)
0xE3  IAT sensor rationality (P0111)   no J1979 MID (comprehensive components)
0xE4  MAP/throttle correlation         no J1979 MID; engine_load "vehicle" only: a leak or a
      (P0068)                          MAP reading low, not told apart (docs/obd.md); its
                                       value the MAP deviation, the MAP sensor's limits
====  ===============================  =====================================================
"""

from __future__ import annotations

from dataclasses import dataclass

from dbc.j2012 import Dtc
from dbc.states import FaultFamily
from service.diagnostics.dtc_table import FAMILY_DTC, MAP_THROTTLE_CORRELATION_DTC
from service.diagnostics.memory import MonitorResult
from service.obd.ecu_view import EcuView
from service.obd.responses import (
    NRC_SUBFUNCTION_NOT_SUPPORTED,
    POSITIVE_OFFSET,
    RequestRejected,
    is_bitmap_id,
    supported_bitmap,
)

__all__ = [
    "SID",
    "TID_FAULT_SIZE",
    "UASID_PERCENT_SIGNED",
    "OnBoardMonitor",
    "MONITORS",
    "test_record",
    "handle",
]

SID = 0x06
MAX_MIDS_PER_REQUEST = 6
TID_FAULT_SIZE = 0x80
UASID_PERCENT_SIGNED = 0xAF
_PERCENT_PER_COUNT = 0.01


@dataclass(frozen=True)
class OnBoardMonitor:
    mid: int
    family: FaultFamily
    name: str
    dtc: Dtc | None = None
    """The monitor's DTC where it is not its family's (P0068)."""

    @property
    def code(self) -> Dtc:
        return self.dtc if self.dtc is not None else FAMILY_DTC[self.family]


MONITORS: dict[int, OnBoardMonitor] = {
    m.mid: m
    for m in (
        OnBoardMonitor(0x31, FaultFamily.EGR, "EGR Monitor Bank 1"),
        OnBoardMonitor(0xE1, FaultFamily.LEAK, "Intake Air System Leak Monitor"),
        OnBoardMonitor(0xE2, FaultFamily.PRESSURE_SENSOR, "MAP Sensor Rationality Monitor"),
        OnBoardMonitor(0xE3, FaultFamily.TEMP_SENSOR, "IAT Sensor Rationality Monitor"),
        OnBoardMonitor(
            0xE4,
            FaultFamily.PRESSURE_SENSOR,
            "MAP/Throttle Correlation Monitor (leak or MAP low)",
            MAP_THROTTLE_CORRELATION_DTC,
        ),
    )
}


def _signed_word(percent: float) -> bytes:
    counts = round(percent / _PERCENT_PER_COUNT)
    return max(-0x8000, min(0x7FFF, counts)).to_bytes(2, "big", signed=True)


def test_record(mid: int, result: MonitorResult) -> bytes:
    """The 9-byte record of a monitor's fault-size test."""
    return (
        bytes((mid, TID_FAULT_SIZE, UASID_PERCENT_SIGNED))
        + _signed_word(result.test_value_percent)
        + _signed_word(result.min_percent)
        + _signed_word(result.max_percent)
    )


def _is_supported_bitmap(mid: int) -> bool:
    return is_bitmap_id(mid) and any(m > mid for m in MONITORS)


def handle(request: bytes, ecu: EcuView) -> bytes:
    mids = request[1:]
    if not 1 <= len(mids) <= MAX_MIDS_PER_REQUEST:
        raise RequestRejected(
            NRC_SUBFUNCTION_NOT_SUPPORTED, f"service 06 takes 1-6 MIDs, got {len(mids)}"
        )
    if len(mids) == 1 and mids[0] in MONITORS:
        monitor = MONITORS[mids[0]]
        record = test_record(monitor.mid, ecu.memory.monitor_result_of(monitor.code))
        return bytes((SID + POSITIVE_OFFSET,)) + record
    if not all(is_bitmap_id(mid) for mid in mids):
        # J1979: only support-MID requests may ask for several MIDs at once.
        raise RequestRejected(
            NRC_SUBFUNCTION_NOT_SUPPORTED, f"MID(s) {mids.hex(' ')} not supported"
        )
    out = bytearray((SID + POSITIVE_OFFSET,))
    for mid in mids:
        if _is_supported_bitmap(mid):
            out += bytes((mid,)) + supported_bitmap(mid, MONITORS)
    if len(out) == 1:
        raise RequestRejected(
            NRC_SUBFUNCTION_NOT_SUPPORTED, f"MID(s) {mids.hex(' ')} not supported"
        )
    return bytes(out)
