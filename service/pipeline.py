"""The diagnosis pipeline, from a sensor frame to what the DTC memory records for a sample
period, shared by the live service and the replay of a recorded log.

frame -> checks and decoding (:class:`~service.bus.frames_rx.SensorFrameListener`: CRC-8,
alive counter, length) -> the settings' signal map -> the sampler on the frames' own time
stamps (:class:`~service.bus.sampling.SampleAssembler`) -> the classifier with on-line
adaptation (eq. 5-12, Fig. 4) -> the verdict and live values the DTC memory records.

No threads and no bus here: the live service (service/runtime.py) feeds the listener from
its Notifier and runs :meth:`DiagnosisPipeline.classify` in its diagnosis thread, under its
locks; the replay (service/replay.py) feeds it the frames of a file in order, in one thread.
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
from service.bus.frames_rx import RateLimitedLog, SensorFrameListener
from service.bus.sampling import Sample, SampleAssembler, StaleSignals
from service.bus.signal_map import CLASSIFIER_INPUTS, SignalMap
from service.classifier.online import Diagnosis, NonFiniteInputError, OnlineClassifier
from service.diagnostics.live_values import LiveValues
from service.diagnostics.memory import SampleVerdict
from service.diagnostics.verdict import live_values_of, verdict_for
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
        classifier: OnlineClassifier,
        counters: PipelineCounts,
        emit: Callable[[Outcome], None],
        *,
        on_frame: Callable[[], None] | None = None,
    ) -> None:
        self.signal_map = signal_map
        self.classifier = classifier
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
            log.exception("failed to use frame 0x%03X at t=%.3f s; carrying on", frame_id, t_s)

    def classify(self, sample: Sample) -> Period | None:
        """Classify (and adapt on) one sample; None when it cannot be classified."""
        self.counters.samples += 1
        try:
            with self.model_lock:
                diagnosis = self.classifier.step(sample.x_raw)
        except NonFiniteInputError as exc:
            self._error_log.warning("sample not classified: %s", exc)
            return None
        verdict = verdict_for(diagnosis)
        self.counters.diagnoses += 1
        if verdict.family is None:
            self.counters.unknown_inputs += 1
        elif verdict.family is not FaultFamily.NONE:
            self.counters.fault_diagnoses += 1
        return Period(sample.end_s, sample, diagnosis, verdict, live_values_of(sample))

    def without_sample(self, end_s: float, *, silent: bool = False) -> Period:
        """A period with no sample (stale frames, or none at all): lost communication, with
        the latest received values."""
        self.counters.stale_periods += 1
        return Period(
            end_s,
            None,
            None,
            SampleVerdict.lost_communication(),
            self.latest.live_values(silent=silent),
        )
