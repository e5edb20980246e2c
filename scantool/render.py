"""Plain-text lines for the reports of :mod:`scantool.scan` (the CLI prints them)."""

from __future__ import annotations

from collections.abc import Callable

from scantool.decoders import MonitorStatus, PidValue
from scantool.monitors import TestResult
from scantool.scan import EcuReport, ScanResult

__all__ = [
    "ecu_heading",
    "status_line",
    "readiness_lines",
    "value_line",
    "test_line",
    "refusal_lines",
    "report_lines",
]


def ecu_heading(report: EcuReport) -> str:
    label = f"ECU 0x{report.ecu_id:03X} (requests on 0x{report.request_id:03X})"
    return f"{label}  {report.name}" if report.name else label


def status_line(status: MonitorStatus) -> str:
    return (
        f"MIL {'ON' if status.mil_on else 'off'}, {status.dtc_count} confirmed DTC(s), "
        f"{status.ignition} ignition"
    )


def readiness_lines(status: MonitorStatus) -> list[str]:
    lines = []
    for name, monitor in status.monitors.items():
        if monitor["supported"]:
            lines.append(f"{name:<22} {'complete' if monitor['complete'] else 'NOT complete'}")
    return lines


def value_line(value: PidValue, width: int = 24) -> str:
    return f"{value.pid:02X} {value.name:<{width}} {value.text}"


def _number(x: float) -> str:
    return f"{x:.4f}".rstrip("0").rstrip(".")


def test_line(test: TestResult) -> str:
    verdict = "pass" if test.passed else "FAIL"
    unit = f" {test.unit}" if test.unit else ""
    return (
        f"{test.monitor} (MID {test.mid:02X}) TID {test.tid:02X}: "
        f"{_number(test.value)}{unit}, limits {_number(test.minimum)} .. "
        f"{_number(test.maximum)}{unit}  {verdict}"
    )


def refusal_lines(report: EcuReport) -> list[str]:
    return [f"refused: {r}" for r in report.refusals] + [f"error: {e}" for e in report.errors]


def report_lines(result: ScanResult, body: Callable[[EcuReport], list[str]]) -> list[str]:
    """The bus, then for each ECU its heading, ``body`` (indented) and its refusals."""
    lines = [f"bus: {result.bus}"]
    for ecu_id in sorted(result.ecus):
        report = result.ecus[ecu_id]
        lines.append(ecu_heading(report))
        lines.extend(f"  {line}" for line in body(report) + refusal_lines(report))
    return lines
