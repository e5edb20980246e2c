"""One sample period's outcome -> what the DTC memory records: the step the live service, the
replay and the benchmarks share (no bus, no threads, no clock).

A sample is diagnosed (``EngineDiagnosis``: front end, trims, classifier with on-line
adaptation, eq. 5-12 and Fig. 4) into a :class:`Period`; stale signals, or a silent bus, make
a period without a sample (lost communication, with the latest received values). A sample
of an engine that is not running (``engine_monitor.engine_running``: key on, engine off) is
diagnosed by nothing: its period says so, and no air-path monitor runs on it.
:meth:`PeriodRecorder.record` gives the period to the DTC memory and keeps what the fault
frame is built from. The caller holds its own locks: the live service records under the lock
its OBD server reads with.

With an :class:`~service.features.ambient_monitor.AmbientMonitor`, each sample's ambient
comes first: the baro learner (held while an air-path DTC is pending or confirmed), the
ambient sensors' checks, the choice of p_a and T_a for the front end; the checks' results go
to the DTC memory with the sample's verdict, as monitors of their own.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace
from typing import Protocol

from numpy.typing import ArrayLike

from dbc.j2012 import Dtc
from dbc.states import FaultFamily
from service.bus.frame_time import stamp_text
from service.bus.frames_rx import RateLimitedLog
from service.bus.sampling import Outcome, Sample, StaleSignals
from service.classifier.online import Diagnosis, NonFiniteInputError
from service.diagnostics.dtc_table import AMBIENT_TEMPERATURE_DTCS, BARO_DTCS, FAMILY_DTC
from service.diagnostics.fault_frame import FaultStatus, fault_status, fault_statuses
from service.diagnostics.live_values import LiveValues
from service.diagnostics.memory import DtcEvent, DtcMemory, SampleVerdict
from service.diagnostics.verdict import live_values_of
from service.engine_monitor import DiagnosisStep, EngineDiagnosis, engine_running
from service.features.ambient_monitor import AmbientMonitor, AmbientStep
from service.features.baseline import BaselineTrims

__all__ = ["Period", "PeriodCounts", "PeriodRecorder", "RecorderCounts", "trims_text"]

log = logging.getLogger(__name__)


class RecorderCounts(Protocol):
    """The counters the recorder keeps (the service's and the replay's have them too)."""

    samples: int
    stale_periods: int
    diagnoses: int
    fault_diagnoses: int
    unknown_inputs: int


class LatestValuesSource(Protocol):
    """Where a period without a sample reads the latest values (``pipeline.LatestValues``)."""

    def live_values(self, *, silent: bool = False) -> LiveValues: ...


@dataclass
class PeriodCounts:
    """The counters of a recorder that is given none."""

    samples: int = 0
    stale_periods: int = 0
    diagnoses: int = 0
    fault_diagnoses: int = 0
    unknown_inputs: int = 0


@dataclass(frozen=True)
class Period:
    """What one sample period gives the DTC memory (``sample`` None: no sample)."""

    end_s: float
    sample: Sample | None
    verdict: SampleVerdict
    live: LiveValues
    step: DiagnosisStep | None = None
    """The diagnosis of the sample (None without one, or with the engine not running)."""
    engine_running: bool = True
    """False: the sample's engine is not running, nothing diagnosed it (no monitor ran)."""
    ambient: AmbientStep | None = None
    """The sample's ambient (None: no ambient monitor, or no sample)."""

    @property
    def diagnosis(self) -> Diagnosis | None:
        return None if self.step is None else self.step.diagnosis

    @property
    def size_percent(self) -> float | None:
        """The reported fault size of a classified sample (0 for no fault)."""
        return None if self.step is None else self.step.size_percent


class PeriodRecorder:
    """The diagnosis of one engine and its DTC memory, period by period (module docstring).

    ``latest`` gives the latest received values for a period without a sample (the frame
    pipeline's :class:`~service.pipeline.LatestValues`; none without frames). ``ambient``
    (None: the nominal engine's ambient, as before it was an input) decides each sample's
    p_a and T_a; ``on_baro`` hears the baro learnt from MAP after each sample (PID 0x33 of a
    vehicle without a baro sensor).
    """

    def __init__(
        self,
        diagnosis: EngineDiagnosis,
        memory: DtcMemory,
        *,
        period_s: float = 0.5,
        counters: RecorderCounts | None = None,
        latest: LatestValuesSource | None = None,
        ambient: AmbientMonitor | None = None,
        on_baro: Callable[[float | None], None] | None = None,
    ) -> None:
        self.diagnosis = diagnosis
        self.memory = memory
        self.ambient = ambient
        self._on_baro = on_baro
        self._ambient_reason: str | None = None
        self.period_s = period_s
        self.counters: RecorderCounts = counters if counters is not None else PeriodCounts()
        self._latest = latest
        self.model_lock = threading.Lock()  # the classifier: stepped here, saved elsewhere
        self.communication_lost = False
        self.engine_running = True
        """As of the last recorded sample (the fault frame says NotReady while not)."""
        self.last_step: DiagnosisStep | None = None
        """The latest recorded sample's diagnosis (the fault frame's)."""
        self._trims_were_learning = self._trims_learning()
        self._trims_limit_reported = False
        self._error_log = RateLimitedLog(log)

    # --- outcome -> periods ----------------------------------------------------------------

    def periods(
        self, outcome: Outcome, *, silent: bool = False, every_gap_period: bool = False
    ) -> list[Period]:
        """The periods of a sampler outcome: a classified sample (none if it cannot be
        classified), or for stale signals one period without a sample, or with
        ``every_gap_period`` one per sample period of the gap (a log, whose only clock is
        its stamps: live, the wall-clock watchdog adds the others)."""
        if isinstance(outcome, Sample):
            period = self.classify(outcome)
            return [] if period is None else [period]
        if not self.communication_lost:
            log.warning(
                "%s: sensor frames stale (%s): no sample, %s",
                stamp_text(outcome.end_s),
                ", ".join(outcome.signals),
                "lost communication"
                if self.memory.sensors_seen_this_cycle
                else "not yet seen in this cycle (no U0100 before they have been)",
            )
        return [
            self.without_sample(end_s, silent=silent)
            for end_s in self._gap_ends(outcome, every_gap_period)
        ]

    def _gap_ends(self, outcome: StaleSignals, every_period: bool) -> list[float]:
        if not every_period:
            return [outcome.end_s]
        count = max(1, round((outcome.end_s - outcome.start_s) / self.period_s))
        return [
            min(outcome.end_s, outcome.start_s + index * self.period_s)
            for index in range(1, count + 1)
        ]

    def classify(self, sample: Sample, residuals: ArrayLike | None = None) -> Period | None:
        """Diagnose (and adapt on) one sample; None when it cannot be classified.

        ``residuals``: the front end's output for this sample, when the caller computed it
        for many engines at once (the benchmarks; see ``EngineDiagnosis.step``)."""
        self.counters.samples += 1
        ambient = self._ambient(sample)
        if not engine_running(sample.engine_speed_krpm):
            with self.model_lock:
                self.diagnosis.reset()  # the speed model restarts when the engine runs
            # No air-path monitor runs; the baro learner read MAP, the ambient checks ran.
            stopped = SampleVerdict.unknown()
            if ambient is not None:
                stopped = replace(stopped, ambient_results=ambient.results)
            live = self._live_values(sample, ambient)
            return Period(
                sample.end_s, sample, stopped, live, engine_running=False, ambient=ambient
            )
        # Ambient enters the residuals (p_a, T_a), the EGR size (T_a) and whether the
        # monitors may run; raw features take none. A caller's own residuals (the
        # benchmarks) must have been computed with these inputs: the step then uses only
        # their readiness and T_a.
        inputs = None
        if ambient is not None and self.diagnosis.front_end is not None:
            inputs = ambient.inputs
        try:
            with self.model_lock:
                step = self.diagnosis.step(sample.x_raw, residuals, ambient=inputs)
        except NonFiniteInputError as exc:
            self._error_log.warning("sample not classified: %s", exc)
            return None
        self._report_trims(step, sample.end_s)
        verdict = step.verdict
        if ambient is not None:
            verdict = replace(verdict, ambient_results=ambient.results)
        live = self._live_values(sample, ambient)
        family = verdict.family
        self.counters.diagnoses += 1
        if family is None:
            self.counters.unknown_inputs += 1
        elif family is not FaultFamily.NONE:
            self.counters.fault_diagnoses += 1
        return Period(sample.end_s, sample, verdict, live, step, ambient=ambient)

    def _ambient(self, sample: Sample) -> AmbientStep | None:
        """The sample's ambient (None without an ambient monitor or a finite sample)."""
        if self.ambient is None or not all(math.isfinite(v) for v in sample.x_raw):
            return None
        ambient = self.ambient.update(
            sample.end_s,
            sample.x_raw,
            ambient_pressure_bar=sample.ambient_pressure_bar,
            ambient_temperature_k=sample.ambient_temperature_k,
            hold=self._stored(FAMILY_DTC.values()),
            baro_dtc_stored=self._stored(BARO_DTCS),
            temperature_dtc_stored=self._stored(AMBIENT_TEMPERATURE_DTCS),
        )
        self._report_ambient(ambient, sample.end_s)
        if self._on_baro is not None:
            self._on_baro(self.ambient.value_to_store())
        return ambient

    @staticmethod
    def _live_values(sample: Sample, ambient: AmbientStep | None) -> LiveValues:
        if ambient is None:
            return live_values_of(sample)
        return live_values_of(
            sample,
            barometric_pressure_bar=ambient.barometric_pressure_bar,
            ambient_temperature_k=ambient.ambient_temperature_k,
        )

    def _stored(self, dtcs: Iterable[Dtc]) -> bool:
        """One of ``dtcs`` is pending or confirmed (an air-path one: baro is not learnt from
        MAP meanwhile; an ambient sensor's: that sensor is not used)."""
        return any(self.memory.record_of(dtc).stored for dtc in dtcs)

    def _report_ambient(self, ambient: AmbientStep, end_s: float) -> None:
        """Say when the air-path monitors stop or start waiting for ambient, and why."""
        reason = "" if ambient.inputs.ready else ambient.inputs.reason
        if reason == self._ambient_reason:
            return
        if reason:
            log.info(
                "%s: ambient not ready (%s): air-path monitors wait", stamp_text(end_s), reason
            )
        elif self._ambient_reason is not None:
            log.info(
                "%s: ambient ready (p_a %.3f bar, T_a %.1f K, baro %s)",
                stamp_text(end_s),
                ambient.inputs.pressure_bar,
                ambient.inputs.temperature_k,
                ambient.baro.source.value,
            )
        self._ambient_reason = reason

    def without_sample(self, end_s: float, *, silent: bool = False) -> Period:
        """A period with no sample (stale frames, or none at all): lost communication, with
        the latest received values. The speed model restarts from the next measured speed."""
        self.counters.stale_periods += 1
        with self.model_lock:
            self.diagnosis.reset()
        live = LiveValues() if self._latest is None else self._latest.live_values(silent=silent)
        return Period(end_s, None, SampleVerdict.lost_communication(), live)

    # --- period -> DTC memory --------------------------------------------------------------

    def record(self, period: Period) -> tuple[DtcEvent, ...]:
        """The DTC memory records the period's verdict; returns its status changes."""
        if period.sample is not None and self.communication_lost:
            log.info("%s: sensor frames back", stamp_text(period.end_s))
        self.communication_lost = period.sample is None
        if period.sample is not None:
            self.engine_running = period.engine_running
        if period.step is not None:
            self.last_step = period.step
        return tuple(self.memory.record(period.verdict, period.live))

    def fault_status(self) -> FaultStatus:
        """The fault frame's content as of the last recorded period."""
        step = self.last_step
        return fault_status(
            None if step is None else step.diagnosis,
            self.memory,
            communication_lost=self.communication_lost,
            size_percent=None if step is None else step.size_percent,
            ready=step is None or step.ready,
            steady=step is None or step.steady,
            engine_running=self.engine_running,
        )

    def fault_statuses(self) -> tuple[FaultStatus, ...]:
        """The fault frames as of the last recorded period: one per fault it shows (two
        faults at once: two, sent in turn by the pacer)."""
        step = self.last_step
        verdict = None if step is None or self.communication_lost else step.verdict
        return fault_statuses(self.fault_status(), verdict, self.memory)

    # --- the trims -------------------------------------------------------------------------

    def relearn(self) -> None:
        """Forget the baseline trims (after a repair): a new learning phase starts."""
        with self.model_lock:
            if self.diagnosis.trims is not None:
                self.diagnosis.trims.reset()
                self._trims_were_learning = True
                log.info("baseline trims reset: a new learning phase starts")

    def _trims_learning(self) -> bool:
        trims = self.diagnosis.trims
        return trims is not None and bool(trims.learning)

    def _report_trims(self, step: DiagnosisStep, end_s: float) -> None:
        """Say once when the learning phase ends and once when a trim reaches its bound."""
        trims = self.diagnosis.trims
        if trims is None:
            return
        if self._trims_were_learning and not trims.learning:
            log.info(
                "%s: baseline trims learnt (%s); air-path monitors ready",
                stamp_text(end_s),
                trims_text(trims),
            )
        self._trims_were_learning = bool(trims.learning)
        at_limit = bool(step.verdict.adaptation_at_limit)
        if at_limit and not self._trims_limit_reported:
            log.warning(
                "%s: baseline trims at their bound +-%.1f %% (%s): the engine has drifted "
                "further than the adaptation absorbs (P1110)",
                stamp_text(end_s),
                100.0 * trims.config.bound,
                trims_text(trims),
            )
        self._trims_limit_reported = at_limit


def trims_text(trims: BaselineTrims) -> str:
    """The trims as a log shows them."""
    names = ("pressure", "temperature", "air flow", "speed")
    return ", ".join(f"{n} {100.0 * v:+.2f} %" for n, v in zip(names, trims.trims, strict=True))
