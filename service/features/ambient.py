"""Barometric pressure learnt from the manifold pressure, for a vehicle without a baro sensor.

The residual front end needs the ambient pressure p_a (eq. 1's throttle flow and eq. 3's
pumping loss, ``service.features.nominal_engine``). Many engines have no barometric sensor:
their ECU learns baro from the MAP sensor where the manifold pressure *is* ambient, or close
to it, and tracks it while driving. :class:`BaroLearner` does that, as a pure class (one call
per sample, no clock, thread or bus). Its two enable conditions:

1. **Engine stopped** (key on before cranking, a stall, a start-stop phase): speed below
   ``stopped_below_krpm`` (50 rpm; cranking turns at 150-300 rpm) for ``engine_off_settle_s``
   (2 s: the closed throttle's leakage fills the manifold from idle vacuum to ambient within
   about a second), then the mean of the MAP samples that follow. It is a direct reading of
   p_a (MAP sensor tolerance, about 1.5 kPa), so it is taken at once, not rate-bounded.
2. **Near wide-open throttle at low speed**: the nominal engine's steady pressure ratio
   r = p_ss(alpha, n; p_a, T_a) / p_a at the sample's throttle and speed is at least
   ``wot_min_ratio`` (0.97) *and insensitive*: r moves by at most ``wot_max_sensitivity``
   (0.005) for an inflow ``wot_flow_deficit`` (20 %) short of nominal. A 20 % leak, a closed
   EGR valve (1/6 of the inflow) or a few degrees of throttle error are air-path faults the
   service diagnoses; where the ratio is this insensitive they move the inferred baro
   MAP / r by at most 0.5 %, so the faults the monitors look for cannot be learnt into baro.
   (A 20 % inflow deficit is the balance at speed n / 0.8: the same map gives both.) At
   the nominal engine that holds up to 1.0 krpm at 50 deg, 1.6 at 60, 2.3 at 70, 3.1 at 80
   and 4.0 krpm at 90 deg; at part throttle r depends on the very faults being diagnosed.
   The throttle and speed must also be steady (steps below 2 deg and 0.1 krpm from the
   previous sample: p_ss is an equilibrium; the first sample after a gap has nothing to be
   steady with), and ``wot_min_samples`` (2, one second at 0.5 s) such samples in a row are
   averaged before anything is learnt.

The first value learnt in a drive cycle is taken as it is (a start at a new altitude must
not wait minutes). After that, WOT estimates are **tracked with a bounded rate**:
``max_rate_bar_s`` (4e-4 bar/s, 0.024 bar a minute) times the time since the last update. A
mountain road climbs 1,500 m in 20-30 min, about 0.15 bar in 20 min (1.3e-4 bar/s), and the
steepest climb the issue names, 1.013 -> 0.75 bar in 20 min, is 2.2e-4 bar/s: the bound
leaves a factor 1.8 over it, while a MAP sensor fault (a step) is absorbed at most at that
rate, and not at all while ``hold`` is set (an air-path fault pending: see the wiring note
in docs/diagnosis.md).

:class:`BaroStatus` says what the value is worth: ``default`` (nothing learnt, the nominal
engine's p_a), ``stored`` (the value kept from the last drive cycle), ``engine_off`` or
``wide_open_throttle`` (learnt in this cycle), and when it was last updated. ``ready`` is
True once it is learnt in this cycle: the monitors defer (not ready) until then, because a
car started at a new altitude (or one that was carried there) has a stored value that is
wrong. A vehicle whose log starts with the engine already running and never sees WOT at low
speed stays not ready: that is honest, the service cannot tell 2,000 m from a MAP fault.

What the learner cannot do, and no baro-less ECU can: a MAP sensor gain fault already
present at key-on is learnt into baro at the engine-off reading. A 0.9 x sensor then leaves
r_p and r_m at 0.5-2 % and r_n at +6 % (20-40 deg, against r_p = -10 % and r_m = 12-19 %
on the true baro): only the speed residual (eq. 3, whose indicated power does not scale with
a wrong baro) still shows it, and the classifier, trained on the true-baro signatures, will
not call it P0106. A comparison of the key-on reading with the stored value of the last
cycle (more than weather moves a parked car) is the mitigation production ECUs use. With a
baro sensor the front end uses the sensor and this class only serves its plausibility check
(``reference_bar``).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

from service.features.ambient_checks import AmbientCheck
from service.features.nominal_engine import NominalEngine

__all__ = [
    "AmbientInputs",
    "BaroLearner",
    "BaroLearnerConfig",
    "BaroSource",
    "BaroStatus",
    "select_ambient",
]


class BaroSource(enum.Enum):
    """Where the learnt barometric pressure comes from."""

    DEFAULT = "default"
    STORED = "stored"
    ENGINE_OFF = "engine_off"
    WIDE_OPEN_THROTTLE = "wide_open_throttle"


@dataclass(frozen=True)
class BaroLearnerConfig:
    """Enable conditions and tracking of :class:`BaroLearner` (the module docstring gives
    the reasons for each value)."""

    range_bar: tuple[float, float] = (0.50, 1.10)
    stopped_below_krpm: float = 0.05
    engine_off_settle_s: float = 2.0
    engine_off_min_samples: int = 2
    running_above_krpm: float = 0.5
    wot_min_ratio: float = 0.97
    wot_max_sensitivity: float = 0.005
    wot_flow_deficit: float = 0.20
    wot_max_throttle_step_deg: float = 2.0
    wot_max_speed_step_krpm: float = 0.1
    wot_min_samples: int = 2
    average_samples: int = 10
    max_rate_bar_s: float = 4e-4
    max_gap_s: float = 5.0

    def __post_init__(self) -> None:
        low, high = self.range_bar
        if not 0.0 < low < high:
            raise ValueError(f"range_bar={self.range_bar} must be increasing and > 0")
        if not 0.0 < self.wot_flow_deficit < 1.0:
            raise ValueError("wot_flow_deficit must be in (0, 1)")
        if self.engine_off_min_samples < 1 or self.wot_min_samples < 1:
            raise ValueError("the minimum sample counts must be >= 1")
        if not self.max_rate_bar_s > 0.0:
            raise ValueError("max_rate_bar_s must be > 0")


@dataclass(frozen=True)
class BaroStatus:
    """The learnt barometric pressure and what it is worth."""

    pressure_bar: float
    source: BaroSource
    updated_s: float | None
    """Time (the samples' clock) of the last update; None if never updated this cycle."""
    learnt: bool
    """Learnt from this drive cycle's MAP readings (engine off or near WOT)."""
    fresh: bool = False
    """This sample updated the value: a MAP-based reference of baro at this instant."""

    @property
    def ready(self) -> bool:
        """The monitors may use the value: learnt in this drive cycle."""
        return self.learnt


@dataclass
class BaroLearner:
    """Barometric pressure from the MAP sensor, one sample at a time (module docstring).

    ``stored_bar`` is the value kept from the last drive cycle (:meth:`value_to_store` at
    key-off), if any: it is the starting value, not ready until confirmed.
    """

    engine: NominalEngine = field(default_factory=NominalEngine)
    config: BaroLearnerConfig = field(default_factory=BaroLearnerConfig)
    stored_bar: float | None = None
    _status: BaroStatus = field(init=False, repr=False)
    _last_time_s: float | None = field(init=False, default=None, repr=False)
    _last_throttle_deg: float = field(init=False, default=math.nan, repr=False)
    _last_speed_krpm: float = field(init=False, default=math.nan, repr=False)
    _stopped_since_s: float | None = field(init=False, default=None, repr=False)
    _off: _Mean = field(init=False, repr=False)
    _wot: _Mean = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._off = _Mean(self.config.average_samples)
        self._wot = _Mean(self.config.average_samples)
        low, high = self.config.range_bar
        if self.stored_bar is not None and low <= self.stored_bar <= high:
            self._status = BaroStatus(self.stored_bar, BaroSource.STORED, None, learnt=False)
        else:
            default = self.engine.ambient_pressure_bar
            self._status = BaroStatus(default, BaroSource.DEFAULT, None, learnt=False)

    @property
    def status(self) -> BaroStatus:
        return self._status

    def value_to_store(self) -> float | None:
        """What to keep for the next drive cycle at key-off: the value if learnt (this cycle
        or an earlier one), None if it never was."""
        if self._status.source is BaroSource.DEFAULT:
            return None
        return self._status.pressure_bar

    def wot_ratio(
        self,
        throttle_deg: float,
        engine_speed_krpm: float,
        ambient_temperature_k: float | None = None,
        ambient_pressure_bar: float | None = None,
    ) -> tuple[float, float]:
        """(r, sensitivity): the nominal engine's steady p/p_a (eq. 1 at equilibrium) at
        ``ambient_pressure_bar`` (default: the current value), and how much r drops for an
        inflow ``wot_flow_deficit`` short (the balance at n / (1 - d))."""
        p_a = self._status.pressure_bar if ambient_pressure_bar is None else ambient_pressure_bar
        deficit = self.config.wot_flow_deficit
        speeds = np.array([engine_speed_krpm, engine_speed_krpm / (1.0 - deficit)])
        p = self.engine.equilibrium_pressure_bar(
            throttle_deg,
            speeds,
            ambient_pressure_bar=p_a,
            ambient_temperature_k=ambient_temperature_k,
        )
        ratio, weak = (float(v) / p_a for v in p)
        return ratio, ratio - weak

    def update(
        self,
        time_s: float,
        map_bar: float,
        engine_speed_krpm: float,
        throttle_deg: float,
        ambient_temperature_k: float | None = None,
        *,
        hold: bool = False,
    ) -> BaroStatus:
        """One sample (period means of the frames): learn where an enable condition holds.

        ``hold``: do not learn from MAP near WOT (an air-path or MAP fault is pending or
        confirmed, or the MAP signal is implausible); the engine-off reading is held too.
        """
        cfg = self.config
        last = self._last_time_s
        gap = last is None or not 0.0 < time_s - last <= cfg.max_gap_s
        if gap:
            self._stopped_since_s = None
            self._reset_means()
        self._status = _unfresh(self._status)
        valid = math.isfinite(map_bar) and math.isfinite(engine_speed_krpm)
        if not valid or hold:
            self._reset_means()
        elif engine_speed_krpm < cfg.stopped_below_krpm:
            self._engine_off(time_s, map_bar)
        else:
            self._stopped_since_s = None
            self._off.reset()
            steady = (
                not gap
                and abs(throttle_deg - self._last_throttle_deg) <= cfg.wot_max_throttle_step_deg
                and abs(engine_speed_krpm - self._last_speed_krpm) <= cfg.wot_max_speed_step_krpm
            )
            if steady and engine_speed_krpm >= cfg.running_above_krpm:
                self._wide_open(
                    time_s, map_bar, throttle_deg, engine_speed_krpm, ambient_temperature_k
                )
            else:
                self._wot.reset()
        self._last_time_s = time_s
        self._last_throttle_deg = throttle_deg
        self._last_speed_krpm = engine_speed_krpm
        return self._status

    def _reset_means(self) -> None:
        self._off.reset()
        self._wot.reset()

    def _engine_off(self, time_s: float, map_bar: float) -> None:
        cfg = self.config
        self._wot.reset()
        if self._stopped_since_s is None:
            self._stopped_since_s = time_s
        settling = time_s - self._stopped_since_s < cfg.engine_off_settle_s
        if settling or not _in(map_bar, cfg.range_bar):
            return
        mean = self._off.add(map_bar)
        if self._off.count >= cfg.engine_off_min_samples:
            self._status = BaroStatus(mean, BaroSource.ENGINE_OFF, time_s, learnt=True, fresh=True)

    def _wide_open(
        self,
        time_s: float,
        map_bar: float,
        throttle_deg: float,
        speed_krpm: float,
        ambient_temperature_k: float | None,
    ) -> None:
        cfg = self.config
        ratio, sensitivity = self.wot_ratio(throttle_deg, speed_krpm, ambient_temperature_k)
        if ratio < cfg.wot_min_ratio or sensitivity > cfg.wot_max_sensitivity:
            self._wot.reset()
            return
        estimate = map_bar / ratio
        for _ in range(2):  # r depends a little on p_a itself (y_i / p_a): a fixed point
            estimate = (
                map_bar
                / self.wot_ratio(throttle_deg, speed_krpm, ambient_temperature_k, estimate)[0]
            )
        if not _in(estimate, cfg.range_bar):
            return
        target = self._wot.add(estimate)
        if self._wot.count < cfg.wot_min_samples:
            return
        status = self._status
        value = target
        if status.learnt and status.updated_s is not None:
            allowed = cfg.max_rate_bar_s * max(time_s - status.updated_s, 0.0)
            value = status.pressure_bar + min(max(target - status.pressure_bar, -allowed), allowed)
        source = BaroSource.WIDE_OPEN_THROTTLE
        self._status = BaroStatus(value, source, time_s, learnt=True, fresh=True)


class _Mean:
    """The mean of the samples so far, then (after ``cap`` of them) an exponential mean over
    about ``cap`` samples, so that a long enable phase still follows a climb."""

    def __init__(self, cap: int) -> None:
        self.cap = cap
        self.count = 0
        self.value = 0.0

    def reset(self) -> None:
        self.count = 0
        self.value = 0.0

    def add(self, x: float) -> float:
        self.count = min(self.count + 1, self.cap)
        self.value += (x - self.value) / self.count
        return self.value


def _in(value: float, bounds: tuple[float, float]) -> bool:
    return bounds[0] <= value <= bounds[1]


def _unfresh(status: BaroStatus) -> BaroStatus:
    if not status.fresh:
        return status
    return BaroStatus(status.pressure_bar, status.source, status.updated_s, status.learnt)


@dataclass(frozen=True)
class AmbientInputs:
    """What the residual front end takes as p_a and T_a for one sample, and whether the
    air-path monitors may run on it (``ready``; ``reason`` says why not)."""

    pressure_bar: float
    temperature_k: float
    ready: bool
    reason: str = ""


def select_ambient(
    engine: NominalEngine,
    *,
    baro_bar: float | None = None,
    baro_check: AmbientCheck | None = None,
    learnt: BaroStatus | None = None,
    temperature_k: float | None = None,
    temperature_check: AmbientCheck | None = None,
) -> AmbientInputs:
    """p_a and T_a for the front end, from what the vehicle has.

    Pressure: the baro sensor (``baro_bar``) where its plausibility ``baro_check`` lets it be
    used; else the learnt value (``learnt``) once it is ready (also the fallback for an
    implausible sensor); else not ready. Temperature:
    the ambient sensor (``temperature_k``) where ``temperature_check`` lets it be used; a
    vehicle without one runs at the nominal engine's T_a as before (10 K is 2.5 % of T_mix,
    half a residual scale: the trims take what a climate leaves); an implausible sensor makes
    the monitors not ready (no fallback: the manifold air is not ambient). A signal given
    without its check counts as plausible.
    """
    reasons: list[str] = []
    pressure = engine.ambient_pressure_bar
    if baro_bar is not None and (baro_check is None or baro_check.usable):
        pressure = baro_bar
    elif learnt is not None and learnt.ready:
        pressure = learnt.pressure_bar
    else:
        if learnt is not None:
            pressure = learnt.pressure_bar
        reasons.append("baro sensor implausible" if baro_bar is not None else "baro not learnt")
    temperature = engine.ambient_temperature_k
    if temperature_k is not None:
        if temperature_check is None or temperature_check.usable:
            temperature = temperature_k
        else:
            reasons.append("ambient temperature sensor implausible")
    return AmbientInputs(pressure, temperature, ready=not reasons, reason="; ".join(reasons))
