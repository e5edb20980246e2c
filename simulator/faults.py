"""Faults as the simulator's command line and scenario files give them (``leak:0.10@20s``).

The fault families, :class:`~dbc.states.Fault` and the Table 1 states are the bus contract and
live in :mod:`dbc.states`.
"""

from __future__ import annotations

import math

from dbc.states import Fault, FaultFamily, state_by_slug

__all__ = ["parse_fault"]


def _parse_time_s(text: str) -> float:
    text = text.strip().lower()
    text = text[:-1] if text.endswith("s") else text
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"bad fault onset time {text!r}: expected seconds, e.g. 20s") from None
    if not (math.isfinite(value) and value >= 0):
        raise ValueError(f"bad fault onset time {text!r}: must be >= 0")
    return value


def parse_fault(text: str) -> Fault:
    """Parse ``FAMILY:SIZE@TIME`` (``leak:0.10@20s``) or ``PRESET@TIME`` (``egr-50-closed@5``).

    ``@TIME`` is optional (onset at 0 s). Raises ``ValueError`` naming what is wrong.
    """
    spec, _, when = text.partition("@")
    onset = _parse_time_s(when) if when else 0.0
    if ":" in spec:
        family_text, _, size_text = spec.partition(":")
        try:
            family = FaultFamily(family_text.strip().lower())
        except ValueError:
            known = ", ".join(f.value for f in FaultFamily if f is not FaultFamily.NONE)
            raise ValueError(f"unknown fault family {family_text!r}; known: {known}") from None
        if family is FaultFamily.NONE:
            raise ValueError("fault family 'none' takes no size; use the preset 'no-fault'")
        try:
            magnitude = float(size_text)
        except ValueError:
            raise ValueError(f"bad fault size {size_text!r}: expected a number") from None
        return Fault(family, magnitude, onset)
    return state_by_slug(spec).fault(onset)
