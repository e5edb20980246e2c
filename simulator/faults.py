"""Faults as the simulator's command line and scenario files give them (``leak:0.10@20s``).

The fault families, :class:`~dbc.states.Fault` and the Table 1 states are the bus contract and
live in :mod:`dbc.states`, as do the faults outside Table 1 (:class:`~dbc.states.UntrainedFault`:
``egr-open:1.5``, ``tps:+2.0``, ``tps-gain:1.05``, ``speed-sensor:0.95``, ``air-filter:0.05``).
:func:`parse_fault` takes Table 1's families only (what the service's tools inject and expect a
DTC for); :func:`parse_any_fault` takes both, as the simulator's ``--fault`` does.
:func:`check_faults` holds the rules of several faults at once (docs/engine-model.md).
"""

from __future__ import annotations

import math
from collections.abc import Iterable

from dbc.states import AnyFault, Fault, FaultFamily, UntrainedFamily, UntrainedFault, state_by_slug

__all__ = ["parse_fault", "parse_any_fault", "check_faults", "FAULT_SYNTAX"]

FAULT_SYNTAX = (
    "FAMILY:SIZE[@TIME[/RAMP]] with FAMILY leak (fraction), egr (fraction closed), "
    "temp-sensor / pressure-sensor (factor), or outside Table 1: egr-open (EGR flow factor "
    ">= 1), tps (offset in deg, e.g. +2.0), tps-gain (factor), speed-sensor (factor), "
    "air-filter (fractional pressure drop before the throttle); or a Table 1 preset such as "
    "leak-10@30s"
)


def _parse_time_s(text: str, what: str = "onset") -> float:
    text = text.strip().lower()
    text = text[:-1] if text.endswith("s") else text
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"bad fault {what} time {text!r}: expected seconds, e.g. 20s") from None
    if not (math.isfinite(value) and value >= 0):
        raise ValueError(f"bad fault {what} time {text!r}: must be >= 0")
    return value


def parse_fault(text: str) -> Fault:
    """Parse ``FAMILY:SIZE@TIME`` (``leak:0.10@20s``) or ``PRESET@TIME`` (``egr-50-closed@5``)
    of Table 1's families.

    ``@TIME`` is optional (onset at 0 s). ``@TIME/RAMP`` makes the fault grow from nothing at
    TIME to SIZE at TIME + RAMP (``leak:0.20@60s/600s``). Raises ``ValueError`` naming what
    is wrong; a fault outside Table 1 (``tps:+2``) is refused here (:func:`parse_any_fault`).
    """
    fault = parse_any_fault(text)
    if isinstance(fault, UntrainedFault):
        raise ValueError(
            f"fault {text!r}: {fault.family.value} is outside Table 1 (untrained); "
            "only leak, egr, temp-sensor, pressure-sensor or a Table 1 preset here"
        )
    return fault


def parse_any_fault(text: str) -> AnyFault:
    """:func:`parse_fault`, and the faults outside Table 1 (``egr-open:1.5@30s``,
    ``tps:+2.0``, ``tps-gain:1.05``, ``speed-sensor:0.95``, ``air-filter:0.05@10s/60s``).
    ``ValueError`` names the text and what is wrong with it."""
    spec, _, when = text.partition("@")
    when, slash, ramp_text = when.partition("/")
    try:
        onset = _parse_time_s(when) if when else 0.0
        ramp = _parse_time_s(ramp_text, "ramp") if slash else 0.0
        return _parse_spec(spec, onset, ramp)
    except ValueError as error:
        raise ValueError(f"{error} (in fault {text!r})") from None


def _parse_spec(spec: str, onset: float, ramp: float) -> AnyFault:
    if ":" in spec:
        family_text, _, size_text = spec.partition(":")
        name = family_text.strip().lower()
        try:
            magnitude = float(size_text)
        except ValueError:
            raise ValueError(f"bad fault size {size_text!r}: expected a number") from None
        if name in set(UntrainedFamily):
            return UntrainedFault(UntrainedFamily(name), magnitude, onset, ramp)
        try:
            family = FaultFamily(name)
        except ValueError:
            known = ", ".join(
                [f.value for f in FaultFamily if f is not FaultFamily.NONE]
                + [f.value for f in UntrainedFamily]
            )
            raise ValueError(f"unknown fault family {family_text!r}; known: {known}") from None
        if family is FaultFamily.NONE:
            raise ValueError("fault family 'none' takes no size; use the preset 'no-fault'")
        return Fault(family, magnitude, onset, ramp)
    return state_by_slug(spec).fault(onset, ramp)


def check_faults(faults: Iterable[AnyFault]) -> None:
    """The rules of several faults on one engine (docs/engine-model.md): faults of different
    families compose; a later fault of a family replaces an earlier one (its size changes),
    so two of one family at the same onset are ambiguous, and the EGR valve cannot be stuck
    closed (``egr``) and stuck open (``egr-open``) in one run. ``ValueError`` says which."""
    seen: dict[tuple[str, float], AnyFault] = {}
    valve: dict[str, AnyFault] = {}
    for fault in faults:
        if fault.family is FaultFamily.NONE:
            continue
        key = (fault.family.value, fault.onset_s)
        if key in seen:
            raise ValueError(
                f"two {fault.family.value} faults at {fault.onset_s:g} s "
                f"({seen[key].magnitude:g} and {fault.magnitude:g}): give one per family and "
                "onset (a later onset replaces an earlier fault of the family)"
            )
        seen[key] = fault
        if fault.family in (FaultFamily.EGR, UntrainedFamily.EGR_OPEN):
            valve[fault.family.value] = fault
    if len(valve) > 1:
        raise ValueError(
            "egr (stuck closed) and egr-open (stuck open) are the same valve: "
            "give one of them in a run"
        )
