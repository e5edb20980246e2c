"""The faults of simulator.faults for many engines at one time, as arrays.

:class:`FaultArray` holds one family's faults for N engines (onsets, sizes, ramps; several per
engine) and returns every engine's magnitude at a time with a few numpy operations, with the
same rules as :meth:`~simulator.simulation.FaultMagnitudes.at` so that a batch and a single
engine agree.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from dbc.states import AnyFault, FaultFamily, UntrainedFamily

__all__ = ["FaultArray"]


class FaultArray:
    """The faults of one family for N engines: (N, K) onsets, sizes and ramps, by onset."""

    def __init__(
        self, family: FaultFamily | UntrainedFamily, per_engine: Sequence[Sequence[AnyFault]]
    ) -> None:
        self.family = family
        self.healthy = family.healthy_magnitude
        count = max((len(f) for f in per_engine), default=0)
        n = len(per_engine)
        self.present = count > 0
        self.onset = np.full((n, max(count, 1)), np.inf)
        self.size = np.full((n, max(count, 1)), self.healthy)
        self.ramp = np.zeros((n, max(count, 1)))
        for j, faults in enumerate(per_engine):
            # Stable by onset: among equal onsets the later one in the list wins, as in
            # FaultMagnitudes.at.
            for i, fault in enumerate(sorted(faults, key=lambda f: f.onset_s)):
                self.onset[j, i] = fault.onset_s
                self.size[j, i] = fault.magnitude
                self.ramp[j, i] = fault.ramp_s
        self.ramp_end = self.onset + self.ramp
        self.ramp_safe = np.where(self.ramp > 0.0, self.ramp, 1.0)
        self._healthy_row = np.full(n, self.healthy)
        self._no_onset = np.full(n, -np.inf)
        self._row = np.arange(n)
        # Between two events (onsets, ramp ends) the magnitudes are constant unless a ramp
        # is under way: those intervals' results are computed once.
        finite = np.isfinite(self.onset)
        self._events = np.unique(np.concatenate([self.onset[finite], self.ramp_end[finite]]))
        starts = np.concatenate([[-np.inf], self._events])
        growing = finite & (self.ramp > 0.0)
        self._ramping = [
            bool(np.any(growing & (self.onset <= t0) & (self.ramp_end > t0))) for t0 in starts
        ]
        self._cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def at(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(magnitude, onset of the winning fault or -inf) of every engine at ``t_s``.

        The arrays returned are shared: do not write to them.
        """
        if not self.present:
            return self._healthy_row, self._no_onset
        interval = int(np.searchsorted(self._events, t_s, side="right"))
        if self._ramping[interval]:
            return self._compute(t_s)
        cached = self._cache.get(interval)
        if cached is None:
            cached = self._cache[interval] = self._compute(t_s)
        return cached

    def _compute(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        progress = np.maximum(t_s - self.onset, 0.0) / self.ramp_safe
        value = np.where(
            t_s >= self.ramp_end, self.size, self.healthy + (self.size - self.healthy) * progress
        )
        active = t_s >= self.onset
        if self.onset.shape[1] == 1:
            return (
                np.where(active[:, 0], value[:, 0], self.healthy),
                np.where(active[:, 0], self.onset[:, 0], -np.inf),
            )
        latest = active.sum(axis=1) - 1
        pick = np.maximum(latest, 0)
        return (
            np.where(latest >= 0, value[self._row, pick], self.healthy),
            np.where(latest >= 0, self.onset[self._row, pick], -np.inf),
        )
