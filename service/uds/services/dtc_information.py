"""0x19 ReadDTCInformation (sub-functions 0x01 0x02 0x03 0x04 0x06 0x0A 0x14) and 0x14
ClearDiagnosticInformation.

=====  ===================================  ====================================================
sub    request                              positive response (after ``59 sub``)
=====  ===================================  ====================================================
0x01   ``19 01 mask``                       availability mask, format 0x04, count (2 bytes)
0x02   ``19 02 mask``                       availability mask, then ``DTC(3) status`` per DTC
                                            whose status has a bit of ``mask``
0x03   ``19 03``                            ``DTC(3) record`` per stored snapshot (freeze frame)
0x04   ``19 04 DTC(3) record``              ``DTC(3) status``, then the snapshot: ``record
                                            count (DID data) ...`` (record 0x01 or 0xFF)
0x06   ``19 06 DTC(3) record``              ``DTC(3) status``, then ``record data(2)`` per
                                            extended data record (0x01-0x03, 0xFF all)
0x0A   ``19 0A``                            availability mask, ``DTC(3) status`` of every DTC
0x14   ``19 14``                            ``DTC(3) FDC`` per DTC whose fault detection counter
                                            is pre-failed (1-126: failing, not yet detected)
=====  ===================================  ====================================================

The fault detection counter (a signed byte) follows the debouncing: +127 when
``pending_after_samples`` consecutive samples have failed (a failure is detected), that
fraction of it while fewer have, -128 when ``passed_after_samples`` have passed, 0 otherwise.

0x14 ``14 FF FF FF`` clears every group as mode 04 does (pending and confirmed DTCs, freeze
frame, monitor results; a permanent DTC stays until its monitor passes); other groups are
NRC 0x31.
"""

from __future__ import annotations

from dbc.uds import (
    DIDS,
    DTC_FORMAT_J2012_DA_04,
    EXTENDED_DATA_RECORDS,
    EXTENDED_DATA_SIZE,
    SNAPSHOT_DIDS,
    SNAPSHOT_RECORD,
    STATUS_AVAILABILITY_MASK,
)
from service.bus.pending import DeferredAnswer
from service.diagnostics.dtc_table import family_for_dtc
from service.diagnostics.memory import MONITORED_DTCS, DebounceConfig, DtcRecord
from service.uds import nrc
from service.uds.dtc_status import dtc_number, dtc_of_number, dtc_records, status_byte
from service.uds.nrc import Rejected
from service.uds.services.read_data import VALUES
from service.uds.spec import ServerContext
from service.uds.view import UdsView

__all__ = ["SUBFUNCTIONS", "read_dtc_information", "clear_diagnostic_information"]

ALL_RECORDS = 0xFF
ALL_GROUPS = 0xFFFFFF

SUBFUNCTIONS = (0x01, 0x02, 0x03, 0x04, 0x06, 0x0A, 0x14)
_LENGTH = {0x01: 3, 0x02: 3, 0x03: 2, 0x04: 6, 0x06: 6, 0x0A: 2, 0x14: 2}


def _dtc_and_status(number: int, status: int) -> bytes:
    return number.to_bytes(3, "big") + bytes((status,))


def _asked_dtc(request: bytes, view: UdsView) -> tuple[int, int]:
    number = int.from_bytes(request[2:5], "big")
    dtc = dtc_of_number(number)
    if dtc is None:
        raise Rejected(nrc.REQUEST_OUT_OF_RANGE, f"DTC {number:06X} is not one of this ECU")
    return number, status_byte(view.memory.record_of(dtc))


def _snapshot(request: bytes, view: UdsView) -> bytes:
    number, status = _asked_dtc(request, view)
    record = request[5]
    if record not in (SNAPSHOT_RECORD, ALL_RECORDS):
        raise Rejected(nrc.REQUEST_OUT_OF_RANGE, f"snapshot record 0x{record:02X}")
    out = bytearray(_dtc_and_status(number, status))
    dtc = dtc_of_number(number)
    assert dtc is not None
    # Each stored DTC's own snapshot (two faults at once: each its own conditions).
    frame = view.memory.freeze_frame_of(dtc)
    if frame is not None:
        frozen = UdsView(frame.live, view.memory, fault_size_percent=frame.fault_size_percent)
        out += bytes((SNAPSHOT_RECORD, len(SNAPSHOT_DIDS)))
        for did in SNAPSHOT_DIDS:
            out += did.to_bytes(2, "big") + DIDS[did].encode(VALUES[did](frozen))
    return bytes(out)


def _extended_data(request: bytes, view: UdsView) -> bytes:
    number, status = _asked_dtc(request, view)
    wanted = request[5]
    if wanted != ALL_RECORDS and wanted not in EXTENDED_DATA_RECORDS:
        raise Rejected(nrc.REQUEST_OUT_OF_RANGE, f"extended data record 0x{wanted:02X}")
    dtc = dtc_of_number(number)
    assert dtc is not None
    record = view.memory.record_of(dtc)
    size = DIDS[0x0132]  # the fault size's int16 in 0.01 %
    values = {
        0x01: min(record.occurrences, 0xFFFF).to_bytes(EXTENDED_DATA_SIZE, "big"),
        0x02: min(record.passes, 0xFFFF).to_bytes(EXTENDED_DATA_SIZE, "big"),
        0x03: size.encode(
            record.test_value_percent if family_for_dtc(dtc) and record.has_result else None
        ),
    }
    out = bytearray(_dtc_and_status(number, status))
    for key in sorted(values):
        if wanted in (ALL_RECORDS, key):
            out += bytes((key,)) + values[key]
    return bytes(out)


def read_dtc_information(request: bytes, server: ServerContext) -> bytes:
    sub = request[1]
    if len(request) != _LENGTH[sub]:
        raise Rejected(nrc.INCORRECT_LENGTH_OR_FORMAT, f"sub-function 0x{sub:02X}")
    view = server.view()
    head = bytes((0x59, sub))
    records = dtc_records(view.memory)
    if sub in (0x01, 0x02):
        mask = request[2]
        matching = [(n, s) for n, s in records if s & mask & STATUS_AVAILABILITY_MASK]
        if sub == 0x01:
            count = len(matching).to_bytes(2, "big")
            return head + bytes((STATUS_AVAILABILITY_MASK, DTC_FORMAT_J2012_DA_04)) + count
        return head + bytes((STATUS_AVAILABILITY_MASK,)) + _records(matching)
    if sub == 0x0A:
        return head + bytes((STATUS_AVAILABILITY_MASK,)) + _records(records)
    if sub == 0x03:
        frames = view.memory.freeze_frames()
        return head + b"".join(
            dtc_number(f.dtc).to_bytes(3, "big") + bytes((SNAPSHOT_RECORD,)) for f in frames
        )
    if sub == 0x04:
        return head + _snapshot(request, view)
    if sub == 0x14:
        return head + _prefailed(view)
    return head + _extended_data(request, view)


def fault_detection_counter(record: DtcRecord, config: DebounceConfig) -> int:
    """ISO 14229-1's DTCFaultDetectionCounter, -128 ... +127, from the debouncing."""
    if record.fail_streak:
        return min(127, round(127 * record.fail_streak / config.pending_after_samples))
    if record.pass_streak:
        return -min(128, round(128 * record.pass_streak / config.passed_after_samples))
    return 0


def _prefailed(view: UdsView) -> bytes:
    out = bytearray()
    memory = view.memory
    for dtc in MONITORED_DTCS:
        counter = fault_detection_counter(memory.record_of(dtc), memory.config)
        if 0 < counter < 127:
            out += dtc_number(dtc).to_bytes(3, "big") + bytes((counter,))
    return bytes(out)


def _records(records: list[tuple[int, int]]) -> bytes:
    return b"".join(_dtc_and_status(number, status) for number, status in records)


def clear_diagnostic_information(request: bytes, server: ServerContext) -> DeferredAnswer:
    if len(request) != 4:
        raise Rejected(nrc.INCORRECT_LENGTH_OR_FORMAT, "14 takes a 3-byte group")
    group = int.from_bytes(request[1:4], "big")
    if group != ALL_GROUPS:
        raise Rejected(nrc.REQUEST_OUT_OF_RANGE, f"group {group:06X}: only FFFFFF (all)")
    clear = server.actions.clear_diagnostics

    def work() -> bytes:
        clear()  # writes the DTC memory: may take longer than P2
        return b"\x54"

    return DeferredAnswer(0x14, work)
