"""The profiles of simulator.modes evaluated for many engines at one time, as arrays.

:class:`ProfileArray` holds one profile per engine and returns all their values at a time
``t`` with a few numpy operations per profile kind (no Python call per engine), with the same
arithmetic as each profile's ``__call__`` so that a batch and a single engine agree.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from simulator.modes import AnyProfile, Constant, Ramp, RandomSteps, RoundTrip, Sawtooth, Sine, Step

__all__ = ["ProfileArray"]


def _column(profiles: Sequence[AnyProfile], name: str) -> np.ndarray:
    return np.array([float(getattr(p, name)) for p in profiles])


def rows(index: Sequence[int]) -> slice | np.ndarray:
    """``index`` as a slice when it is a run of consecutive rows (a view, no gather)."""
    if len(index) and list(index) == list(range(index[0], index[0] + len(index))):
        return slice(index[0], index[0] + len(index))
    return np.array(index, dtype=np.intp)


def _clipped(x: np.ndarray) -> np.ndarray:
    """x within [0, 1]: the arithmetic of simulator.modes' ramps, element by element."""
    return np.minimum(np.maximum(x, 0.0), 1.0)


class ProfileArray:
    """Values of N profiles (one per engine) at a common time."""

    def __init__(self, profiles: Sequence[AnyProfile]) -> None:
        self.size = len(profiles)
        self._base = np.zeros(self.size)
        by_kind: dict[type, list[int]] = {}
        for k, profile in enumerate(profiles):
            by_kind.setdefault(type(profile), []).append(k)
        self._constant = set(by_kind) <= {Constant}
        for k in by_kind.get(Constant, []):
            self._base[k] = profiles[k](0.0)
        self._steps = self._group(profiles, by_kind.get(Step), ("initial", "final", "at_s"))
        self._step_times = np.unique(self._steps[1][2]) if self._steps is not None else np.zeros(0)
        self._steps_passed = -1
        self._sines = self._group(profiles, by_kind.get(Sine), ("low", "high", "period_s"))
        if self._sines is not None:
            # Sine.__call__'s mid and half amplitude, computed once (the same arithmetic)
            index, (low, high, period) = self._sines
            self._sines = index, [0.5 * (low + high), 0.5 * (high - low), period]
        self._saws = self._group(profiles, by_kind.get(Sawtooth), ("low", "high", "period_s"))
        self._ramps = self._group(
            profiles, by_kind.get(Ramp), ("start", "end", "at_s", "duration_s")
        )
        self._trips = self._group(
            profiles, by_kind.get(RoundTrip), ("start", "end", "at_s", "ramp_s", "hold_s")
        )
        self._random_index = rows(by_kind.get(RandomSteps, []))
        self._random = [p for p in profiles if isinstance(p, RandomSteps)]
        self._random_hold = np.array([p.hold_s for p in self._random])
        self._random_interval = np.full(len(self._random), -1, dtype=np.int64)
        self._random_value = np.zeros(len(self._random))

    @staticmethod
    def _group(
        profiles: Sequence[AnyProfile], index: list[int] | None, names: tuple[str, ...]
    ) -> tuple[slice | np.ndarray, list[np.ndarray]] | None:
        if not index:
            return None
        members = [profiles[k] for k in index]
        return rows(index), [_column(members, n) for n in names]

    @property
    def constant(self) -> bool:
        """True when every profile is a constant (the values never change)."""
        return self._constant

    def start_values(self) -> np.ndarray:
        """Each profile's ``start_value``."""
        values = self.at(0.0).copy()
        if self._steps is not None:
            index, (initial, _final, _at) = self._steps
            values[index] = initial
        return values

    def at(self, t_s: float) -> np.ndarray:
        """The N values at ``t_s`` (an array owned by this object: copy it to keep it)."""
        if self._constant:
            return self._base
        values = self._base
        if self._steps is not None:
            index, (initial, final, at) = self._steps
            # the steps' values change only when t passes one of their times
            passed = int(np.searchsorted(self._step_times, t_s, side="right"))
            if passed != self._steps_passed:
                values[index] = np.where(t_s >= at, final, initial)
                self._steps_passed = passed
        if self._sines is not None:
            index, (mid, amplitude, period) = self._sines
            values[index] = mid + amplitude * np.sin(2.0 * math.pi * t_s / period)
        if self._saws is not None:
            index, (low, high, period) = self._saws
            values[index] = low + (high - low) * ((t_s / period) % 1.0)
        if self._ramps is not None:
            index, (start, end, at, duration) = self._ramps
            values[index] = start + (end - start) * _clipped((t_s - at) / duration)
        if self._trips is not None:
            index, (start, end, at, ramp, hold) = self._trips
            out = _clipped((t_s - at) / ramp)
            back = _clipped((t_s - at - ramp - hold) / ramp)
            values[index] = start + (end - start) * (out - back)
        if self._random:
            self._update_random(t_s)
            values[self._random_index] = self._random_value
        return values

    def _update_random(self, t_s: float) -> None:
        intervals = np.maximum(np.floor_divide(t_s, self._random_hold), 0).astype(np.int64)
        for j in np.nonzero(intervals != self._random_interval)[0]:
            profile = self._random[j]
            # The same pure function of t as RandomSteps.__call__, evaluated once per interval.
            self._random_value[j] = profile(t_s)
            self._random_interval[j] = intervals[j]
