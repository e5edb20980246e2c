"""One engine's diagnosis, sample by sample: front end, classifier, size, verdict (pure).

:class:`EngineDiagnosis` is what the service, the replay and the benchmarks run on every
sample (through service/recorder.py): no bus, no threads, no files.

- ``features = "raw"``: the paper's classifier on the four raw measurements (Fig. 3, Sec. 5.1
  normalisation), its size interpolated between the Table 1 sizes of the decided family.
- ``features = "residual"``: the residuals of ``service.features.residuals``, less the
  engine's learnt baseline trims, into the same classifier (Gaussian RBF, eq. 5-12); the size
  from the decided family's residual (:func:`residual_size_percent`), averaged over the last
  :data:`SIZE_WINDOW` samples that decided it (docs/diagnosis.md, departures).

The monitors do not run (the verdict is *unknown*) for an input unlike anything trained,
during the trims' learning phase (``DiagnosisStep.ready``), and, with residual features,
until the residuals have moved less than :data:`STEADY_LIMITS` for :data:`STEADY_SAMPLES`
samples (``DiagnosisStep.steady``): the quasi-steady enable condition, since a period mean
across a transient mixes operating points the quasi-static nominal engine cannot follow
(docs/diagnosis.md, enable condition).
After the learning phase a trim held at its bound fails the adaptation monitor (P1110).

None of it runs while the engine is not running (:func:`engine_running`: key on, engine
stopped, cranking, a stall): there is no air path to diagnose, and the residuals of a
stopped engine (no flow, no speed) are saturated, not small. The service recorder
(service/recorder.py) gives such a sample to no part here: no classification, no adaptation,
no trim learning (a service started with the key on would otherwise learn its trims from a
stopped engine), and the speed model restarts when the engine runs.

On a vehicle (``vehicle`` given: ``engine_load = "vehicle"``) the monitors run only under
the enable conditions of service/features/vehicle_enable.py, per monitor: none in a
closed-throttle deceleration or a transient (a gear shift, the clutch), the EGR monitor not
at idle; neither the trims nor the network learn outside them. Where the classifier decides
a leak or a pressure sensor with the pressure residual low, the two are not told apart (the
speed residual that separates them is no evidence there): the verdict fails the
MAP/throttle correlation monitor (P0068) with the pressure residual as its size, and
neither P2279 nor P0106 runs on that sample. A MAP reading high (r_p > 0) is no leak's
signature and stays P0106.

Ambient (``step(..., ambient=AmbientInputs)``, service/features/ambient_monitor.py) only
changes the residuals: p_a and T_a go to the front end, the classifier keeps its four
inputs. Where ambient is not ready (baro not learnt, an implausible ambient sensor) the
verdict is unknown as in the trims' learning phase, and neither the trims nor the network
learn: the trims must never absorb what ambient explains.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dbc.states import FaultFamily
from service.classifier.normalisation import MEASUREMENTS
from service.classifier.online import Diagnosis, NonFiniteInputError, OnlineClassifier
from service.diagnostics.dtc_table import MAP_THROTTLE_CANDIDATES
from service.diagnostics.isolation import Isolation, IsolationConfig, isolate_sample
from service.diagnostics.memory import SampleVerdict
from service.diagnostics.vehicle_verdict import AIR_PATH_STATES, vehicle_verdict
from service.diagnostics.verdict import verdict_for
from service.features.ambient import AmbientInputs
from service.features.baseline import BaselineTrims
from service.features.nominal_engine import NominalEngine
from service.features.residuals import ResidualFrontEnd
from service.features.vehicle_enable import OperatingState, VehicleEnableConditions

__all__ = [
    "ENGINE_RUNNING_KRPM",
    "SIZE_WINDOW",
    "STEADY_LIMITS",
    "STEADY_SAMPLES",
    "DiagnosisStep",
    "EngineDiagnosis",
    "check_raw",
    "engine_running",
    "residual_size_percent",
]

Array = NDArray[np.float64]

STEADY_LIMITS = (0.03, 0.025, 0.05, 0.016)
"""The largest change of each residual (pressure, temperature, air flow, speed) from one
sample to the next in which the monitors run: about 4 standard deviations of the change that
the 2 % frame noise alone gives a 0.5 s sample (docs/diagnosis.md)."""

STEADY_SAMPLES = 2
"""Consecutive quasi-steady changes before the monitors run again: the sample right after a
transient still carries its tail (the manifold's temperature, the speed settling)."""

SIZE_WINDOW = 10
"""Samples (5 s) averaged into the reported size: the EGR estimate's 3-point noise per sample
falls to 1 point, and a growing fault is followed within seconds."""


ENGINE_RUNNING_KRPM = 0.4
"""The engine speed from which the engine counts as running: above cranking (150-300 rpm),
below any idle (600-900 rpm); the air-path monitors' first enable condition."""


def engine_running(engine_speed_krpm: float) -> bool:
    """Whether a sample's engine speed is that of a running engine (NaN: not)."""
    return engine_speed_krpm >= ENGINE_RUNNING_KRPM


def check_raw(x_raw: ArrayLike) -> Array:
    """The raw sample as an array; ValueError for a wrong shape, NonFiniteInputError for NaN
    or infinity (naming the measurement)."""
    x = np.asarray(x_raw, dtype=np.float64)
    if x.shape != (len(MEASUREMENTS),):
        raise ValueError(f"expected {len(MEASUREMENTS)} measurements, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        bad = [
            f"{n}={v}"
            for n, v in zip(MEASUREMENTS, x.tolist(), strict=True)
            if not math.isfinite(v)
        ]
        raise NonFiniteInputError(f"non-finite measurement {', '.join(bad)}; sample ignored")
    return x


def residual_size_percent(
    family: FaultFamily,
    residuals: ArrayLike,
    engine: NominalEngine | None = None,
    ambient_temperature_k: float | None = None,
) -> float:
    """The size of a fault of ``family`` that the (trimmed) residuals show, in the units of
    ``Fault.size_percent``: leak % of the inflow, EGR % closed, sensors % over/under
    (``ambient_temperature_k``: the T_a of the mixing temperature; default the engine's).

    - leak: the air-flow residual is the leak fraction (eq. 4 at equilibrium);
    - sensors: the pressure / temperature residual is the factor less one;
    - EGR: the fraction closed c from both the temperature (the mixing temperature with EGR
      e (1 - c) per unit of air) and the air-flow residual (1 - (1 + e (1 - c)) / (1 + e)),
      averaged: each alone has about 4 points of noise per sample.
    """
    r = np.asarray(residuals, dtype=np.float64)
    if family is FaultFamily.LEAK:
        return 100.0 * float(r[2])
    if family is FaultFamily.PRESSURE_SENSOR:
        return 100.0 * float(r[0])
    if family is FaultFamily.TEMP_SENSOR:
        return 100.0 * float(r[1])
    if family is FaultFamily.EGR:
        engine = engine or NominalEngine()
        e = engine.egr_per_air
        if ambient_temperature_k is None:
            mixing, t_air = engine.mixing_temperature_k, engine.ambient_temperature_k
        else:
            mixing = float(engine.mixing_temperature(ambient_temperature_k))
            t_air = ambient_temperature_k
        temp = mixing * (1.0 + float(r[1]))
        t_egr = engine.egr_temperature_k
        egr_from_temp = (temp - t_air) / (t_egr - temp) if temp < t_egr else e
        egr_from_flow = (1.0 + e) * (1.0 - float(r[2])) - 1.0
        closed = 1.0 - 0.5 * (egr_from_temp + egr_from_flow) / e
        return 100.0 * min(max(closed, 0.0), 1.0)
    return 0.0


@dataclass(frozen=True)
class DiagnosisStep:
    """The outcome of one sample."""

    diagnosis: Diagnosis
    verdict: SampleVerdict
    size_percent: float
    """The reported fault size (0 for no fault)."""
    residuals: Array | None
    """The front end's residuals before the trims (None for raw features)."""
    ready: bool
    """False during the trims' learning phase or while ambient is not ready (the verdict is
    then unknown)."""
    steady: bool = True
    """False when the residuals moved more than :data:`STEADY_LIMITS` since the previous
    sample, or there is none (the verdict is then unknown)."""
    ambient: AmbientInputs | None = None
    """The p_a and T_a the front end was given (None: the nominal engine's, not told)."""
    operating_state: OperatingState | None = None
    """The vehicle operating state of the sample (None: not a vehicle, ``engine_load``
    "paper")."""
    isolation: Isolation | None = None
    """The two-fault / unknown test after the classifier (None: it did not run: raw
    features, isolation off, or the monitors not ready or not steady)."""


@dataclass
class EngineDiagnosis:
    """The per-sample diagnosis of one engine (see the module docstring).

    ``front_end`` None means raw features. ``trims`` None means none (a fixed front end).
    ``vehicle``: the vehicle enable conditions (None: the paper's test bench, all monitors
    run on every quasi-steady sample).
    """

    classifier: OnlineClassifier
    front_end: ResidualFrontEnd | None = None
    trims: BaselineTrims | None = None
    vehicle: VehicleEnableConditions | None = None
    isolation: IsolationConfig | None = field(default_factory=IsolationConfig)
    """The thresholds of the two-fault / unknown test (service/diagnostics/isolation.py);
    None: the classifier's decision alone, as before issue 21."""
    _size_family: FaultFamily = field(init=False, default=FaultFamily.NONE, repr=False)
    _pair: frozenset[FaultFamily] | None = field(init=False, default=None, repr=False)
    _fit_sizes: dict[FaultFamily, deque[float]] = field(
        init=False, default_factory=dict, repr=False
    )
    _sizes: deque[float] = field(init=False, default_factory=lambda: deque(maxlen=SIZE_WINDOW))
    _previous: Array | None = field(init=False, default=None, repr=False)
    _steady_run: int = field(init=False, default=0, repr=False)

    @property
    def features(self) -> str:
        return "raw" if self.front_end is None else "residual"

    def reset(self) -> None:
        """After a gap in the samples: restart the speed model and the size average."""
        if self.front_end is not None:
            self.front_end.reset()
        if self.vehicle is not None:
            self.vehicle.reset()
        self._size_family = FaultFamily.NONE
        self._sizes.clear()
        self._previous = None
        self._steady_run = 0
        self._pair = None
        self._fit_sizes.clear()

    def step(
        self,
        x_raw: ArrayLike,
        residuals: ArrayLike | None = None,
        *,
        ambient: AmbientInputs | None = None,
    ) -> DiagnosisStep:
        """Diagnose one raw sample ``[alpha_deg, p_bar, T_k, n_krpm]``.

        ``residuals`` may carry the front end's output for this sample when a caller has
        computed it for many engines at once (the benchmarks); the front end is then not
        called (it must then not be used for this engine at all). ``ambient``: the p_a and
        T_a of this sample and whether the monitors may run on them (None: the nominal
        engine's, ready: bit for bit the front end before ambient was an input).
        Raises ``NonFiniteInputError`` (nothing changed) for a non-finite sample.
        """
        if self.front_end is None:
            diagnosis = self.classifier.step(x_raw)
            size = 0.0 if diagnosis.family is FaultFamily.NONE else diagnosis.size_estimate_percent
            return DiagnosisStep(diagnosis, verdict_for(diagnosis, size), size, None, True)
        state = None
        if self.vehicle is not None:
            x = check_raw(x_raw)
            state = self.vehicle.state(float(x[0]), float(x[1]), float(x[3]))
        if residuals is None:
            x = check_raw(x_raw)
            if ambient is None:
                residuals = self.front_end(x)
            else:
                residuals = self.front_end(x, ambient.pressure_bar, ambient.temperature_k)
        r = np.asarray(residuals, dtype=np.float64)
        trimmed = r if self.trims is None else self.trims.correct(r)
        trims_ready = self.trims is None or not bool(self.trims.learning)
        ambient_ready = ambient is None or ambient.ready
        ready = trims_ready and ambient_ready
        previous, self._previous = self._previous, r
        quiet = previous is not None and bool(
            np.all(np.abs(r - previous) <= np.asarray(STEADY_LIMITS))
        )
        self._steady_run = self._steady_run + 1 if quiet else 0
        steady = self._steady_run >= STEADY_SAMPLES
        if state is not None:
            steady = steady and state in AIR_PATH_STATES
        # The network adapts (Fig. 4) only on trimmed inputs (not in the learning phase) in
        # quasi-steady conditions.
        diagnosis = self.classifier.step(trimmed, learn=ready and steady)
        # The trims learn in their learning phase and on steady samples, never while
        # ambient is not ready (they would absorb what ambient explains).
        # On a vehicle the learning phase too learns only under the enable conditions (not
        # the start's flare, a deceleration or a shift).
        learning = steady or (not trims_ready and self.vehicle is None)
        if self.trims is not None and ambient_ready and learning:
            confident = (
                diagnosis.family is FaultFamily.NONE
                and not diagnosis.unknown
                and float(diagnosis.outputs[0]) >= self.trims.config.confidence
            )
            self.trims.learn(r, confident)
        temperature = None if ambient is None else ambient.temperature_k
        size_family = diagnosis.family
        if state is not None and size_family in MAP_THROTTLE_CANDIDATES:
            size_family = FaultFamily.PRESSURE_SENSOR  # P0068's size: the MAP deviation
        size = self._size(size_family, trimmed, temperature)
        at_limit = None if self.trims is None or not ready else bool(self.trims.at_limit.any())
        isolation = None
        if state is None:
            verdict = verdict_for(
                diagnosis, size, ready=ready and steady, adaptation_at_limit=at_limit
            )
            # the two-fault / unknown test needs the speed residual: paper load only
            if self.isolation is not None and ready and steady:
                isolation = self._isolate(x_raw, trimmed, diagnosis, ambient)
                verdict = self._isolated_verdict(verdict, diagnosis, size, isolation, trimmed)
            else:
                self._pair = None
        else:
            assert self.vehicle is not None
            reading_k = float(np.asarray(x_raw, dtype=np.float64)[2])
            verdict = vehicle_verdict(
                diagnosis,
                state,
                trimmed,
                size,
                self.vehicle.temperature.deviation(reading_k),
                ready=ready,
                steady=steady,
                at_limit=at_limit,
            )
            failing = verdict.family is FaultFamily.TEMP_SENSOR
            self.vehicle.temperature.track(reading_k, hold=failing)
        return DiagnosisStep(
            diagnosis,
            verdict,
            size,
            r,
            ready,
            steady,
            ambient,
            operating_state=state,
            isolation=isolation,
        )

    def _isolate(
        self,
        x_raw: ArrayLike,
        trimmed: Array,
        diagnosis: Diagnosis,
        ambient: AmbientInputs | None,
    ) -> Isolation:
        """The two-fault / unknown test on a steady, ready sample (eq. 10-11's decision
        first: ``diagnosis``)."""
        assert self.isolation is not None and self.front_end is not None
        isolation = isolate_sample(
            self.front_end.engine,
            check_raw(x_raw),
            trimmed,
            None if diagnosis.unknown else diagnosis.family,
            self.isolation,
            self._pair,
            ambient_pressure_bar=None if ambient is None else ambient.pressure_bar,
            ambient_temperature_k=None if ambient is None else ambient.temperature_k,
        )
        self._pair = frozenset(isolation.families) if len(isolation.faults) == 2 else None
        return isolation

    def _isolated_verdict(
        self,
        verdict: SampleVerdict,
        diagnosis: Diagnosis,
        size: float,
        isolation: Isolation,
        trimmed: Array,
    ) -> SampleVerdict:
        """The sample's verdict after the test: the classifier's own where the test agrees
        with it (one family, or none), else every family found, or unidentified."""
        residuals = tuple(float(v) for v in trimmed)
        found = isolation.faults
        if isolation.unidentified:
            return replace(
                verdict,
                family=None,
                size_estimate_percent=0.0,
                unidentified=True,
                residuals=residuals,
            )
        if not found or (
            len(found) == 1 and found[0][0] is diagnosis.family and not diagnosis.unknown
        ):
            for fit_family in list(self._fit_sizes):
                self._fit_sizes.pop(fit_family)
            return replace(verdict, unidentified=False)
        averaged = []
        for family, fit_size in found:
            window = self._fit_sizes.setdefault(family, deque(maxlen=SIZE_WINDOW))
            window.append(fit_size)
            averaged.append((family, sum(window) / len(window)))
        for gone in set(self._fit_sizes) - {f for f, _ in found}:
            self._fit_sizes.pop(gone)
        first = next((a for a in averaged if a[0] is diagnosis.family), averaged[0])
        also = tuple(a for a in averaged if a[0] is not first[0])
        return replace(
            verdict,
            family=first[0],
            size_estimate_percent=first[1],
            also=also,
            unidentified=False,
        )

    def _size(
        self, family: FaultFamily, trimmed: Array, ambient_temperature_k: float | None = None
    ) -> float:
        if family is not self._size_family:
            self._size_family = family
            self._sizes.clear()
        if family is FaultFamily.NONE:
            return 0.0
        engine = self.front_end.engine if self.front_end is not None else None
        size = residual_size_percent(family, trimmed, engine, ambient_temperature_k)
        if math.isfinite(size):
            self._sizes.append(size)
        return sum(self._sizes) / len(self._sizes) if self._sizes else 0.0
