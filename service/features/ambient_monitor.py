"""Ambient pressure and temperature for each sample: the sensors' checks, the learnt baro and
the choice of what the residual front end uses (pure: one call per sample, no clock or file).

:class:`AmbientMonitor` wires the parts of ``ambient.py`` and ``ambient_checks.py`` the way
docs/diagnosis.md describes, for one vehicle:

1. the baro learner is fed the sample's MAP, speed, throttle and T_a, with ``hold`` while an
   air-path DTC is pending or confirmed (the caller says so: it owns the DTC memory), so that
   a fault is never learnt into baro;
2. the plausibility checks of the mapped ambient signals run (the learner's value as the
   baro check's MAP reference where it was updated by this sample; the cold-soak check of
   the ambient temperature at the first sample of a drive cycle, given the soak time);
3. :func:`~service.features.ambient.select_ambient` decides p_a and T_a and whether the
   air-path monitors may run (:class:`~service.features.ambient.AmbientInputs`);
4. the checks' verdicts become one result per DTC (:attr:`AmbientStep.results`), the
   monitors of the DTC memory.

The front end takes each sensor's mean over its last ``filter_samples`` usable readings (10,
5 s at the 0.5 s period), the checks the mean of the last ``check_samples`` readings (2, 1 s).
Baro and ambient temperature move slowly (a road climb 3.3e-4 bar/s: 0.0017 bar in 5 s; an
ambient temperature sensor is a thermal mass of 10-60 s), while a reading's noise moves
every residual at once: 1 % of p_a is about 1 % of r_p, enough to break the quasi-steady
enable condition. The checks' 1 s mean keeps a reading's noise from tripping the jump checks
(the simulator's 2 % per frame, 6 K at 298 K, made the 0.5 s means jump by more than 10 K in
about 1 % of the samples) at the cost of the smallest jump caught: a step of the reading shows
half in the first sample, so the ambient temperature's jump check (10 K between samples)
catches steps from 20 K (a loose connector moves it by tens of K), the baro's (0.05 bar in
20 s) is unchanged. The means restart when a reading is missing (and, the front end's, when
the sensor is not usable).

With the engine stopped or cranking the service recorder runs no air-path monitor at all
(``service.engine_monitor.engine_running``), but still calls :meth:`AmbientMonitor.update`:
the engine-off reading is where the learner takes baro and the baro check its reference.

Where p_a comes from (:class:`BaroSourceSetting`, the ``baro_source`` setting):

- ``sensor``: the baro signal (it must be mapped); implausible, the learnt value once ready,
  else not ready;
- ``learnt``: the value learnt from MAP in this drive cycle; not ready until then (a stored
  value of the last cycle is the starting point, not trusted: the car may have been carried),
  nor once it has not been updated for ``learnt_max_age_s`` (150 s: a road climbs at most
  1.3e-4 bar/s, 0.02 bar, 2 % of p_a, in that time; at part throttle the learner has nothing
  to update from, and the trims would otherwise absorb the climb). The same holds for the
  learnt value a ``sensor`` falls back on;
- ``auto`` (the default): the baro signal where one is mapped (as ``sensor``); else the value
  learnt in this cycle once there is one, else the stored value of the last cycle, else the
  nominal engine's p_a, as before ambient was an input. Without a learning condition in a
  drive (no engine-off phase, no wide-open throttle at low speed) that is the sea-level
  front end, with its documented risk at altitude (docs/diagnosis.md); it keeps every
  existing log and figure as it was.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass, field, replace

from dbc.j2012 import Dtc
from service.features.ambient import (
    AmbientInputs,
    BaroLearner,
    BaroLearnerConfig,
    BaroSource,
    BaroStatus,
    select_ambient,
)
from service.features.ambient_checks import (
    AmbientCheck,
    AmbientTemperaturePlausibility,
    BaroPlausibility,
    CheckStatus,
)
from service.features.nominal_engine import NominalEngine

__all__ = ["AmbientMonitor", "AmbientStep", "BaroSourceSetting", "check_results"]


class BaroSourceSetting(enum.StrEnum):
    """Where the front end's ambient pressure comes from (module docstring)."""

    AUTO = "auto"
    SENSOR = "sensor"
    LEARNT = "learnt"


@dataclass(frozen=True)
class AmbientStep:
    """What one sample's ambient gives: the front end's inputs, the learnt baro, the checks
    and one (DTC, failing) per DTC whose check ran."""

    inputs: AmbientInputs
    baro: BaroStatus
    baro_check: AmbientCheck | None
    temperature_check: AmbientCheck | None
    results: tuple[tuple[Dtc, bool], ...]
    baro_reading_bar: float | None = None
    """The baro sensor's reading (None: no sensor mapped; NaN: not available)."""
    temperature_reading_k: float | None = None
    """The ambient temperature sensor's reading (None: none mapped; NaN: not available)."""

    @property
    def barometric_pressure_bar(self) -> float:
        """The baro this vehicle reports (PID 0x33): the sensor's reading, else the value
        learnt from MAP (this cycle or the last); NaN when there is neither."""
        reading = self.baro_reading_bar
        if reading is not None and math.isfinite(reading):
            return reading
        return self.baro.pressure_bar if self.baro.source is not BaroSource.DEFAULT else math.nan

    @property
    def ambient_temperature_k(self) -> float:
        """The ambient temperature this vehicle reports (PID 0x46); NaN: not available."""
        reading = self.temperature_reading_k
        return reading if reading is not None and math.isfinite(reading) else math.nan


def check_results(check: AmbientCheck | None) -> tuple[tuple[Dtc, bool], ...]:
    """One (DTC, failing) per DTC of ``check`` that ran: failing if a check of that DTC
    failed, passing if one passed and none failed. A signal with no value (its circuit
    check failed) runs no other check."""
    if check is None:
        return ()
    circuit_failed = any(v.check == "circuit" and v.failed for v in check.verdicts)
    outcome: dict[Dtc, bool] = {}
    for verdict in check.verdicts:
        if verdict.status is CheckStatus.NOT_RUN:
            continue
        if circuit_failed and verdict.check != "circuit":
            continue
        outcome[verdict.dtc] = outcome.get(verdict.dtc, False) or verdict.failed
    return tuple(outcome.items())


@dataclass
class AmbientMonitor:
    """One vehicle's ambient, sample by sample (module docstring).

    ``has_baro_sensor`` / ``has_temperature_sensor``: the signals are mapped; a mapped signal
    counts from its first reading on (before it, the vehicle has no such sensor; after it, a
    missing reading is the circuit DTC), but for ``baro_source = "sensor"``, which expects it
    from the start. ``stored_bar``:
    the baro kept at the last key-off; ``engine_off_s``: how long the engine was off before
    this drive cycle (None: unknown), for the ambient temperature's cold-soak check.
    """

    engine: NominalEngine = field(default_factory=NominalEngine)
    baro_source: BaroSourceSetting = BaroSourceSetting.AUTO
    has_baro_sensor: bool = False
    has_temperature_sensor: bool = False
    stored_bar: float | None = None
    engine_off_s: float | None = None
    learner_config: BaroLearnerConfig = field(default_factory=BaroLearnerConfig)
    filter_samples: int = 10
    check_samples: int = 2
    learnt_max_age_s: float | None = 150.0
    learner: BaroLearner = field(init=False)
    baro_plausibility: BaroPlausibility = field(init=False, default_factory=BaroPlausibility)
    temperature_plausibility: AmbientTemperaturePlausibility = field(
        init=False, default_factory=AmbientTemperaturePlausibility
    )
    _first_sample: bool = field(init=False, default=True, repr=False)
    _baro_seen: bool = field(init=False, default=False, repr=False)
    _temperature_seen: bool = field(init=False, default=False, repr=False)
    _baro_readings: deque[float] = field(init=False, repr=False)
    _temperature_readings: deque[float] = field(init=False, repr=False)
    _baro_checked: deque[float] = field(init=False, repr=False)
    _temperature_checked: deque[float] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if self.filter_samples < 1 or self.check_samples < 1:
            raise ValueError("filter_samples and check_samples must be >= 1")
        self._baro_readings = deque(maxlen=self.filter_samples)
        self._temperature_readings = deque(maxlen=self.filter_samples)
        self._baro_checked = deque(maxlen=self.check_samples)
        self._temperature_checked = deque(maxlen=self.check_samples)
        self.baro_source = BaroSourceSetting(self.baro_source)
        if self.baro_source is BaroSourceSetting.SENSOR and not self.has_baro_sensor:
            raise ValueError("baro_source 'sensor' needs a mapped ambient_pressure_bar signal")
        self.learner = BaroLearner(self.engine, self.learner_config, stored_bar=self.stored_bar)

    @property
    def uses_sensor(self) -> bool:
        """p_a comes from the baro signal (else from the learner or the fallback)."""
        return self._baro_present() and self.baro_source is not BaroSourceSetting.LEARNT

    def _aged(self, status: BaroStatus, time_s: float) -> bool:
        """The learnt baro has not been updated for ``learnt_max_age_s``."""
        age = self.learnt_max_age_s
        updated = status.updated_s
        return age is not None and updated is not None and time_s - updated > age

    def _baro_present(self) -> bool:
        # 'sensor' expects the signal from the start; otherwise a mapped signal counts once
        # it has been received (a log recorded before the Ambient frame existed has none).
        expected = self.baro_source is BaroSourceSetting.SENSOR
        return self.has_baro_sensor and (self._baro_seen or expected)

    def _reading(self, value: float | None, mapped: bool, present: bool) -> float | None:
        """The reading the checks and the front end get: None where the vehicle has no such
        sensor (not mapped, or mapped and never received), NaN where it has gone missing."""
        if not mapped or value is None:
            return None
        return value if present or math.isfinite(value) else None

    def value_to_store(self) -> float | None:
        """The baro to keep for the next drive cycle (None: nothing learnt)."""
        return self.learner.value_to_store()

    def update(
        self,
        time_s: float,
        x_raw: tuple[float, float, float, float],
        *,
        ambient_pressure_bar: float | None = None,
        ambient_temperature_k: float | None = None,
        hold: bool = False,
        baro_dtc_stored: bool = False,
        temperature_dtc_stored: bool = False,
    ) -> AmbientStep:
        """One sample ``[alpha_deg, p_bar, T_k, n_krpm]`` with the ambient signals' values
        (None: not mapped; NaN: mapped but not available now). ``hold``: an air-path DTC is
        pending or confirmed, do not learn baro from MAP. ``baro_dtc_stored`` /
        ``temperature_dtc_stored``: one of the signal's own DTCs is pending or confirmed; the
        signal is then not used (a wrong but steady reading after a jump passes the checks
        again: only the DTC memory remembers it), as a production ECU substitutes a sensor
        with a DTC."""
        throttle_deg, map_bar, manifold_k, speed_krpm = x_raw
        baro = self._reading(ambient_pressure_bar, self.has_baro_sensor, self._baro_present())
        temperature = self._reading(
            ambient_temperature_k, self.has_temperature_sensor, self._temperature_seen
        )
        self._baro_seen |= baro is not None and math.isfinite(baro)
        self._temperature_seen |= temperature is not None and math.isfinite(temperature)
        temperature_check = None
        if temperature is not None:
            first = self._first_sample
            temperature_check = self.temperature_plausibility.update(
                time_s,
                _mean_of_last(self._temperature_checked, temperature),
                manifold_temperature_k=manifold_k if first else None,
                engine_off_s=self.engine_off_s if first else None,
            )
        self._first_sample = False
        if temperature_check is not None and temperature_dtc_stored:
            temperature_check = replace(temperature_check, usable=False)
        usable_temperature = _filtered(self._temperature_readings, temperature, temperature_check)
        status = self.learner.update(
            time_s, map_bar, speed_krpm, throttle_deg, usable_temperature, hold=hold
        )
        baro_check = None
        if baro is not None:
            reference = status.pressure_bar if status.fresh else None
            checked = _mean_of_last(self._baro_checked, baro)
            baro_check = self.baro_plausibility.update(time_s, checked, reference)
            if baro_dtc_stored:
                baro_check = replace(baro_check, usable=False)
        learnt = status
        auto = self.baro_source is BaroSourceSetting.AUTO
        if auto and not self.uses_sensor and not status.ready:
            # The documented fallback: the stored value, else the nominal engine's p_a.
            learnt = BaroStatus(status.pressure_bar, status.source, status.updated_s, True)
        elif not auto and status.ready and self._aged(status, time_s):
            learnt = replace(status, learnt=False)  # not confirmed lately: wait
        filtered_baro = _filtered(self._baro_readings, baro, baro_check)
        sensor_baro = baro if filtered_baro is None else filtered_baro  # unusable: raw
        inputs = select_ambient(
            self.engine,
            baro_bar=sensor_baro if self.uses_sensor else None,
            baro_check=baro_check,
            learnt=learnt,
            temperature_k=temperature if usable_temperature is None else usable_temperature,
            temperature_check=temperature_check,
        )
        results = check_results(baro_check) + check_results(temperature_check)
        return AmbientStep(
            inputs, status, baro_check, temperature_check, results, baro, temperature
        )


def _filtered(
    readings: deque[float], value: float | None, check: AmbientCheck | None
) -> float | None:
    """The mean of the last usable readings with ``value`` (None: not usable now; the mean
    restarts)."""
    if value is None or check is None or not check.usable or not math.isfinite(value):
        readings.clear()
        return None
    readings.append(value)
    return sum(readings) / len(readings)


def _mean_of_last(readings: deque[float], value: float) -> float:
    """The mean of the last readings with ``value``; a missing one (NaN) restarts it."""
    if not math.isfinite(value):
        readings.clear()
        return value
    readings.append(value)
    return sum(readings) / len(readings)
