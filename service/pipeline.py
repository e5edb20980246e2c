"""The diagnosis pipeline, from a sensor frame to what the DTC memory records for a sample
period, shared by the live service and the replay of a recorded log.

frame -> checks and decoding (:class:`~service.bus.frames_rx.SensorFrameListener`: CRC-8,
alive counter, length) -> the settings' signal map -> the sampler on the frames' own time
stamps (:class:`~service.bus.sampling.SampleAssembler`) -> the per-sample diagnosis
(:class:`~service.engine_monitor.EngineDiagnosis`: the residual front end and its baseline trims,
the classifier with on-line adaptation, eq. 5-12 and Fig. 4, the fault size) -> the verdict
and live values the DTC memory records.

No threads and no bus here: the live service (service/runtime.py) feeds the listener from
its Notifier and runs :meth:`DiagnosisPipeline.classify` in its diagnosis thread, under its
locks; the replay (service/replay/run.py) feeds it the frames of a file in order, in one thread.
Both get the same samples and verdicts from the same frames.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Protocol

import can

from dbc.codec import FrameCodec
from dbc.states import FaultFamily
from service.bus.frame_time import stamp_text
from service.bus.frames_rx import RateLimitedLog, SensorFrameListener
from service.bus.sampling import Sample, SampleAssembler, StaleSignals
from service.bus.signal_map import CLASSIFIER_INPUTS, SignalMap
from service.classifier.online import Diagnosis, NonFiniteInputError, OnlineClassifier
from service.diagnostics.live_values import LiveValues
from service.diagnostics.memory import SampleVerdict
from service.diagnostics.verdict import live_values_of
from service.engine_monitor import DiagnosisStep, EngineDiagnosis
from service.features.baseline import BaselineTrims
from service.settings import ServiceSettings, SettingsError

__all__ = [
    "Outcome",
    "Period",
    "PipelineCounts",
    "LatestValues",
    "DiagnosisPipeline",
    "sensor_codec_for",
]

log = logging.getLogger(__name__)

Outcome = Sample | StaleSignals
"""What the sampler makes of a sample period: a sample, or why there is none."""

# A signal whose frames come this much faster than its DBC cycle is being replayed faster
# than real time (a simulator at --speed N over a hub that stamps frames on arrival).
_FAST_FRAMES_FACTOR = 1.5
# LiveValues holds one validity flag per pair of inputs (the two frames of engine.dbc).
_VALIDITY_FLAGS = (
    ("engine_speed_throttle_valid", ("engine_speed_krpm", "throttle_deg")),
    ("intake_manifold_valid", ("manifold_pressure_bar", "manifold_temperature_k")),
)


class PipelineCounts(Protocol):
    """The counters the pipeline keeps (the service's status line has them too)."""

    samples: int
    stale_periods: int
    diagnoses: int
    fault_diagnoses: int
    unknown_inputs: int
    internal_errors: int


@dataclass(frozen=True)
class Period:
    """What one sample period gives the DTC memory (``sample`` None: no sample)."""

    end_s: float
    sample: Sample | None
    diagnosis: Diagnosis | None
    verdict: SampleVerdict
    live: LiveValues
    size_percent: float | None = None
    """The reported fault size of a classified sample (0 for no fault)."""


def sensor_codec_for(settings: ServiceSettings, codec: FrameCodec) -> tuple[SignalMap, FrameCodec]:
    """The settings' signal map over ``codec``'s database (engine.dbc) and the codec of the
    sensor frames (the mapped database's, when the settings name another DBC)."""
    try:
        signal_map = settings.signal_map(codec.database)
    except ValueError as exc:
        raise SettingsError(str(exc)) from None
    sensor_codec = (
        codec if signal_map.database is codec.database else FrameCodec(signal_map.database)
    )
    return signal_map, sensor_codec


class LatestValues:
    """The newest value of each classifier input and whether it is fresh (thread-safe)."""

    def __init__(self, signal_map: SignalMap, stale_timeout_s: float) -> None:
        self._signal_map = signal_map
        self._stale_timeout_s = stale_timeout_s
        self._lock = threading.Lock()
        self._latest: dict[int, tuple[float, Mapping[str, float]]] = {}
        self._newest_stamp_s = -math.inf

    def update(self, frame_id: int, t_s: float, inputs: Mapping[str, float]) -> None:
        with self._lock:
            self._latest[frame_id] = (t_s, inputs)
            self._newest_stamp_s = max(self._newest_stamp_s, t_s)

    def live_values(self, *, silent: bool = False) -> LiveValues:
        """The latest values; a frame is valid while its stamp is within the stale timeout
        of the newest stamp and the bus is not ``silent`` (the wall-clock watchdog)."""
        with self._lock:
            newest = self._newest_stamp_s
            values: dict[str, float] = {}
            fresh: dict[str, bool] = {}
            for source in self._signal_map.sources:
                entry = self._latest.get(source.frame_id)
                if entry is None or source.input_name not in entry[1]:
                    continue
                t_s, inputs = entry
                values[source.input_name] = inputs[source.input_name]
                fresh[source.input_name] = not silent and newest - t_s <= self._stale_timeout_s
        flags = {
            flag: all(fresh.get(name, False) for name in names) for flag, names in _VALIDITY_FLAGS
        }
        return LiveValues(
            manifold_pressure_bar=values.get("manifold_pressure_bar", math.nan),
            manifold_temperature_k=values.get("manifold_temperature_k", math.nan),
            engine_speed_krpm=values.get("engine_speed_krpm", math.nan),
            throttle_deg=values.get("throttle_deg", math.nan),
            intake_manifold_valid=flags["intake_manifold_valid"],
            engine_speed_throttle_valid=flags["engine_speed_throttle_valid"],
        )


class DiagnosisPipeline:
    """The stages from a frame to a :class:`Period`; see the module docstring.

    ``emit`` receives each sampler outcome as the frames complete sample periods;
    ``on_frame`` is called first for every valid sensor frame (the live service feeds its
    wall-clock watchdog there). :attr:`listener` is the python-can listener to feed.
    """

    def __init__(
        self,
        settings: ServiceSettings,
        sensor_codec: FrameCodec,
        signal_map: SignalMap,
        diagnosis: EngineDiagnosis,
        counters: PipelineCounts,
        emit: Callable[[Outcome], None],
        *,
        on_frame: Callable[[], None] | None = None,
    ) -> None:
        self.signal_map = signal_map
        self.diagnosis = diagnosis
        self.classifier: OnlineClassifier = self.diagnosis.classifier
        self.last_step: DiagnosisStep | None = None
        self._trims_were_learning = self._trims_learning()
        self._trims_limit_reported = False
        self._fast_frames_reported = False
        self.counters = counters
        self.model_lock = threading.Lock()  # the classifier: stepped here, saved elsewhere
        self.sampler = SampleAssembler(
            period_s=settings.sample_period_s,
            stale_timeout_s=settings.stale_timeout_s,
            mode=settings.sample_mode,
            signals=tuple((name, 1.0) for name in CLASSIFIER_INPUTS),  # converted by the map
        )
        self.latest = LatestValues(signal_map, settings.stale_timeout_s)
        self.listener = SensorFrameListener(
            sensor_codec,
            self._on_valid_frame,
            frame_ids=signal_map.frame_ids,
            protected_ids=signal_map.protected_ids,
        )
        self._emit = emit
        self._on_frame = on_frame
        self._error_log = RateLimitedLog(log)

    def feed(self, msg: can.Message) -> None:
        """One frame, as the Notifier would hand it to :attr:`listener`."""
        self.listener.on_message_received(msg)

    def _on_valid_frame(self, frame_id: int, t_s: float, values: Mapping[str, float]) -> None:
        # Notifier thread when live: keep it short, and never let an error out of it.
        try:
            if self._on_frame is not None:
                self._on_frame()
            inputs = self.signal_map.inputs(frame_id, values)
            self.latest.update(frame_id, t_s, inputs)
            for outcome in self.sampler.add(t_s, inputs):
                self._emit(outcome)
        except Exception:
            self.counters.internal_errors += 1
            log.exception(
                "failed to use frame 0x%03X of %s; carrying on", frame_id, stamp_text(t_s)
            )

    def classify(self, sample: Sample) -> Period | None:
        """Diagnose (and adapt on) one sample; None when it cannot be classified."""
        self.counters.samples += 1
        self._check_frame_rate(sample)
        try:
            with self.model_lock:
                step = self.diagnosis.step(sample.x_raw)
        except NonFiniteInputError as exc:
            self._error_log.warning("sample not classified: %s", exc)
            return None
        self.last_step = step
        self._report_trims(step, sample.end_s)
        diagnosis, verdict = step.diagnosis, step.verdict
        self.counters.diagnoses += 1
        if verdict.family is None:
            self.counters.unknown_inputs += 1
        elif verdict.family is not FaultFamily.NONE:
            self.counters.fault_diagnoses += 1
        live = live_values_of(sample)
        return Period(sample.end_s, sample, diagnosis, verdict, live, step.size_percent)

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

    def _check_frame_rate(self, sample: Sample) -> None:
        """Warn once when frames arrive faster than their DBC cycle: each sample then
        averages more engine time than its period (the time base is the frames' stamps)."""
        if self._fast_frames_reported:
            return
        period = sample.end_s - sample.start_s
        for name, count in zip(CLASSIFIER_INPUTS, sample.frame_counts, strict=True):
            expected = self.signal_map.expected_frames(name, period)
            if expected and count > _FAST_FRAMES_FACTOR * expected:
                self._fast_frames_reported = True
                log.warning(
                    "%s: %s arrives %.1fx faster than its DBC cycle: each %.2f s sample "
                    "averages about %.1f s of engine time (a log or simulator replayed faster "
                    "than real time?); the speed model and the trims assume real time",
                    stamp_text(sample.end_s),
                    name,
                    count / expected,
                    period,
                    period * count / expected,
                )
                return

    def without_sample(self, end_s: float, *, silent: bool = False) -> Period:
        """A period with no sample (stale frames, or none at all): lost communication, with
        the latest received values. The speed model restarts from the next measured speed."""
        self.counters.stale_periods += 1
        with self.model_lock:
            self.diagnosis.reset()
        return Period(
            end_s,
            None,
            None,
            SampleVerdict.lost_communication(),
            self.latest.live_values(silent=silent),
        )


def trims_text(trims: BaselineTrims) -> str:
    """The trims as a log shows them."""
    names = ("pressure", "temperature", "air flow", "speed")
    return ", ".join(f"{n} {100.0 * v:+.2f} %" for n, v in zip(names, trims.trims, strict=True))
