"""What a scan tool asks, in which order, and how it files the answers by ECU.

Each function takes a started :class:`~scantool.client.ObdClient` and returns plain data
(:class:`EcuReport` per ECU); the CLI modules only format it. Functional requests find every
ECU that answers; follow-up requests that only one ECU can answer (further support bitmaps,
freeze frames, monitor results) go to that ECU physically.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from scantool.client import EcuAnswer, ObdClient
from scantool.decoders import (
    BITMAP_PIDS,
    MODE_NAMES,
    DecodeError,
    MonitorStatus,
    PidValue,
    decode_current_data,
    decode_dtc_list,
    decode_freeze_frame,
    decode_vehicle_info,
    supported_from_bitmap,
)
from scantool.monitors import TestResult, decode_test_results

__all__ = [
    "EcuReport",
    "ScanResult",
    "read_info",
    "read_supported_pids",
    "read_live",
    "read_dtcs",
    "read_freeze_frames",
    "read_monitor_results",
    "clear_dtcs",
    "DTC_MODES",
    "MONITORS_FOR_DTC",
]

DTC_MODES = {"confirmed": 0x03, "pending": 0x07, "permanent": 0x0A}

# Monitors whose result measures the fault behind a DTC, where J1979 names one. For other
# codes the monitor is manufacturer-defined, and the tests outside their limits are shown.
MONITORS_FOR_DTC: dict[str, tuple[int, ...]] = {
    "P0400": (0x31,),
    "P0401": (0x31,),
    "P0402": (0x31,),
    "P0171": (0x81,),
    "P0172": (0x81,),
    "P0174": (0x82,),
    "P0175": (0x82,),
    "P0420": (0x21,),
    "P0430": (0x22,),
}

MAX_FREEZE_FRAMES = 16


@dataclass
class EcuReport:
    """Everything learnt from one ECU (response ID ``ecu_id``) in one command."""

    ecu_id: int
    name: str | None = None
    vin: str | None = None
    obd_standard: str | None = None
    status: MonitorStatus | None = None
    supported_pids: list[int] = field(default_factory=list)
    values: list[PidValue] = field(default_factory=list)
    dtcs: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    freeze_frames: dict[int, list[PidValue]] = field(default_factory=dict)
    tests: list[TestResult] = field(default_factory=list)
    cleared: bool = False
    refusals: list[str] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)

    @property
    def request_id(self) -> int:
        return self.ecu_id - 8

    def freeze_frame_of(self, code: str) -> tuple[int, list[PidValue]] | None:
        for frame, values in self.freeze_frames.items():
            if any(v.pid == 0x02 and v.value == code for v in values):
                return frame, values
        return None

    def related_tests(self, code: str) -> list[TestResult]:
        """Mode 06 results that size the fault behind ``code``: those of its standard
        monitor where J1979 names one, else every test outside its limits."""
        mids = MONITORS_FOR_DTC.get(code)
        if mids is not None and any(t.mid in mids for t in self.tests):
            return [t for t in self.tests if t.mid in mids]
        return [t for t in self.tests if not t.passed]

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"ecu_id": f"0x{self.ecu_id:03X}"}
        if self.name is not None:
            out["name"] = self.name
        if self.vin is not None:
            out["vin"] = self.vin
        if self.obd_standard is not None:
            out["obd_standard"] = self.obd_standard
        if self.status is not None:
            out["status"] = self.status.as_dict()
        if self.supported_pids:
            out["supported_pids"] = [f"{p:02X}" for p in self.supported_pids]
        if self.values:
            out["values"] = [v.as_dict() for v in self.values]
        if self.dtcs:
            out["dtcs"] = {
                kind: [self._dtc_dict(d) for d in entries] for kind, entries in self.dtcs.items()
            }
        if self.freeze_frames:
            out["freeze_frames"] = {
                str(frame): [v.as_dict() for v in values]
                for frame, values in self.freeze_frames.items()
            }
        if self.tests:
            out["tests"] = [t.as_dict() for t in self.tests]
        if self.cleared:
            out["cleared"] = True
        if self.refusals:
            out["negative_responses"] = self.refusals
        if self.errors:
            out["errors"] = self.errors
        return out

    def _dtc_dict(self, dtc: dict[str, Any]) -> dict[str, Any]:
        out = dict(dtc)
        tests = self.related_tests(dtc["code"])
        if tests:
            out["tests"] = [t.as_dict() for t in tests]
        frame = self.freeze_frame_of(dtc["code"])
        if frame is not None:
            out["freeze_frame"] = frame[0]
        return out


@dataclass
class ScanResult:
    """The reports of one command, by ECU, and whether anything answered."""

    bus: str
    ecus: dict[int, EcuReport] = field(default_factory=dict)

    def ecu(self, ecu_id: int) -> EcuReport:
        if ecu_id not in self.ecus:
            self.ecus[ecu_id] = EcuReport(ecu_id)
        return self.ecus[ecu_id]

    @property
    def answered(self) -> bool:
        return bool(self.ecus)

    @property
    def all_refused(self) -> bool:
        """Every ECU that answered refused every request (and gave nothing else)."""
        return self.answered and all(
            r.refusals and not r.errors and not _has_data(r) for r in self.ecus.values()
        )

    def as_dict(self) -> dict[str, Any]:
        return {"bus": self.bus, "ecus": [self.ecus[k].as_dict() for k in sorted(self.ecus)]}


def _has_data(report: EcuReport) -> bool:
    return bool(
        report.name
        or report.vin
        or report.status
        or report.supported_pids
        or report.values
        or report.dtcs
        or report.freeze_frames
        or report.tests
        or report.cleared
    )


def _positive(result: ScanResult, answers: Iterable[EcuAnswer], request: bytes) -> list[EcuAnswer]:
    """Answers that are positive; refusals are filed on their ECU by meaning."""
    positive = []
    for answer in answers:
        report = result.ecu(answer.ecu_id)
        nrc = answer.negative
        if nrc is not None:
            mode = MODE_NAMES.get(request[0], f"service 0x{request[0]:02X}")
            report.refusals.append(f"{mode} ({request.hex(' ').upper()}): {nrc}")
        elif answer.payload[:1] != bytes([request[0] + 0x40]):
            report.errors.append(
                f"unexpected answer {answer.payload.hex(' ').upper()} to {request.hex(' ').upper()}"
            )
        else:
            positive.append(answer)
    return positive


def _ask(
    client: ObdClient, result: ScanResult, request: bytes, ecu: int | None = None
) -> list[EcuAnswer]:
    return _positive(result, client.request(request, ecu), request)


def _decode_error(result: ScanResult, answer: EcuAnswer, exc: Exception) -> None:
    result.ecu(answer.ecu_id).errors.append(str(exc))


def read_supported_pids(client: ObdClient, result: ScanResult, ecu: int | None = None) -> None:
    """Mode 01 support bitmaps: 0x00 functionally (or to ``ecu``), then 0x20, 0x40, ... to
    each ECU whose previous bitmap says the next is supported."""
    for answer in _ask(client, result, b"\x01\x00", ecu):
        report = result.ecu(answer.ecu_id)
        base = 0x00
        payload = answer.payload
        while True:
            try:
                pids = decode_current_data(payload)[0].value
            except (DecodeError, IndexError) as exc:
                report.errors.append(f"support bitmap 0x{base:02X}: {exc}")
                break
            report.supported_pids.extend(p for p in pids if p not in BITMAP_PIDS)
            nxt = base + 0x20
            if nxt not in pids or nxt not in BITMAP_PIDS:
                break
            follow = _ask(client, result, bytes([0x01, nxt]), answer.ecu_id)
            if not follow:
                break
            base, payload = nxt, follow[0].payload


def read_info(client: ObdClient) -> ScanResult:
    """Which ECUs answer, their supported PIDs, monitor status, VIN, ECU name, OBD standard."""
    result = ScanResult(client.bus_name)
    read_supported_pids(client, result)
    for answer in _ask(client, result, b"\x01\x01"):
        try:
            result.ecu(answer.ecu_id).status = decode_current_data(answer.payload)[0].value
        except DecodeError as exc:
            _decode_error(result, answer, exc)
    for info_type in (0x02, 0x0A):
        for answer in _ask(client, result, bytes([0x09, info_type])):
            try:
                info = decode_vehicle_info(answer.payload)
            except DecodeError as exc:
                _decode_error(result, answer, exc)
                continue
            report = result.ecu(answer.ecu_id)
            if info_type == 0x02:
                report.vin = str(info.value)
            else:
                report.name = str(info.value)
    for report in list(result.ecus.values()):
        if 0x1C in report.supported_pids:
            for answer in _ask(client, result, b"\x01\x1c", report.ecu_id):
                try:
                    report.obd_standard = str(decode_current_data(answer.payload)[0].value)
                except DecodeError as exc:
                    _decode_error(result, answer, exc)
    return result


def read_live(client: ObdClient, targets: dict[int, list[int]]) -> ScanResult:
    """One sample of each PID of ``targets`` (ECU -> PIDs), by physical requests."""
    result = ScanResult(client.bus_name)
    for ecu_id, pids in targets.items():
        for pid in pids:
            for answer in _ask(client, result, bytes([0x01, pid]), ecu_id):
                try:
                    result.ecu(ecu_id).values.extend(decode_current_data(answer.payload))
                except DecodeError as exc:
                    _decode_error(result, answer, exc)
    return result


def read_freeze_frames(client: ObdClient, result: ScanResult, ecu_id: int) -> None:
    """Mode 02: frame 0, 1, ... while the ECU says which DTC stored it; each frame's PIDs
    from its own support bitmap (``02 00 FRAME``)."""
    report = result.ecu(ecu_id)
    for frame in range(MAX_FREEZE_FRAMES):
        request = bytes([0x02, 0x02, frame])
        if frame == 0:
            stored = _ask(client, result, request, ecu_id)
        else:
            # Most ECUs keep frame 0 only and refuse the others: the end of the list.
            stored = [a for a in client.request(request, ecu_id) if a.negative is None]
            stored = _positive(result, stored, request)
        if not stored:
            break
        try:
            values = [v.value for v in decode_freeze_frame(stored[0].payload)]
        except DecodeError as exc:
            _decode_error(result, stored[0], exc)
            break
        if not values or values[0].value is None:
            break  # 00 00: no frame stored under this number
        bitmap = _ask(client, result, bytes([0x02, 0x00, frame]), ecu_id)
        pids: list[int] = []
        if bitmap:
            try:
                pids = decode_freeze_frame(bitmap[0].payload)[0].value.value
            except (DecodeError, IndexError) as exc:
                _decode_error(result, bitmap[0], exc)
        for pid in pids:
            if pid in BITMAP_PIDS or pid == 0x02:
                continue
            for answer in _ask(client, result, bytes([0x02, pid, frame]), ecu_id):
                try:
                    values.extend(v.value for v in decode_freeze_frame(answer.payload))
                except DecodeError as exc:
                    _decode_error(result, answer, exc)
        report.freeze_frames[frame] = values


def read_monitor_results(client: ObdClient, result: ScanResult, ecu: int | None = None) -> None:
    """Mode 06: the supported-MID bitmaps (0x00, 0x20, ...), then every supported monitor's
    test results, from each ECU (or from ``ecu``)."""
    for answer in _ask(client, result, b"\x06\x00", ecu):
        ecu_id = answer.ecu_id
        report = result.ecu(ecu_id)
        base, payload = 0x00, answer.payload
        mids: list[int] = []
        while True:
            if len(payload) < 6 or payload[1] != base:
                report.errors.append(f"supported monitors 0x{base:02X}: {payload.hex(' ')}")
                break
            found = supported_from_bitmap(base, payload[2:6])
            mids.extend(m for m in found if m % 0x20)
            nxt = base + 0x20
            if nxt not in found or nxt > 0xE0:
                break
            follow = _ask(client, result, bytes([0x06, nxt]), ecu_id)
            if not follow:
                break
            base, payload = nxt, follow[0].payload
        for mid in mids:
            for test_answer in _ask(client, result, bytes([0x06, mid]), ecu_id):
                try:
                    report.tests.extend(decode_test_results(test_answer.payload[1:]))
                except ValueError as exc:
                    report.errors.append(f"monitor 0x{mid:02X}: {exc}")


def read_dtcs(client: ObdClient, *, details: bool = True) -> ScanResult:
    """Confirmed, pending and permanent DTCs of every ECU, its MIL, and for an ECU with DTCs
    the freeze frames and mode 06 results that size its faults."""
    result = ScanResult(client.bus_name)
    for answer in _ask(client, result, b"\x01\x01"):
        try:
            result.ecu(answer.ecu_id).status = decode_current_data(answer.payload)[0].value
        except DecodeError as exc:
            _decode_error(result, answer, exc)
    for kind, mode in DTC_MODES.items():
        for answer in _ask(client, result, bytes([mode])):
            try:
                result.ecu(answer.ecu_id).dtcs[kind] = decode_dtc_list(answer.payload)
            except DecodeError as exc:
                _decode_error(result, answer, exc)
    if details:
        for report in list(result.ecus.values()):
            if any(report.dtcs.values()):
                read_freeze_frames(client, result, report.ecu_id)
                read_monitor_results(client, result, report.ecu_id)
    return result


def clear_dtcs(client: ObdClient, ecu: int | None = None) -> ScanResult:
    """Mode 04 (functional unless ``ecu``): clear DTCs, freeze frames and test results."""
    result = ScanResult(client.bus_name)
    for answer in _ask(client, result, b"\x04", ecu):
        result.ecu(answer.ecu_id).cleared = True
    return result
