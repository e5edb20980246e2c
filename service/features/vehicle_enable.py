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
idle           throttle within :data:`IDLE_THROTTLE_MARGIN_DEG` of closed,      leak, MAP, IAT
               speed <= :data:`IDLE_MAX_KRPM`, held still
part load      throttle open, held still over the window                       all four
deceleration   throttle closed (within :data:`CLOSED_THROTTLE_MARGIN_DEG`),    IAT
               speed above idle (a coasting car's fuel cut:
               MAP at its lowest, the throttle's leakage area dominates)
transient      over the last :data:`WINDOW_S` the throttle, MAP or speed        IAT
               moved more than the calibration's quasi-steady spreads (a gear
               shift or the clutch: the speed moves 30-40 % at constant
               throttle; a pedal move; a logger's polls of different points)
=============  ==============================================================  ==============

The IAT monitor runs in every state (service/diagnostics/vehicle_verdict.py): a car with no
ambient temperature signal and a heat-soaked IAT (hot restarts read 46-49 degC) has no model
of IAT to compare with, so what it checks is change, the reading against its own slow
reference (:class:`TemperatureReference`), which a gain fault of the reading steps away
from and a heat soak drifts from slowly. The EGR monitor does not run at idle: production
EGR valves are closed there (the flow monitored is zero), so no EGR result is meaningful.

The closed-throttle position is learnt in each cycle as production ECUs learn it, the lowest
throttle level held still at idle speed (the calibrated engine's until then). Shifting the
throttle signal by its drift from the calibrated closed position (a zero-point adaptation)
was tried on the Etios and left out: it removed one drive's idle offset and doubled
another's (docs/real-engine.md).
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
    "PRESSURE_SPREAD",
    "PRESSURE_SPREAD_FLOOR_BAR",
    "SPEED_SPREAD",
    "SPEED_SPREAD_FLOOR_KRPM",
    "THROTTLE_SPREAD_DEG",
    "WINDOW_S",
    "IDLE_THROTTLE_MARGIN_DEG",
    "TEMPERATURE_FILTER_S",
    "TEMPERATURE_REFERENCE_S",
    "TEMPERATURE_SETTLE_S",
    "OperatingState",
    "TemperatureReference",
    "VehicleEnableConditions",
    "closed_throttle_deg",
    "enabled_monitors",
]

CLOSED_THROTTLE_MARGIN_DEG = 1.0
"""A throttle within this of the closed position is closed: two to three counts of an 8-bit
throttle PID (0.35 deg each at 90 deg full travel), the wander of a closed plate's sensor."""

IDLE_THROTTLE_MARGIN_DEG = 4.0
"""At idle speed a throttle within this of the closed position is the idle speed control's:
an electronic throttle opens 2-4 deg for a cold start's fast idle (the Etios: 17.6-20 % of
the sensor's range against 15.7 % closed)."""

TEMPERATURE_FILTER_S = 5.0
"""The IAT change test's filter of the reading: about three polls of a logger's 1.8 s."""

TEMPERATURE_SETTLE_S = 60.0
"""Running time before the IAT change test runs: the reference first follows the intake's
warm-up after a start."""

TEMPERATURE_REFERENCE_S = 300.0
"""Time constant of the IAT change test's reference: a heat soak cools by about 10 K over
5-10 min of driving (2-3 K/min, a lag of at most about 4 % at 300 s), a gain fault of the
reading steps by 30 K at once."""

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

PRESSURE_SPREAD = 0.05
"""Largest MAP spread over the window, relative (at part load: the 2 % sensor noise of the
simulated engine spreads by about 4 sigma over a window's polls)."""

PRESSURE_SPREAD_FLOOR_BAR = 0.03
"""The MAP spread always allowed: three whole-kPa counts of PID 0x0B (the calibration's
criterion)."""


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


def closed_throttle_deg(engine: NominalEngine) -> float | None:
    """A calibrated engine's closed-throttle position: its first throttle breakpoint (the
    closed position its drives held); None without a table."""
    table = engine.throttle_table_deg
    return None if table is None else float(table[0])


def enabled_monitors(state: OperatingState) -> frozenset[FaultFamily]:
    """The fault families whose monitors run in ``state`` (the table above)."""
    return _RUNS[state]


@dataclass
class TemperatureReference:
    """The IAT change test's reading and reference (pure; one sample after the other).

    The reading is filtered (an exponentially weighted mean over :data:`TEMPERATURE_FILTER_S`:
    a few polls, against a sensor's noise); the reference follows it over
    :data:`TEMPERATURE_REFERENCE_S`, over :data:`TEMPERATURE_FILTER_S` during the first
    :data:`TEMPERATURE_SETTLE_S` (the intake warming after a start, when the test does not
    run), and is held while the test fails (a fault is not learnt into it).
    """

    period_s: float = 0.5
    reading_k: float | None = None
    reference_k: float | None = None
    samples: int = 0

    def deviation(self, temperature_k: float) -> float | None:
        """The filtered reading (with this sample) against the reference, T / T_ref - 1;
        None while the test does not run yet (settling)."""
        if self.reading_k is None or self.reference_k is None:
            return None
        if self.samples * self.period_s < TEMPERATURE_SETTLE_S:
            return None
        return self._filtered(temperature_k) / self.reference_k - 1.0

    def _filtered(self, temperature_k: float) -> float:
        if self.reading_k is None:
            return temperature_k
        weight = min(1.0, self.period_s / TEMPERATURE_FILTER_S)
        return self.reading_k + weight * (temperature_k - self.reading_k)

    def track(self, temperature_k: float, *, hold: bool) -> None:
        """Take this sample's reading (the reference not while ``hold``: the test fails)."""
        self.reading_k = self._filtered(temperature_k)
        self.samples += 1
        if self.reference_k is None:
            self.reference_k = self.reading_k
            return
        if hold:
            return
        settling = self.samples * self.period_s < TEMPERATURE_SETTLE_S
        span = TEMPERATURE_FILTER_S if settling else TEMPERATURE_REFERENCE_S
        weight = min(1.0, self.period_s / span)
        self.reference_k += weight * (self.reading_k - self.reference_k)


@dataclass
class VehicleEnableConditions:
    """The operating state of each sample, in order (one per engine; reset after a gap).

    ``period_s``: the sample period (the window holds :data:`WINDOW_S` of samples).
    """

    calibrated_closed_deg: float | None = None
    """The closed position of the nominal engine's throttle table (None: no table)."""
    period_s: float = 0.5
    closed_throttle_deg: float = field(init=False, default=math.inf)
    """The closed-throttle position learnt in this cycle: the lowest throttle level held
    still over a window (inf until one is; the calibrated one meanwhile)."""
    temperature: TemperatureReference = field(init=False, repr=False)
    """The IAT change test's reference (kept across gaps: the intake does not jump)."""
    _window: deque[tuple[float, float, float]] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not self.period_s > 0:
            raise ValueError(f"period_s={self.period_s} must be > 0")
        self._window = deque(maxlen=max(2, round(WINDOW_S / self.period_s) + 1))
        self.temperature = TemperatureReference(self.period_s)

    def reset(self) -> None:
        """After a gap or an engine stop: the window starts again."""
        self._window.clear()

    @property
    def closed_deg(self) -> float:
        """The closed position the states use: the learnt one, else the calibrated one (inf:
        neither, nothing counts as closed)."""
        if math.isfinite(self.closed_throttle_deg) or self.calibrated_closed_deg is None:
            return self.closed_throttle_deg
        return self.calibrated_closed_deg

    def state(
        self, throttle_deg: float, manifold_pressure_bar: float, engine_speed_krpm: float
    ) -> OperatingState:
        """The operating state of a running engine's sample (learns the closed position from
        the throttle as measured)."""
        self._window.append((throttle_deg, manifold_pressure_bar, engine_speed_krpm))
        still = self._held_still()
        if still and engine_speed_krpm <= IDLE_MAX_KRPM:
            held = sorted(t for t, _, _ in self._window)[len(self._window) // 2]
            self.closed_throttle_deg = min(self.closed_throttle_deg, held)
        closed = self.closed_deg
        opening = throttle_deg - closed if math.isfinite(closed) else math.inf
        if engine_speed_krpm > IDLE_MAX_KRPM and opening <= CLOSED_THROTTLE_MARGIN_DEG:
            return OperatingState.DECELERATION
        if not still:
            return OperatingState.TRANSIENT
        idle = engine_speed_krpm <= IDLE_MAX_KRPM and opening <= IDLE_THROTTLE_MARGIN_DEG
        return OperatingState.IDLE if idle else OperatingState.PART_LOAD

    def _held_still(self) -> bool:
        window = self._window
        if len(window) < window.maxlen:  # type: ignore[operator]
            return False
        throttle, pressure, speed = (tuple(column) for column in zip(*window, strict=True))
        spread = max(SPEED_SPREAD * speed[-1], SPEED_SPREAD_FLOOR_KRPM)
        return (
            max(throttle) - min(throttle) <= THROTTLE_SPREAD_DEG
            and max(pressure) - min(pressure)
            <= max(PRESSURE_SPREAD * pressure[-1], PRESSURE_SPREAD_FLOOR_BAR)
            and max(speed) - min(speed) <= spread
        )

    @staticmethod
    def disabled(state: OperatingState) -> frozenset[FaultFamily]:
        """The monitors that do not run in ``state``."""
        return _MONITORED - _RUNS[state]
