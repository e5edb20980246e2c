"""Assemble the classifier's samples from decoded sensor frames (pure: no bus, no clock).

The sensor frames of ``engine.dbc`` arrive every 10 ms (``EngineSpeedThrottle``) and 20 ms
(``IntakeManifold``); the classifier works on one sample per period, 0.5 s as in Sec. 2 and
Sec. 6 of the paper. :class:`SampleAssembler` cuts the stream of checked frames into periods
of the *frames' own time stamps* (simulated time on a ``virtual`` bus that preserves the
broadcaster's stamps, reception time on a real interface), so a simulated hour can be
diagnosed in seconds and the result does not depend on how busy the host is.

**Mean within the period, not the latest value**: the mean of a signal's valid values in the
period is the simplest anti-alias filter and cuts the 2 % frame noise (Sec. 5.1) by the square
root of the frame count, which lowers the false-alarm rate of the residual test (eq. 10-11); a
lost frame only shrinks the count. It lags by half a period, small against the engine's
settling time (Sec. 6). ``SampleMode.LATEST`` (the value at the period's end, as the paper's
data sets are sampled) is kept for comparison (docs/service.md, measured).

**Staleness**: a signal whose last valid frame is older than ``stale_timeout_s`` at the end of
a period makes it a :class:`StaleSignals` outcome, not a sample: held or partial data is never
classified. When every frame stops, the frame time stops too; :class:`WallClockWatchdog` is
the receiver's clock for that.

**Optional signals** (the ambient sensors: barometric pressure, ambient air temperature) are
averaged the same way but never make a period stale: a vehicle may not have them, and
production ECUs send them at 100-1000 ms. A period without one of their frames takes the
latest value while it is younger than ``optional_timeout_s``, else NaN (not available, which
the ambient checks diagnose).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "CLASSIFIER_SIGNALS",
    "SampleMode",
    "Sample",
    "StaleSignals",
    "Outcome",
    "SampleAssembler",
    "WallClockWatchdog",
]

CLASSIFIER_SIGNALS: tuple[tuple[str, float], ...] = (
    ("ThrottleAngle", 1.0),  # deg
    ("ManifoldPressure", 1.0),  # bar
    ("ManifoldTemperature", 1.0),  # K
    ("EngineSpeed", 1e-3),  # rpm on the bus -> krpm for the classifier
)
"""The DBC signals of the classifier's input ``x_raw`` in its order, with the factor from the
DBC unit to the classifier's unit: [throttle_deg, manifold_pressure_bar,
manifold_temperature_k, engine_speed_krpm] (Fig. 3 of the paper)."""


class SampleMode(enum.StrEnum):
    MEAN = "mean"
    LATEST = "latest"


@dataclass(frozen=True)
class Sample:
    """One classifier sample: the period ``[start_s, end_s)`` and the input vector."""

    start_s: float
    end_s: float
    x_raw: tuple[float, float, float, float]
    frame_counts: tuple[int, ...]
    """Valid values of each signal averaged into the sample (0 = held from before)."""
    optional: tuple[tuple[str, float], ...] = ()
    """(name, value) of each optional signal the sampler has; NaN when not available."""

    def optional_value(self, name: str) -> float | None:
        """An optional signal's value (NaN: not available now), None if it is not mapped."""
        for key, value in self.optional:
            if key == name:
                return value
        return None

    @property
    def ambient_pressure_bar(self) -> float | None:
        return self.optional_value("ambient_pressure_bar")

    @property
    def ambient_temperature_k(self) -> float | None:
        return self.optional_value("ambient_temperature_k")

    @property
    def throttle_deg(self) -> float:
        return self.x_raw[0]

    @property
    def manifold_pressure_bar(self) -> float:
        return self.x_raw[1]

    @property
    def manifold_temperature_k(self) -> float:
        return self.x_raw[2]

    @property
    def engine_speed_krpm(self) -> float:
        return self.x_raw[3]


@dataclass(frozen=True)
class StaleSignals:
    """A period that yields no sample because these signals had no valid frame in time."""

    start_s: float
    end_s: float
    signals: tuple[str, ...]


Outcome = Sample | StaleSignals
"""What the sampler makes of a sample period: a sample, or why there is none."""


@dataclass
class _Accumulator:
    total: float = 0.0
    count: int = 0
    latest: float = math.nan
    last_valid_s: float = -math.inf


@dataclass
class SampleAssembler:
    """Cut checked sensor values into classifier periods of their own time stamps.

    Call :meth:`add` with each valid frame's time stamp and decoded physical values; it
    returns the outcomes of the periods that the frame closes (usually none, one at each
    period boundary). Periods are aligned to multiples of ``period_s`` so that two services
    on the same bus sample alike. Frames whose stamp goes back by more than one period (a
    simulator restarted at t = 0, a clock step) restart the clock.
    """

    period_s: float = 0.5
    stale_timeout_s: float = 0.25
    mode: SampleMode = SampleMode.MEAN
    signals: Sequence[tuple[str, float]] = CLASSIFIER_SIGNALS
    optional_signals: Sequence[tuple[str, float]] = ()
    optional_timeout_s: float = 3.0
    _acc: dict[str, _Accumulator] = field(init=False, repr=False)
    _period_start_s: float | None = field(init=False, repr=False, default=None)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.period_s) and self.period_s > 0):
            raise ValueError(f"sample period {self.period_s!r} s must be > 0")
        if not (math.isfinite(self.stale_timeout_s) and self.stale_timeout_s > 0):
            raise ValueError(f"stale timeout {self.stale_timeout_s!r} s must be > 0")
        if not (math.isfinite(self.optional_timeout_s) and self.optional_timeout_s > 0):
            raise ValueError(f"optional timeout {self.optional_timeout_s!r} s must be > 0")
        self.mode = SampleMode(self.mode)
        self._acc = self._accumulators()

    def _accumulators(self) -> dict[str, _Accumulator]:
        return {name: _Accumulator() for name, _ in (*self.signals, *self.optional_signals)}

    @property
    def period_start_s(self) -> float | None:
        """Start of the period being filled (None before the first frame)."""
        return self._period_start_s

    def reset(self) -> None:
        """Forget everything: the next frame starts a new clock (and a startup grace)."""
        self._period_start_s = None
        self._acc = self._accumulators()

    def add(self, t_s: float, values: Mapping[str, float]) -> list[Sample | StaleSignals]:
        """Account one frame's values at stamp ``t_s``; outcomes of the periods it closes."""
        if not math.isfinite(t_s):
            return []
        outcomes = self._enter(t_s)
        for name, value in values.items():
            signal = self._acc.get(name)
            if signal is None or not math.isfinite(value):
                continue
            signal.total += value
            signal.count += 1
            signal.latest = value
            signal.last_valid_s = max(signal.last_valid_s, t_s)
        return outcomes

    def add_many(
        self, times_s: NDArray[np.float64], values: Mapping[str, NDArray[np.float64]]
    ) -> list[tuple[int, Sample | StaleSignals]]:
        """:meth:`add` of many frames at once, in order: ``times_s[i]`` and ``values[name][i]``
        are frame i's (NaN: the frame does not carry that signal). Returns each outcome with
        the index of the frame that closed it; the state afterwards is the one :meth:`add`
        leaves, so the two can be mixed. The same arithmetic in the same order (the sums are
        added one value at a time): the same outcomes bit for bit, in a Python step per
        period instead of per frame."""
        times = np.asarray(times_s, dtype=np.float64)
        columns = [
            (name, np.asarray(column, dtype=np.float64))
            for name, column in values.items()
            if name in self._acc
        ]
        finite_times = np.isfinite(times)
        outcomes: list[tuple[int, Sample | StaleSignals]] = []
        count = len(times)
        index = int(np.argmax(finite_times)) if count and finite_times.any() else count
        while index < count:
            outcomes.extend((index, o) for o in self._enter(float(times[index])))
            start = self._period_start_s
            assert start is not None
            following = _next_boundary(
                times, index + 1, start - self.period_s, start + self.period_s
            )
            self._accumulate(
                times[index:following], finite_times[index:following], columns, index, following
            )
            index = following
        return outcomes

    def _accumulate(
        self,
        times: NDArray[np.float64],
        finite_times: NDArray[np.bool_],
        columns: Sequence[tuple[str, NDArray[np.float64]]],
        first: int,
        end: int,
    ) -> None:
        """Frames ``first .. end - 1`` of a period into the accumulators, value by value
        (looked up now: a restarted clock has new ones)."""
        for name, column in columns:
            signal = self._acc[name]
            part = column[first:end]
            used = finite_times & np.isfinite(part)
            if not used.any():
                continue
            chosen = part[used].tolist()
            total = signal.total
            for value in chosen:
                total += value
            signal.total = total
            signal.count += len(chosen)
            signal.latest = chosen[-1]
            signal.last_valid_s = max(signal.last_valid_s, float(times[used].max()))

    def _enter(self, t_s: float) -> list[Sample | StaleSignals]:
        """A frame at the finite stamp ``t_s`` arrives: restart the clock if it went back,
        start it, close the periods the stamp ends (its values not yet accounted)."""
        outcomes: list[Sample | StaleSignals] = []
        start = self._period_start_s
        if start is not None and t_s < start - self.period_s:
            self.reset()
            start = None
        if start is None:
            start = math.floor(t_s / self.period_s) * self.period_s
            self._period_start_s = start
            # Startup grace: a signal not yet seen counts as fresh from the first frame on.
            for acc in self._acc.values():
                acc.last_valid_s = t_s
        if t_s >= start + self.period_s:
            outcomes.append(self._close(start, start + self.period_s))
            start += self.period_s
            gap_end = math.floor(t_s / self.period_s) * self.period_s
            if gap_end > start:
                # Whole periods without a frame: one outcome for all of them, so that a jump
                # of the stamps (to epoch time, say) cannot make this loop for ever.
                outcomes.append(self._close(start, gap_end))
                start = gap_end
        self._period_start_s = start
        return outcomes

    def _close(self, start_s: float, end_s: float) -> Sample | StaleSignals:
        stale = tuple(
            name
            for name, _ in self.signals
            if end_s - self._acc[name].last_valid_s > self.stale_timeout_s
            or math.isnan(self._acc[name].latest)
        )
        x: list[float] = []
        counts: list[int] = []
        for name, factor in self.signals:
            acc = self._acc[name]
            use_mean = self.mode is SampleMode.MEAN and acc.count > 0
            x.append((acc.total / acc.count if use_mean else acc.latest) * factor)
            counts.append(acc.count)
            acc.total, acc.count = 0.0, 0
        optional = tuple(
            (name, self._optional_value(self._acc[name], end_s) * factor)
            for name, factor in self.optional_signals
        )
        if stale:
            return StaleSignals(start_s, end_s, stale)
        return Sample(start_s, end_s, (x[0], x[1], x[2], x[3]), tuple(counts), optional)

    def _optional_value(self, acc: _Accumulator, end_s: float) -> float:
        """The period's mean (or latest), else the latest while young enough, else NaN."""
        count, total = acc.count, acc.total
        acc.total, acc.count = 0.0, 0
        if self.mode is SampleMode.MEAN and count > 0:
            return total / count
        if count > 0 or end_s - acc.last_valid_s <= self.optional_timeout_s:
            return acc.latest
        return math.nan


_SEARCH_WINDOW = 128
"""Frames looked at per step for the next period boundary (a period holds about 75)."""


def _next_boundary(times: NDArray[np.float64], first: int, low_s: float, high_s: float) -> int:
    """The first index from ``first`` whose stamp closes the period (>= ``high_s``) or
    restarts the clock (< ``low_s``); ``len(times)`` if none. NaN stamps are neither."""
    count = len(times)
    while first < count:
        window = times[first : first + _SEARCH_WINDOW]
        hits = np.flatnonzero((window >= high_s) | (window < low_s))
        if hits.size:
            return first + int(hits[0])
        first += _SEARCH_WINDOW
    return count


@dataclass
class WallClockWatchdog:
    """Lost communication on the receiver's own clock: no valid sensor frame for a while.

    :class:`SampleAssembler` sees a signal go stale only while other frames still arrive;
    when the sender falls silent altogether, only a local clock notices. ``feed`` on each
    valid frame, ``expired`` from a periodic timer (both with ``time.monotonic()``).
    """

    timeout_s: float = 1.0
    _last_s: float | None = field(init=False, default=None)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.timeout_s) and self.timeout_s > 0):
            raise ValueError(f"watchdog timeout {self.timeout_s!r} s must be > 0")

    def feed(self, now_s: float) -> None:
        self._last_s = now_s

    def expired(self, now_s: float) -> bool:
        """True when frames were seen once and none came for ``timeout_s``."""
        return self._last_s is not None and now_s - self._last_s > self.timeout_s
