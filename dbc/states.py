"""The paper's faults and its 17 fault and no-fault states (Table 1): part of the bus contract.

The fault frame's ``FaultType`` and the ``ClassifierState`` signal of dbc/engine.dbc carry
these families and state indices (their VAL_ tables), so the simulator, the service and the
scan tool share them from here; parsing a fault from the command line stays in
:mod:`simulator.faults`.

A fault is a continuous magnitude of one of four families, so that any size can be simulated;
the 17 states of Table 1 are named presets of it. Magnitudes, by family (Sec. 2.2):

- ``leak``: intake air leak as a fraction of the air intake (eq. 4), 0.05 ... 0.20;
- ``egr``: EGR valve stuck, as the fraction *closed* of the nominal EGR flow, 0.25 ... 1.0
  (1.0 = fully closed, no EGR flow);
- ``temp-sensor`` / ``pressure-sensor``: multiplying factor on the measurement only,
  1.2 / 1.1 / 0.9 / 0.8.

Table 1 of the paper names the pressure-sensor rows "10 % over, 20 % over, 20 % under, 10 %
under" while listing their multiplying factors as 1.2, 1.1, 0.9, 0.8, as for the temperature
rows. The factors are what the simulation uses, so this table keeps the paper's row order and
factors and names each row by its factor (docs/engine-model.md records the discrepancy).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

__all__ = [
    "FaultFamily",
    "Fault",
    "EngineState",
    "STATES",
    "NO_FAULT",
    "state_by_slug",
]


class FaultFamily(enum.StrEnum):
    """The fault families of Sec. 2.2, with the names the command line uses."""

    NONE = "none"
    LEAK = "leak"
    EGR = "egr"
    TEMP_SENSOR = "temp-sensor"
    PRESSURE_SENSOR = "pressure-sensor"

    @property
    def is_sensor(self) -> bool:
        return self in (FaultFamily.TEMP_SENSOR, FaultFamily.PRESSURE_SENSOR)

    @property
    def healthy_magnitude(self) -> float:
        """The magnitude that means 'no fault' for this family."""
        return 1.0 if self.is_sensor else 0.0

    @property
    def valid_range(self) -> tuple[float, float]:
        """Physically meaningful magnitudes (inclusive)."""
        if self is FaultFamily.LEAK:
            return (0.0, 0.9)
        if self is FaultFamily.EGR:
            return (0.0, 1.0)
        if self.is_sensor:
            return (0.1, 3.0)
        return (0.0, 0.0)


@dataclass(frozen=True)
class Fault:
    """One fault of a family with a continuous magnitude, active from ``onset_s`` on."""

    family: FaultFamily
    magnitude: float
    onset_s: float = 0.0

    def __post_init__(self) -> None:
        lo, hi = self.family.valid_range
        if self.family is FaultFamily.NONE:
            return
        if not (math.isfinite(self.magnitude) and lo <= self.magnitude <= hi):
            raise ValueError(
                f"{self.family.value} fault magnitude {self.magnitude!r} outside [{lo}, {hi}]"
            )
        if not (math.isfinite(self.onset_s) and self.onset_s >= 0.0):
            raise ValueError(f"fault onset {self.onset_s!r} s must be a finite time >= 0")

    @property
    def size_percent(self) -> float:
        """The size as one signed percentage, as the fault frame and mode 06 carry it.

        Leak: percent of the air intake; EGR: percent closed; sensors: percent over (+) or
        under (-) reading, i.e. ``(factor - 1) * 100``.
        """
        if self.family.is_sensor:
            return (self.magnitude - 1.0) * 100.0
        return self.magnitude * 100.0

    def active(self, t_s: float) -> bool:
        return self.family is not FaultFamily.NONE and t_s >= self.onset_s


@dataclass(frozen=True)
class EngineState:
    """One row of Table 1: the classifier's class ``index`` (0 = no fault)."""

    index: int
    slug: str
    name: str
    family: FaultFamily
    magnitude: float

    def fault(self, onset_s: float = 0.0) -> Fault:
        return Fault(self.family, self.magnitude, onset_s)

    @property
    def size_percent(self) -> float:
        return self.fault().size_percent if self.family is not FaultFamily.NONE else 0.0


def _table1() -> tuple[EngineState, ...]:
    rows: list[tuple[str, str, FaultFamily, float]] = [
        ("no-fault", "No fault", FaultFamily.NONE, 0.0)
    ]
    for pct in (5, 10, 15, 20):
        rows.append((f"leak-{pct}", f"Leakage {pct}%", FaultFamily.LEAK, pct / 100))
    for pct in (25, 50, 75, 100):
        rows.append((f"egr-{pct}-closed", f"EGR stuck {pct}% closed", FaultFamily.EGR, pct / 100))
    for family, word in (
        (FaultFamily.TEMP_SENSOR, "Temp."),
        (FaultFamily.PRESSURE_SENSOR, "Pressure"),
    ):
        short = "temp" if family is FaultFamily.TEMP_SENSOR else "pressure"
        for factor in (1.2, 1.1, 0.9, 0.8):
            pct = round(abs(factor - 1.0) * 100)
            way = "over" if factor > 1 else "under"
            rows.append(
                (f"{short}-{way}-{pct}", f"{word} sensor {pct}% {way} reading", family, factor)
            )
    return tuple(EngineState(i, *row) for i, row in enumerate(rows))


STATES: tuple[EngineState, ...] = _table1()
"""The 17 states of Table 1, in the paper's order; ``STATES[k].index == k``."""

NO_FAULT: EngineState = STATES[0]


def state_by_slug(slug: str) -> EngineState:
    """Look a Table 1 state up by its slug (``leak-10``) or its name (``Leakage 10%``)."""
    key = slug.strip().lower()
    for state in STATES:
        if key in (state.slug, state.name.lower()):
            return state
    names = ", ".join(s.slug for s in STATES)
    raise ValueError(f"unknown engine state {slug!r}; known: {names}")
