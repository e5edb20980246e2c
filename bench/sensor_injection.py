"""Sensor faults injected into a recorded OBD-II PID log (pure text in, text out).

A sensor fault is faithful to inject into a recording: the engine ran as it ran, only the
reading is wrong. From ``onset_s`` (the log's own time column) on, the MAP reading is
multiplied by the factor, or the IAT reading in kelvin is; the result is written back in
the PIDs' own resolution (PID 0x0B whole kPa, PID 0x0F whole degC), as the ECU would report a
sensor that reads wrong. Every other cell, the header and each row's trailing comma are kept
as they are. A leak or an EGR fault changes the engine's behaviour and cannot be injected
into recorded data (the calibrated engine in simulation stands in for those, cal20's
bench/commissioning.py).

The fuel trims and the calculated load that the car's own ECU logged react to a real MAP
fault (its fuelling uses MAP) but not to one injected here; the service does not read them
(the ``pid_log`` columns map only the four classifier inputs), so they cannot flatter it.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["SensorFault", "inject"]

_ZERO_C_K = 273.15


@dataclass(frozen=True)
class SensorFault:
    """One injected fault: ``sensor`` "map" or "iat", the reading times ``factor``."""

    sensor: str
    factor: float

    def __post_init__(self) -> None:
        if self.sensor not in ("map", "iat"):
            raise ValueError(f"sensor {self.sensor!r}: 'map' or 'iat'")
        if not self.factor > 0:
            raise ValueError(f"factor {self.factor} must be > 0")

    @property
    def label(self) -> str:
        return f"{self.sensor.upper()} x{self.factor:g}"

    @property
    def size_percent(self) -> float:
        """The true size in the units the service reports (% over/under)."""
        return 100.0 * (self.factor - 1.0)

    def faulty(self, cell: str) -> str:
        """The faulty reading of one cell (a blank cell stays blank: no poll in that row)."""
        text = cell.strip()
        if not text or text.lower() == "nan":
            return cell
        value = float(text)
        if self.sensor == "map":
            return f" {round(value * self.factor):.6f}"
        return f" {round((value + _ZERO_C_K) * self.factor - _ZERO_C_K):.6f}"


def _column(header: list[str], name: str) -> int:
    for index, cell in enumerate(header):
        title = cell.strip()
        if title == name or title.removesuffix("()").strip() == name:
            return index
    raise ValueError(f"no column {name!r} in the header")


def inject(
    text: str,
    fault: SensorFault,
    onset_s: float,
    *,
    time_column: str,
    map_column: str,
    iat_column: str,
    end_s: float | None = None,
) -> str:
    """The log ``text`` with ``fault`` from ``onset_s`` on, cut after ``end_s`` (None: all)."""
    lines = text.splitlines()
    header = lines[0].split(",")
    time_index = _column(header, time_column)
    target = _column(header, map_column if fault.sensor == "map" else iat_column)
    out = [lines[0]]
    for line in lines[1:]:
        cells = line.split(",")
        if len(cells) <= max(time_index, target):
            out.append(line)
            continue
        t_s = float(cells[time_index])
        if end_s is not None and t_s > end_s:
            break
        if t_s >= onset_s:
            cells[target] = fault.faulty(cells[target])
        out.append(",".join(cells))
    return "\n".join(out) + "\n"
