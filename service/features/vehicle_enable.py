"""Enable conditions of the air-path monitors on a vehicle (``engine_load = "vehicle"``).

On a vehicle the engine speed is set by the gear and the road, and the engine passes through
operating states the paper's test bench never has: idle, closed-throttle deceleration (fuel
cut), gear shifts and an open clutch. Production OBD monitors run only under enable
conditions that hold there; these are this ECU's, per monitor (docs/diagnosis.md, "Enable
conditions on a vehicle"), from the four measured signals over the
last few seconds. Pure: no clock, no bus.

=============  ==============================================================  ==============
state          when                                                            monitors run
=============  ==============================================================  ==============
idle           throttle closed, speed <= :data:`IDLE_MAX_KRPM`, held still      leak, MAP, IAT
part load      throttle open, held still over the window                       all four
deceleration   throttle closed, speed above idle (a coasting car's fuel cut:   none
               MAP at its lowest, the throttle's leakage area dominates)
transient      over the last :data:`WINDOW_S` the throttle, MAP or speed        none
               moved more than the calibration's quasi-steady spreads (a gear
               shift or the clutch: the speed moves 30-40 % at constant
               throttle; a pedal move; a logger's polls of different points)
=============  ==============================================================  ==============

The EGR monitor does not run at idle: production EGR valves are closed there (the flow
monitored is zero), so no EGR result is meaningful. The closed-throttle position is learnt
as production ECUs learn it, the lowest throttle signal of the running engine, starting at
the nominal engine's first throttle table breakpoint where it has one (a calibrated engine:
the closed position the calibration drives held).
"""

from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass, field

from dbc.states import FaultFamily
from service.features.nominal_engine import NominalEngine

__all__ = [
    "CLOSED_THROTTLE_MARGIN_DEG",
    "IDLE_MAX_KRPM",
    "PRESSURE_SPREAD_BAR",
    "SPEED_SPREAD",
    "SPEED_SPREAD_FLOOR_KRPM",
    "THROTTLE_SPREAD_DEG",
    "WINDOW_S",
    "OperatingState",
    "VehicleEnableConditions",
    "closed_throttle_deg",
    "enabled_monitors",
]

CLOSED_THROTTLE_MARGIN_DEG = 1.0
"""A throttle within this of the closed position is closed: two to three counts of an 8-bit
throttle PID (0.35 deg each at 90 deg full travel), the wander of a closed plate's sensor."""

IDLE_MAX_KRPM = 1.2
"""Highest speed of an idle: warm idles are 0.6-0.9 krpm, a cold start's fast idle up to
about 1.1 krpm; above it at closed throttle the car is coasting (fuel cut from about 1.2-1.5
krpm on production engines)."""

WINDOW_S = 6.0
"""The span over which the operating point must hold still: at least three polls of each PID
of a logger refreshing one every 1.8 s (the four inputs are polled at different instants, so
a shorter span mixes operating points), the span of the calibration's quasi-steady criterion
(service/calibration/samples.py, +-3 s), here trailing, since a monitor cannot look ahead."""

THROTTLE_SPREAD_DEG = 0.75
"""Largest throttle spread over the window: two counts of an 8-bit throttle percentage."""

SPEED_SPREAD = 0.06
"""Largest speed spread over the window, relative (a gear shift drops 30-40 %, the clutch
opened at speed more; driving in gear at constant throttle moves a few %)."""

SPEED_SPREAD_FLOOR_KRPM = 0.08
"""The speed spread always allowed: an idle wanders by tens of rpm."""

PRESSURE_SPREAD_BAR = 0.03
"""Largest MAP spread over the window: three whole-kPa counts of PID 0x0B."""


class OperatingState(enum.StrEnum):
    IDLE = "idle"
    PART_LOAD = "part-load"
    DECELERATION = "deceleration"
    TRANSIENT = "transient"


_RUNS: dict[OperatingState, frozenset[FaultFamily]] = {
    OperatingState.IDLE: frozenset(
        (FaultFamily.LEAK, FaultFamily.PRESSURE_SENSOR, FaultFamily.TEMP_SENSOR)
    ),
    OperatingState.PART_LOAD: frozenset(
        (FaultFamily.LEAK, FaultFamily.PRESSURE_SENSOR, FaultFamily.TEMP_SENSOR, FaultFamily.EGR)
    ),
    OperatingState.DECELERATION: frozenset(),
    OperatingState.TRANSIENT: frozenset(),
}

_MONITORED = _RUNS[OperatingState.PART_LOAD]


def closed_throttle_deg(engine: NominalEngine) -> float:
    """The closed-throttle position to start from: a calibrated engine's first throttle
    breakpoint (the closed position its drives held), else none known (inf: learnt)."""
    table = engine.throttle_table_deg
    return math.inf if table is None else float(table[0])


def enabled_monitors(state: OperatingState) -> frozenset[FaultFamily]:
    """The fault families whose monitors run in ``state`` (the table above)."""
    return _RUNS[state]


@dataclass
class VehicleEnableConditions:
    """The operating state of each sample, in order (one per engine; reset after a gap).

    ``period_s``: the sample period (the window holds :data:`WINDOW_S` of samples).
    """

    closed_throttle_deg: float = math.inf
    """The learnt closed-throttle position (inf until a running sample is seen)."""
    period_s: float = 0.5
    _window: deque[tuple[float, float, float]] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not self.period_s > 0:
            raise ValueError(f"period_s={self.period_s} must be > 0")
        self._window = deque(maxlen=max(2, round(WINDOW_S / self.period_s) + 1))

    def reset(self) -> None:
        """After a gap or an engine stop: the window starts again."""
        self._window.clear()

    def state(
        self, throttle_deg: float, manifold_pressure_bar: float, engine_speed_krpm: float
    ) -> OperatingState:
        """The operating state of a running engine's sample (learns the closed position)."""
        self.closed_throttle_deg = min(self.closed_throttle_deg, throttle_deg)
        self._window.append((throttle_deg, manifold_pressure_bar, engine_speed_krpm))
        closed = throttle_deg <= self.closed_throttle_deg + CLOSED_THROTTLE_MARGIN_DEG
        if closed and engine_speed_krpm > IDLE_MAX_KRPM:
            return OperatingState.DECELERATION
        if not self._held_still():
            return OperatingState.TRANSIENT
        return OperatingState.IDLE if closed else OperatingState.PART_LOAD

    def _held_still(self) -> bool:
        window = self._window
        if len(window) < window.maxlen:  # type: ignore[operator]
            return False
        throttle, pressure, speed = (tuple(column) for column in zip(*window, strict=True))
        spread = max(SPEED_SPREAD * speed[-1], SPEED_SPREAD_FLOOR_KRPM)
        return (
            max(throttle) - min(throttle) <= THROTTLE_SPREAD_DEG
            and max(pressure) - min(pressure) <= PRESSURE_SPREAD_BAR
            and max(speed) - min(speed) <= spread
        )

    @staticmethod
    def disabled(state: OperatingState) -> frozenset[FaultFamily]:
        """The monitors that do not run in ``state``."""
        return _MONITORED - _RUNS[state]
