"""The frame side of the diagnosis, from a sensor frame to the sampler's outcome, shared by
the live service and the replay of a recorded log.

frame -> checks and decoding (:class:`~service.bus.frames_rx.SensorFrameListener`: CRC-8,
alive counter, length) -> the signal map -> the sampler on the frames' own time stamps
(:class:`~service.bus.sampling.SampleAssembler`) -> each outcome (a sample, or stale
signals) to ``emit``, and the latest values for the OBD server. What a period's outcome gives
the DTC memory is service/recorder.py's.

No threads and no bus here: the live service (service/runtime.py) feeds the listener from
its Notifier; the replay (service/replay/run.py) feeds it the frames of a file in order.
Both get the same samples from the same frames.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable, Mapping
from typing import Protocol

import can

from dbc.codec import FrameCodec
from service.bus.frame_time import stamp_text
from service.bus.frames_rx import SensorFrameListener
from service.bus.sampling import Outcome, Sample, SampleAssembler, SampleMode
from service.bus.signal_map import AMBIENT_INPUTS, CLASSIFIER_INPUTS, SignalMap
from service.diagnostics.live_values import LiveValues

__all__ = ["PipelineCounts", "LatestValues", "DiagnosisPipeline"]

log = logging.getLogger(__name__)

# A signal whose frames come this much faster than its DBC cycle is being replayed faster
# than real time (a simulator at --speed N over a hub that stamps frames on arrival).
_FAST_FRAMES_FACTOR = 1.5
# LiveValues holds one validity flag per pair of inputs (the two frames of engine.dbc).
_VALIDITY_FLAGS = (
    ("engine_speed_throttle_valid", ("engine_speed_krpm", "throttle_deg")),
    ("intake_manifold_valid", ("manifold_pressure_bar", "manifold_temperature_k")),
)


class PipelineCounts(Protocol):
    """The counter the pipeline keeps (the service's status line has it too)."""

    internal_errors: int


class LatestValues:
    """The newest value of each input and whether it is fresh (thread-safe).

    The ambient inputs are fresh within ``ambient_timeout_s`` (their frames are slower); the
    barometric pressure falls back to the value learnt from MAP (:meth:`set_learnt_baro`)
    where no baro signal is mapped or fresh.
    """

    def __init__(
        self, signal_map: SignalMap, stale_timeout_s: float, ambient_timeout_s: float = 3.0
    ) -> None:
        self._signal_map = signal_map
        self._stale_timeout_s = stale_timeout_s
        self._ambient_timeout_s = ambient_timeout_s
        self._lock = threading.Lock()
        self._latest: dict[int, tuple[float, Mapping[str, float]]] = {}
        self._newest_stamp_s = -math.inf
        self._learnt_baro_bar = math.nan

    def set_learnt_baro(self, pressure_bar: float | None) -> None:
        """The baro learnt from MAP (None: nothing learnt), for PID 0x33 without a sensor."""
        with self._lock:
            self._learnt_baro_bar = math.nan if pressure_bar is None else pressure_bar

    def update(self, frame_id: int, t_s: float, inputs: Mapping[str, float]) -> None:
        with self._lock:
            self._latest[frame_id] = (t_s, inputs)
            self._newest_stamp_s = max(self._newest_stamp_s, t_s)

    def update_frames(
        self, frames: Mapping[int, tuple[float, Mapping[str, float]]], newest_stamp_s: float
    ) -> None:
        """:meth:`update` of many frames at once (the fast replay's): ``frames`` the latest
        (stamp, inputs) of each frame ID, ``newest_stamp_s`` the newest stamp among all the
        frames given since the last update (NaN: none)."""
        with self._lock:
            self._latest.update(frames)
            self._newest_stamp_s = max(self._newest_stamp_s, newest_stamp_s)

    def update_inputs(self, t_s: float, inputs: Mapping[str, float]) -> None:
        """Inputs that came without a frame (a PID log's row), kept as if their mapped frames
        had carried them; an input not in the row keeps its latest value."""
        with self._lock:
            for source in self._signal_map.sources:
                if source.input_name in inputs:
                    held = dict(self._latest.get(source.frame_id, (t_s, {}))[1])
                    held[source.input_name] = inputs[source.input_name]
                    self._latest[source.frame_id] = (t_s, held)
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
                name = source.input_name
                timeout = (
                    self._ambient_timeout_s if name in AMBIENT_INPUTS else self._stale_timeout_s
                )
                values[name] = inputs[name]
                fresh[name] = not silent and newest - t_s <= timeout
            learnt_baro = self._learnt_baro_bar
        ambient = {
            name: values[name] if fresh.get(name, False) else math.nan for name in AMBIENT_INPUTS
        }
        if not math.isfinite(ambient["ambient_pressure_bar"]):
            ambient["ambient_pressure_bar"] = math.nan if silent else learnt_baro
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
            barometric_pressure_bar=ambient["ambient_pressure_bar"],
            ambient_temperature_k=ambient["ambient_temperature_k"],
        )


class DiagnosisPipeline:
    """The stages from a frame to a sampler outcome; see the module docstring.

    ``emit`` receives each outcome as the frames complete sample periods; ``on_frame`` is
    called first for every valid sensor frame (the live service feeds its wall-clock
    watchdog there). :attr:`listener` is the python-can listener to feed.
    """

    def __init__(
        self,
        sensor_codec: FrameCodec,
        signal_map: SignalMap,
        counters: PipelineCounts,
        emit: Callable[[Outcome], None],
        *,
        period_s: float,
        stale_timeout_s: float,
        sample_mode: SampleMode | str = SampleMode.MEAN,
        on_frame: Callable[[], None] | None = None,
        ambient_timeout_s: float = 3.0,
    ) -> None:
        self.signal_map = signal_map
        self._fast_frames_reported = False
        self.counters = counters
        self.sampler = SampleAssembler(
            period_s=period_s,
            stale_timeout_s=stale_timeout_s,
            mode=SampleMode(sample_mode),
            signals=tuple((name, 1.0) for name in CLASSIFIER_INPUTS),  # converted by the map
            optional_signals=tuple((name, 1.0) for name in signal_map.ambient_inputs),
            optional_timeout_s=ambient_timeout_s,
        )
        self.latest = LatestValues(signal_map, stale_timeout_s, ambient_timeout_s)
        self.listener = SensorFrameListener(
            sensor_codec,
            self._on_valid_frame,
            frame_ids=signal_map.frame_ids,
            protected_ids=signal_map.protected_ids,
        )
        self._emit = emit
        self._on_frame = on_frame

    def feed(self, msg: can.Message) -> None:
        """One frame, as the Notifier would hand it to :attr:`listener`."""
        self.listener.on_message_received(msg)

    def feed_inputs(self, t_s: float, inputs: Mapping[str, float]) -> None:
        """Inputs already in the classifier's units that came without a frame (a row of an
        OBD-II PID log, service/replay/pid_log.py) at stamp ``t_s``: into the sampler as a
        frame's would go."""
        self.latest.update_inputs(t_s, inputs)
        for outcome in self.sampler.add(t_s, inputs):
            self._emit(outcome)

    def _on_valid_frame(self, frame_id: int, t_s: float, values: Mapping[str, float]) -> None:
        # Notifier thread when live: keep it short, and never let an error out of it.
        try:
            if self._on_frame is not None:
                self._on_frame()
            inputs = self.signal_map.inputs(frame_id, values)
            self.latest.update(frame_id, t_s, inputs)
            for outcome in self.sampler.add(t_s, inputs):
                if isinstance(outcome, Sample):
                    self.check_frame_rate(outcome)
                self._emit(outcome)
        except Exception:
            self.counters.internal_errors += 1
            log.exception(
                "failed to use frame 0x%03X of %s; carrying on", frame_id, stamp_text(t_s)
            )

    def check_frame_rate(self, sample: Sample) -> None:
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
