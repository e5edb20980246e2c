"""The UDS view of the DTC memory: the 3-byte DTC and the status byte of ISO 14229-1 Annex D.

The 3-byte DTC (DTCFormat_04 of SAE J2012-DA) is the J2012 two-byte code and a failure-type
byte (FTB, J2012-DA), one fixed FTB per code so that a fault is always the same DTC:

=====  ====  ==========================================================================
code   FTB   J2012-DA failure type
=====  ====  ==========================================================================
P2279  0x7A  fluid leak or seal failure (the intake manifold leaks air)
P0401  0x92  performance or incorrect operation (EGR flow insufficient)
P0106  0x64  signal plausibility failure (the MAP reading disagrees with the model)
P0111  0x64  signal plausibility failure (the IAT reading disagrees with the model)
U0100  0x87  missing message (the ECM's sensor frames are stale)
P1110  0x00  no sub-type information (adaptation at limit)
P0068  0x64  signal plausibility failure (MAP below what the throttle predicts: leak or MAP)
P1111  0x00  no sub-type information (an air-path fault unlike every known one)
P2226  0x29  signal invalid (the baro signal has no value)
P2227  0x64  signal plausibility failure (the baro disagrees with MAP, or is stuck)
P2228  0x16  circuit voltage below threshold (baro below 0.50 bar)
P2229  0x17  circuit voltage above threshold (baro above 1.10 bar)
P2230  0x2F  signal erratic (the baro jumps)
P0070  0x29  signal invalid (the ambient temperature signal has no value)
P0071  0x64  signal plausibility failure (ambient and manifold disagree after a soak)
P0072  0x16  circuit voltage below threshold (an NTC shorted low reads hot)
P0073  0x17  circuit voltage above threshold (an NTC open reads cold)
P0074  0x2F  signal erratic (the ambient temperature jumps)
=====  ====  ==========================================================================

The status bits from what :class:`~service.diagnostics.memory.DtcRecord` records:

====  ======================================  ==============================================
bit   ISO 14229-1 name                        DTC memory
====  ======================================  ==============================================
0     testFailed                              ``test_failed``: a failure detected, no passing
                                              run since
1     testFailedThisOperationCycle            ``failed_this_cycle``
2     pendingDTC                              ``pending``
3     confirmedDTC                            ``confirmed``
4     testNotCompletedSinceLastClear          not ``completed_since_clear``
5     testFailedSinceLastClear                ``failed_since_clear``
6     testNotCompletedThisOperationCycle      neither ``failed_this_cycle`` nor
                                              ``passed_this_cycle``
7     warningIndicatorRequested               ``mil``
====  ======================================  ==============================================

After a clear every DTC reads 0x50 (not completed since the clear, nor this cycle).
"""

from __future__ import annotations

from dbc.j2012 import Dtc
from dbc.states import FaultFamily
from dbc.uds import DtcStatusBit, dtc24
from service.diagnostics.dtc_table import (
    ADAPTATION_LIMIT_DTC,
    FAMILY_DTC,
    LOST_COMMUNICATION_DTC,
    MAP_THROTTLE_CORRELATION_DTC,
    UNIDENTIFIED_FAULT_DTC,
)
from service.diagnostics.memory import MONITORED_DTCS, DtcMemory, DtcRecord

__all__ = ["FAILURE_TYPE", "dtc_number", "dtc_of_number", "status_byte", "dtc_records"]

FAILURE_TYPE: dict[Dtc, int] = {
    FAMILY_DTC[FaultFamily.LEAK]: 0x7A,
    FAMILY_DTC[FaultFamily.EGR]: 0x92,
    FAMILY_DTC[FaultFamily.PRESSURE_SENSOR]: 0x64,
    FAMILY_DTC[FaultFamily.TEMP_SENSOR]: 0x64,
    LOST_COMMUNICATION_DTC: 0x87,
    ADAPTATION_LIMIT_DTC: 0x00,
    MAP_THROTTLE_CORRELATION_DTC: 0x64,
    UNIDENTIFIED_FAULT_DTC: 0x00,
    **{
        Dtc.parse(code): ftb
        for code, ftb in (
            ("P2226", 0x29),
            ("P2227", 0x64),
            ("P2228", 0x16),
            ("P2229", 0x17),
            ("P2230", 0x2F),
            ("P0070", 0x29),
            ("P0071", 0x64),
            ("P0072", 0x16),
            ("P0073", 0x17),
            ("P0074", 0x2F),
        )
    },
}
"""The failure-type byte of each monitored DTC (table above)."""

_BY_NUMBER = {dtc24(dtc.value, FAILURE_TYPE[dtc]): dtc for dtc in MONITORED_DTCS}


def dtc_number(dtc: Dtc) -> int:
    """The 3-byte DTC of a monitored code."""
    return dtc24(dtc.value, FAILURE_TYPE[dtc])


def dtc_of_number(number: int) -> Dtc | None:
    """The monitored code a 3-byte DTC names, None if it is not one of this ECU."""
    return _BY_NUMBER.get(number)


def status_byte(record: DtcRecord) -> int:
    bits = DtcStatusBit(0)
    if record.test_failed:
        bits |= DtcStatusBit.TEST_FAILED
    if record.failed_this_cycle:
        bits |= DtcStatusBit.TEST_FAILED_THIS_OPERATION_CYCLE
    if record.pending:
        bits |= DtcStatusBit.PENDING_DTC
    if record.confirmed:
        bits |= DtcStatusBit.CONFIRMED_DTC
    if not record.completed_since_clear:
        bits |= DtcStatusBit.TEST_NOT_COMPLETED_SINCE_LAST_CLEAR
    if record.failed_since_clear:
        bits |= DtcStatusBit.TEST_FAILED_SINCE_LAST_CLEAR
    if not (record.failed_this_cycle or record.passed_this_cycle):
        bits |= DtcStatusBit.TEST_NOT_COMPLETED_THIS_OPERATION_CYCLE
    if record.mil:
        bits |= DtcStatusBit.WARNING_INDICATOR_REQUESTED
    return int(bits)


def dtc_records(memory: DtcMemory) -> list[tuple[int, int]]:
    """(3-byte DTC, status byte) of every monitored DTC, in the DTC table's order."""
    return [(dtc_number(dtc), status_byte(memory.record_of(dtc))) for dtc in MONITORED_DTCS]
