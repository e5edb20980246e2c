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

Faults *outside* Table 1 (issue 21: untrained, never a classifier state) are
:class:`UntrainedFamily` / :class:`UntrainedFault`, a separate enumeration so that
:class:`FaultFamily` (the DBC's ``FaultType`` values, the DTC table, the 17 states) is unchanged:

- ``egr-open``: EGR valve stuck open, the EGR flow as a factor >= 1 of its nominal, 1.0 ... 3.0;
- ``tps`` / ``tps-gain``: throttle position sensor offset [deg] and gain on the reading only;
- ``speed-sensor``: engine speed sensor gain on the reading only;
- ``air-filter``: a clogged air filter, the fractional drop d of the throttle's upstream
  pressure (p_a (1 - d)), 0 ... 0.5.

:func:`AnyFault` names either kind. Truth codes of the untrained families
(:attr:`UntrainedFamily.truth_code`, 32-36) lie outside both the DBC's 4-bit ``FaultType``
(0-15) and the 17 state indices (0-16), so that no mapping of truth to Table 1 can take one for
a trained state.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

__all__ = [
    "FaultFamily",
    "Fault",
    "UntrainedFamily",
    "UntrainedFault",
    "AnyFault",
    "THROTTLE_TRAVEL_DEG",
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
    """One fault of a family with a continuous magnitude, active from ``onset_s`` on.

    ``ramp_s`` > 0 makes a fault that grows: it goes linearly from the healthy magnitude at
    ``onset_s`` to ``magnitude`` at ``onset_s + ramp_s`` and stays there (:meth:`magnitude_at`).
    """

    family: FaultFamily
    magnitude: float
    onset_s: float = 0.0
    ramp_s: float = 0.0

    def __post_init__(self) -> None:
        if self.family is FaultFamily.NONE:
            return
        _check(
            self.family.value, self.family.valid_range, self.magnitude, self.onset_s, self.ramp_s
        )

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

    def magnitude_at(self, t_s: float) -> float:
        """The magnitude at ``t_s`` once active: ``magnitude``, or on its ramp towards it."""
        return _ramped(
            self.family.healthy_magnitude, self.magnitude, self.onset_s, self.ramp_s, t_s
        )


def _check(
    name: str, valid: tuple[float, float], magnitude: float, onset_s: float, ramp_s: float
) -> None:
    lo, hi = valid
    if not (math.isfinite(magnitude) and lo <= magnitude <= hi):
        raise ValueError(f"{name} fault magnitude {magnitude!r} outside [{lo}, {hi}]")
    if not (math.isfinite(onset_s) and onset_s >= 0.0):
        raise ValueError(f"fault onset {onset_s!r} s must be a finite time >= 0")
    if not (math.isfinite(ramp_s) and ramp_s >= 0.0):
        raise ValueError(f"fault ramp {ramp_s!r} s must be a finite time >= 0")


def _ramped(healthy: float, magnitude: float, onset_s: float, ramp_s: float, t_s: float) -> float:
    """``magnitude``, or on the linear ramp from ``healthy`` at the onset towards it."""
    if ramp_s <= 0.0 or t_s >= onset_s + ramp_s:
        return magnitude
    progress = max(t_s - onset_s, 0.0) / ramp_s
    return healthy + (magnitude - healthy) * progress


THROTTLE_TRAVEL_DEG = 90.0
"""The throttle's travel, closed to wide open: a TPS offset's size in percent is of this."""


class UntrainedFamily(enum.StrEnum):
    """Faults outside Table 1 (issue 21), with the names the command line uses.

    The classifier was never trained on them; the simulator simulates them so that the
    service's unknown-input handling can be tested. They are not :class:`FaultFamily` members:
    the DBC's ``FaultType``, the DTC table and the 17 states stay as they are.
    """

    EGR_OPEN = "egr-open"
    TPS_OFFSET = "tps"
    TPS_GAIN = "tps-gain"
    SPEED_SENSOR = "speed-sensor"
    AIR_FILTER = "air-filter"

    @property
    def is_sensor(self) -> bool:
        """Acts on a measurement only (the engine's physics is untouched)."""
        return self.value in ("tps", "tps-gain", "speed-sensor")

    @property
    def is_gain(self) -> bool:
        """A multiplying factor (healthy 1.0); the others are 0.0 when healthy."""
        return self.value in ("egr-open", "tps-gain", "speed-sensor")

    @property
    def healthy_magnitude(self) -> float:
        return 1.0 if self.is_gain else 0.0

    @property
    def valid_range(self) -> tuple[float, float]:
        """Physically meaningful magnitudes (inclusive)."""
        return _UNTRAINED_RANGES[self]

    @property
    def truth_code(self) -> int:
        """Its code in ``FrameTraces.fault_family`` / ``BatchSimulation.fault_truth``: 32-36,
        outside the DBC's ``FaultType`` (0-15) and the state indices (0-16)."""
        return 32 + list(UntrainedFamily).index(self)


_UNTRAINED_RANGES: dict[UntrainedFamily, tuple[float, float]] = {
    UntrainedFamily.EGR_OPEN: (1.0, 3.0),
    UntrainedFamily.TPS_OFFSET: (-20.0, 20.0),
    UntrainedFamily.TPS_GAIN: (0.1, 3.0),
    UntrainedFamily.SPEED_SENSOR: (0.1, 3.0),
    UntrainedFamily.AIR_FILTER: (0.0, 0.5),
}


@dataclass(frozen=True)
class UntrainedFault:
    """A fault outside Table 1, like :class:`Fault`: a magnitude of its family from
    ``onset_s`` on, reached over ``ramp_s`` (from the healthy magnitude) when that is > 0.

    Magnitudes: ``egr-open`` the EGR flow's factor on its nominal (>= 1); ``tps`` the offset
    [deg] added to the throttle reading; ``tps-gain`` / ``speed-sensor`` the factor on the
    throttle / speed reading; ``air-filter`` the fractional drop d of the throttle's upstream
    pressure.
    """

    family: UntrainedFamily
    magnitude: float
    onset_s: float = 0.0
    ramp_s: float = 0.0

    def __post_init__(self) -> None:
        _check(
            self.family.value, self.family.valid_range, self.magnitude, self.onset_s, self.ramp_s
        )

    @property
    def size_percent(self) -> float:
        """The size as one signed percentage: factors ``(factor - 1) * 100``, the air filter
        ``d * 100``, the TPS offset in percent of the throttle's 90 deg travel."""
        if self.family.is_gain:
            return (self.magnitude - 1.0) * 100.0
        if self.family is UntrainedFamily.TPS_OFFSET:
            return self.magnitude / THROTTLE_TRAVEL_DEG * 100.0
        return self.magnitude * 100.0

    def active(self, t_s: float) -> bool:
        return t_s >= self.onset_s

    def magnitude_at(self, t_s: float) -> float:
        """The magnitude at ``t_s`` once active: ``magnitude``, or on its ramp towards it."""
        return _ramped(
            self.family.healthy_magnitude, self.magnitude, self.onset_s, self.ramp_s, t_s
        )


AnyFault = Fault | UntrainedFault
"""A fault of Table 1's families or one outside Table 1."""


@dataclass(frozen=True)
class EngineState:
    """One row of Table 1: the classifier's class ``index`` (0 = no fault)."""

    index: int
    slug: str
    name: str
    family: FaultFamily
    magnitude: float

    def fault(self, onset_s: float = 0.0, ramp_s: float = 0.0) -> Fault:
        return Fault(self.family, self.magnitude, onset_s, ramp_s)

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
