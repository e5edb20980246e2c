"""The diagnostic service at run time: one bus, one Notifier, the parts wired together.

Threads, each with one job:

- the python-can **Notifier** thread (one for the bus, shared by every listener): the sensor
  listener checks and decodes frames and cuts them into samples (cheap, never blocks), the
  OBD server's ISO-TP router hands request frames to can-isotp, and a third listener counts
  bus errors so that the Notifier keeps running through them;
- the **diagnosis** thread: classifies and adapts on every sample (eq. 5-12, Fig. 4), feeds
  the DTC memory, persists it whenever its status changes, sends the fault frame on change;
- the **housekeeping** thread, on the wall clock: the lost-communication watchdog, the fault
  frame's cycle, the periodic save of the adapted model and the DTC memory, the status line;
- two **OBD server** threads (service/bus/obd_server.py), answering from the DTC memory under the
  same lock as the diagnosis thread updates it.

The classifier's clock is the frames' time stamps (service/bus/sampling.py); the wall clock only
paces housekeeping. State lives in the state directory: ``dtc-memory.json`` (written on every
DTC status change, so a kill -9 loses no confirmed DTC) and ``adapted-model.npz`` (the
classifier as it has adapted, saved every ``save_interval_s`` and at shutdown).
"""

from __future__ import annotations

import hashlib
import logging
import math
import queue
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import can

from dbc import load_engine_database
from dbc.codec import COUNTER_MODULO, FrameCodec
from dbc.reopening_bus import BusLostError
from dbc.states import FaultFamily
from service.bus.frame_time import stamp_text
from service.bus.frames_rx import RateLimitedLog, SensorFrameListener
from service.bus.obd_server import ObdServer
from service.bus.sampling import Sample, SampleAssembler, StaleSignals, WallClockWatchdog
from service.bus.signal_map import CLASSIFIER_INPUTS, SignalMap
from service.classifier.model_io import ModelFileError, default_model_path, load_model, save_model
from service.classifier.online import Diagnosis, NonFiniteInputError, OnlineClassifier
from service.diagnostics.fault_frame import FAULT_FRAME, FaultFramePacer, FaultStatus, fault_status
from service.diagnostics.live_values import LiveValues
from service.diagnostics.memory import DtcEvent, DtcMemory, SampleVerdict
from service.diagnostics.verdict import live_values_of, verdict_for
from service.obd import handle as obd_handle
from service.obd.ecu_view import EcuView
from service.settings import ServiceSettings, SettingsError
from service.state_store import DTC_MEMORY_FILE, StateStore

__all__ = [
    "ADAPTED_MODEL_FILE",
    "Service",
    "ServiceCounters",
    "SampleReport",
    "load_classifier",
]

log = logging.getLogger(__name__)

ADAPTED_MODEL_FILE = "adapted-model.npz"
# LiveValues holds one validity flag per pair of inputs (the two frames of engine.dbc).
_VALIDITY_FLAGS = (
    ("engine_speed_throttle_valid", ("engine_speed_krpm", "throttle_deg")),
    ("intake_manifold_valid", ("manifold_pressure_bar", "manifold_temperature_k")),
)


@dataclass
class ServiceCounters:
    """What the status line reports (monotonic since start)."""

    frames: int = 0
    bad_frames: int = 0
    ignored_frames: int = 0
    samples: int = 0
    stale_periods: int = 0
    diagnoses: int = 0
    fault_diagnoses: int = 0
    unknown_inputs: int = 0
    dtc_events: int = 0
    confirmed_dtcs: int = 0
    pending_dtcs: int = 0
    obd_requests: int = 0
    obd_answers: int = 0
    obd_negative: int = 0
    isotp_errors: int = 0
    fault_frames: int = 0
    send_errors: int = 0
    bus_errors: int = 0
    bus_losses: int = 0
    internal_errors: int = 0
    saves: int = 0

    def line(self) -> str:
        return " ".join(f"{name}={value}" for name, value in asdict(self).items())


@dataclass(frozen=True)
class SampleReport:
    """What observers hear after each period: the sample (or why none), verdict, DTC events."""

    end_s: float
    sample: Sample | None
    diagnosis: Diagnosis | None
    events: tuple[DtcEvent, ...]
    communication_lost: bool


Observer = Callable[[SampleReport], None]


class _WatchdogExpired:
    """Queue marker: a wall-clock sample period passed without any valid sensor frame."""


@dataclass(frozen=True)
class _Period:
    """What one sample period gives the DTC memory (``sample`` None: no sample)."""

    end_s: float
    sample: Sample | None
    diagnosis: Diagnosis | None
    verdict: SampleVerdict
    live: LiveValues


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def load_classifier(settings: ServiceSettings, store: StateStore) -> tuple[OnlineClassifier, str]:
    """The classifier to run and where it came from (``adapted`` or the base model's path).

    The adapted model of the state directory continues where the last run stopped, if it was
    learned from the same base model (same SHA-256); a corrupt one is set aside by name.
    Raises :class:`ModelFileError` when the base model itself cannot be read.
    """
    base = settings.model or default_model_path()
    if not base.is_file():
        raise ModelFileError(base, "no such file")
    base_sha = _sha256(base)
    adapted_path = store.path(ADAPTED_MODEL_FILE)
    classifier: OnlineClassifier | None = None
    origin = str(base)
    if adapted_path.exists():
        try:
            adapted = load_model(adapted_path)
        except ModelFileError as exc:
            # StateStore sets corrupt files aside under a name that says when (by name, logged).
            store._set_aside(ADAPTED_MODEL_FILE, exc)
        else:
            if adapted.provenance.get("base_sha256") == base_sha:
                classifier, origin = adapted, "adapted"
            else:
                log.warning(
                    "%s was adapted from another base model than %s: starting from %s",
                    adapted_path,
                    base,
                    base,
                )
    if classifier is None:
        classifier = load_model(base)
        classifier.provenance = {
            **classifier.provenance,
            "base_model": str(base),
            "base_sha256": base_sha,
            "base_threshold": classifier.threshold,
        }
    # The adapted model is saved with whatever threshold it ran with; without an override
    # the base model's own r_t applies, so a one-off --residual-threshold does not stick.
    base_threshold = classifier.provenance.get("base_threshold")
    if settings.residual_threshold is not None:
        classifier.threshold = settings.residual_threshold
    elif isinstance(base_threshold, int | float):
        classifier.threshold = float(base_threshold)
    return classifier, origin


def sensor_filters(
    request_ids: tuple[int, ...], sensor_ids: tuple[int, ...]
) -> list[can.typechecking.CanFilter]:
    """Hardware acceptance filters: exactly the mapped sensor frames and the OBD request IDs."""
    ids = (*sensor_ids, *request_ids)
    return [{"can_id": fid, "can_mask": 0x7FF, "extended": False} for fid in ids]


class _BusErrorListener(can.Listener):
    """Counts error frames and receive errors; handling them keeps the Notifier running."""

    def __init__(self, counters: ServiceCounters, error_log: RateLimitedLog) -> None:
        self.counters = counters
        self.error_log = error_log

    def on_message_received(self, msg: can.Message) -> None:
        if msg.is_error_frame:
            self.counters.bus_errors += 1
            self.error_log.warning("CAN error frame received")

    def on_error(self, exc: Exception) -> None:
        self.counters.bus_errors += 1
        self.error_log.warning("bus receive error: %s", exc)
        time.sleep(0.05)  # a bus that keeps failing must not spin the Notifier thread


class Service:
    """The diagnostic service on one python-can bus (which the caller opens and shuts down)."""

    def __init__(
        self,
        bus: can.BusABC,
        settings: ServiceSettings,
        *,
        codec: FrameCodec | None = None,
    ) -> None:
        self.bus = bus
        self.settings = settings
        self.codec = codec or FrameCodec(load_engine_database())
        try:
            self.signal_map: SignalMap = settings.signal_map(self.codec.database)
        except ValueError as exc:
            raise SettingsError(str(exc)) from None
        # The fault frame stays in engine.dbc; the sensor frames are the mapped database's.
        self.sensor_codec = (
            self.codec
            if self.signal_map.database is self.codec.database
            else FrameCodec(self.signal_map.database)
        )
        settings.prepare_state_dir()
        self.store = StateStore(settings.state_dir)
        self.memory: DtcMemory = self.store.load_dtc_memory(settings.debounce_config())
        self.classifier, self.model_origin = load_classifier(settings, self.store)
        self.identity = settings.identity()
        self.counters = ServiceCounters()
        self.sampler = SampleAssembler(
            period_s=settings.sample_period_s,
            stale_timeout_s=settings.stale_timeout_s,
            mode=settings.sample_mode,
            signals=tuple((name, 1.0) for name in CLASSIFIER_INPUTS),  # converted by the map
        )
        self.watchdog = (
            WallClockWatchdog(settings.watchdog_timeout_s)
            if settings.watchdog_timeout_s > 0
            else None
        )
        self.pacer = FaultFramePacer(settings.fault_frame_cycle_s)
        self.listener = SensorFrameListener(
            self.sensor_codec,
            self._on_valid_frame,
            frame_ids=self.signal_map.frame_ids,
            protected_ids=self.signal_map.protected_ids,
        )
        self._error_log = RateLimitedLog(log)
        self._lock = threading.RLock()  # DTC memory, last diagnosis, fault frame, live values
        self._model_lock = threading.Lock()  # the classifier (stepped vs saved)
        self._send_lock = threading.Lock()
        self._outcomes: queue.Queue[Sample | StaleSignals | _WatchdogExpired] = queue.Queue()
        self._progress = threading.Condition()
        self._observers: list[Observer] = []
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._latest: dict[int, tuple[float, Mapping[str, float]]] = {}
        self._newest_stamp_s = -math.inf
        self.last_diagnosis: Diagnosis | None = None
        self.communication_lost = False
        self.last_sample_end_s = -math.inf
        self._fault_frame_counter = 0
        self.notifier: can.Notifier | None = None
        self.obd: ObdServer | None = None

    # --- life cycle ----------------------------------------------------------------------

    def add_observer(self, observer: Observer) -> None:
        """Called in the diagnosis thread after each period (for the demo, tests, logs)."""
        self._observers.append(observer)

    def start(self) -> None:
        log.info(
            "starting: model=%s state_dir=%s dtcs=%s",
            self.model_origin,
            self.settings.state_dir,
            ",".join(d.code for d in self.memory.confirmed_dtcs()) or "none",
        )
        log.info("sensor signals: %s", self.signal_map.describe())
        unprotected = sorted(set(self.signal_map.frame_ids) - self.signal_map.protected_ids)
        if unprotected:
            log.warning(
                "sensor frames %s carry no CRC-8/alive counter: only length and decode checked",
                ", ".join(f"0x{fid:03X}" for fid in unprotected),
            )
        self.notifier = can.Notifier(
            self.bus,
            [self.listener, _BusErrorListener(self.counters, self._error_log)],
            timeout=0.1,
        )
        request_id, response_id = self.settings.obd_ids()
        self.obd = ObdServer(
            self.send,
            self.notifier,
            self._answer_obd,
            physical_id=request_id,
            response_id=response_id,
        )
        log.info(
            "OBD-II: requests 0x%03X/0x%03X, answers on 0x%03X",
            self.obd.functional_id,
            request_id,
            response_id,
        )
        try:
            self.bus.set_filters(sensor_filters(self.obd.request_ids, self.signal_map.frame_ids))
        except (can.CanError, NotImplementedError) as exc:
            log.warning("bus filters not set (%s); filtering in software", exc)
        self.obd.start()
        if self.watchdog is not None:
            self.watchdog.feed(time.monotonic())  # startup grace
        for target, name in (
            (self._diagnose_loop, "fdi-diagnosis"),
            (self._housekeep, "fdi-housekeeping"),
        ):
            thread = threading.Thread(target=target, name=name, daemon=True)
            thread.start()
            self._threads.append(thread)

    def stop(self) -> None:
        """Stop receiving, finish the queued samples, end the operation cycle, save state."""
        if self.obd is not None:
            self.obd.stop()
        if self.notifier is not None:
            self.notifier.stop()
        self._stop.set()
        for thread in self._threads:
            thread.join(5.0)
        self._threads.clear()
        self._drain()
        with self._lock:
            events = self.memory.end_operation_cycle()
        for event in events:
            log.info("operation cycle end: %s", event)
        self.save_state()
        self._refresh_counters()
        log.info("stopped: %s", self.counters.line())

    def __enter__(self) -> Service:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # --- bus -----------------------------------------------------------------------------

    def send(self, msg: can.Message) -> None:
        """Put one frame on the bus (thread-safe); a refused frame is counted, not raised.

        While the bus is lost (:meth:`bus_lost`) frames are counted silently: the loss was
        said once. An interface that fails with an OSError rather than a CanError (a remote
        bus's broken pipe) is counted the same way.
        """
        try:
            with self._send_lock:
                self.bus.send(msg, timeout=0.1)
        except BusLostError:
            self.counters.send_errors += 1
        except (can.CanError, OSError) as exc:
            self.counters.send_errors += 1
            self._error_log.warning("frame 0x%03X not sent: %s", msg.arbitration_id, exc)

    def bus_lost(self, reason: str) -> None:
        """The bus went away (dbc.reopening_bus.ReopeningBus reopens it): said once."""
        self.counters.bus_losses += 1
        with self._lock:
            kept = ",".join(d.code for d in self.memory.confirmed_dtcs()) or "none confirmed"
        log.warning("bus lost (%s): DTC memory kept: %s; reopening with back-off", reason, kept)

    def bus_back(self, downtime_s: float, attempts: int) -> None:
        """The lost bus is open again: diagnosis and OBD answers go on by themselves."""
        log.info("bus back after %.1f s (%d attempts to reopen it)", downtime_s, attempts)

    def _on_valid_frame(self, frame_id: int, t_s: float, values: Mapping[str, float]) -> None:
        # Notifier thread: keep it short, and never let an error out to the Notifier.
        try:
            if self.watchdog is not None:
                self.watchdog.feed(time.monotonic())
            inputs = self.signal_map.inputs(frame_id, values)
            with self._lock:
                self._latest[frame_id] = (t_s, inputs)
                self._newest_stamp_s = max(self._newest_stamp_s, t_s)
            for outcome in self.sampler.add(t_s, inputs):
                self._outcomes.put(outcome)
        except Exception:
            self.counters.internal_errors += 1
            log.exception(
                "failed to use frame 0x%03X of %s; carrying on", frame_id, stamp_text(t_s)
            )

    # --- diagnosis -----------------------------------------------------------------------

    def _diagnose_loop(self) -> None:
        while not self._stop.is_set():
            try:
                outcome = self._outcomes.get(timeout=0.1)
            except queue.Empty:
                continue
            self._process_guarded(outcome)

    def _drain(self) -> None:
        while True:
            try:
                outcome = self._outcomes.get_nowait()
            except queue.Empty:
                return
            self._process_guarded(outcome)

    def _process_guarded(self, outcome: Sample | StaleSignals | _WatchdogExpired) -> None:
        try:
            self._process(outcome)
        except Exception:
            self.counters.internal_errors += 1
            log.exception("failed to process %r; carrying on", outcome)

    def _process(self, outcome: Sample | StaleSignals | _WatchdogExpired) -> None:
        """One sample period: what it says, the DTC memory's record of it, the frames and
        files that follow, then the observers."""
        if isinstance(outcome, Sample):
            period = self._classify(outcome)
            if period is None:
                return
        else:
            period = self._without_sample(outcome)
        events, snapshot, status, send_frame = self._record(period)
        if snapshot is not None:
            self._persist_events(events, snapshot, period.end_s)
        if send_frame:
            self._send_fault_frame(status)
        self._publish(
            SampleReport(
                period.end_s, period.sample, period.diagnosis, events, period.sample is None
            )
        )

    def _classify(self, sample: Sample) -> _Period | None:
        """Classify (and adapt on) one sample; None when it cannot be classified."""
        self.counters.samples += 1
        try:
            with self._model_lock:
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
        return _Period(sample.end_s, sample, diagnosis, verdict, live_values_of(sample))

    def _without_sample(self, outcome: StaleSignals | _WatchdogExpired) -> _Period:
        """A period with no sample (stale frames, or none on the wall clock): lost
        communication, with the latest received values."""
        self.counters.stale_periods += 1
        if isinstance(outcome, StaleSignals):
            end_s = outcome.end_s
            if not self.communication_lost:
                log.warning(
                    "%s: sensor frames stale (%s): no sample, lost communication",
                    stamp_text(end_s),
                    ", ".join(outcome.signals),
                )
        else:
            end_s = self.last_sample_end_s
            if not self.communication_lost:
                log.warning("no valid sensor frame on the wall clock: lost communication")
        return _Period(end_s, None, None, SampleVerdict.lost_communication(), self.live_values())

    def _record(
        self, period: _Period
    ) -> tuple[tuple[DtcEvent, ...], dict[str, Any] | None, FaultStatus, bool]:
        """Under the lock the OBD server reads with: the DTC memory records the verdict.
        Returns the events, the memory to save (None when nothing changed), the fault status
        and whether the fault frame is due."""
        with self._lock:
            if period.sample is not None and self.communication_lost:
                log.info("%s: sensor frames back", stamp_text(period.end_s))
            self.communication_lost = period.sample is None
            if period.diagnosis is not None:
                self.last_diagnosis = period.diagnosis
            events = tuple(self.memory.record(period.verdict, period.live))
            snapshot = self.memory.to_dict() if events else None
            status = self._fault_status()
            send_frame = self.pacer.due(status, time.monotonic())
        return events, snapshot, status, send_frame

    def _persist_events(
        self, events: tuple[DtcEvent, ...], snapshot: dict[str, Any], end_s: float
    ) -> None:
        """Save the DTC memory on every status change (a kill -9 loses no confirmed DTC)."""
        self.counters.dtc_events += len(events)
        self._save_dtc_snapshot(snapshot)
        for event in events:
            log.info("%s: DTC %s", stamp_text(end_s), event)

    def _publish(self, report: SampleReport) -> None:
        """Wake ``wait_for_sample`` and tell the observers."""
        with self._progress:
            if math.isfinite(report.end_s):
                self.last_sample_end_s = max(self.last_sample_end_s, report.end_s)
            self._progress.notify_all()
        for observer in self._observers:
            observer(report)

    def wait_for_sample(self, end_s: float, timeout_s: float = 10.0) -> bool:
        """Wait until the period ending at ``end_s`` (frame time) has been diagnosed."""
        deadline = time.monotonic() + timeout_s
        with self._progress:
            while self.last_sample_end_s < end_s - 1e-9:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                self._progress.wait(remaining)
        return True

    # --- fault frame ---------------------------------------------------------------------

    def _fault_status(self) -> FaultStatus:
        return fault_status(
            self.last_diagnosis, self.memory, communication_lost=self.communication_lost
        )

    def _send_fault_frame(self, status: FaultStatus) -> None:
        with self._send_lock:
            counter = self._fault_frame_counter
            self._fault_frame_counter = (counter + 1) % COUNTER_MODULO
        payload = self.codec.encode(FAULT_FRAME, status.signals(), counter)
        self.send(
            can.Message(
                arbitration_id=self.codec.message(FAULT_FRAME).frame_id,
                data=payload,
                is_extended_id=False,
            )
        )
        self.counters.fault_frames += 1

    # --- OBD -----------------------------------------------------------------------------

    def live_values(self) -> LiveValues:
        """The latest received values; a frame is valid while fresh (stamps and wall clock)."""
        silent = self.watchdog is not None and self.watchdog.expired(time.monotonic())
        with self._lock:
            newest = self._newest_stamp_s
            values: dict[str, float] = {}
            fresh: dict[str, bool] = {}
            for source in self.signal_map.sources:
                entry = self._latest.get(source.frame_id)
                if entry is None or source.input_name not in entry[1]:
                    continue
                t_s, inputs = entry
                values[source.input_name] = inputs[source.input_name]
                fresh[source.input_name] = (
                    not silent and newest - t_s <= self.settings.stale_timeout_s
                )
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

    def _answer_obd(self, request: bytes, functional: bool) -> bytes | None:
        live = self.live_values()
        with self._lock:
            view = EcuView(live, self.memory, self.identity, self._clear_diagnostics)
            return obd_handle(request, view, functional)

    def _clear_diagnostics(self) -> None:
        # Service 04, called by the OBD handler with self._lock held.
        with self._lock:
            events = self.memory.clear()
            snapshot = self.memory.to_dict()
            status = self._fault_status()
            send_frame = self.pacer.due(status, time.monotonic())
        self.counters.dtc_events += len(events)
        log.info("service 04: DTCs, freeze frame and monitor results cleared")
        self._save_dtc_snapshot(snapshot)
        if send_frame:
            self._send_fault_frame(status)

    # --- housekeeping (wall clock) -------------------------------------------------------

    def _housekeep(self) -> None:
        period = self.settings.sample_period_s
        next_lost_s = next_save_s = next_status_s = time.monotonic()
        next_save_s += self.settings.save_interval_s
        next_status_s += self.settings.status_interval_s
        while not self._stop.wait(0.05):
            now = time.monotonic()
            try:
                if self.watchdog is not None and self.watchdog.expired(now):
                    if now >= next_lost_s:
                        self._outcomes.put(_WatchdogExpired())
                        next_lost_s = now + period
                else:
                    next_lost_s = now
                with self._lock:
                    status = self._fault_status()
                    send_frame = self.pacer.due(status, now)
                if send_frame:
                    self._send_fault_frame(status)
                if now >= next_save_s:
                    next_save_s = now + self.settings.save_interval_s
                    self.save_state()
                if now >= next_status_s:
                    next_status_s = now + self.settings.status_interval_s
                    self._refresh_counters()
                    log.info("status %s", self.counters.line())
            except Exception:
                self.counters.internal_errors += 1
                log.exception("housekeeping failed; carrying on")

    def _refresh_counters(self) -> None:
        counters = self.counters
        counters.frames = self.listener.frames
        counters.bad_frames = self.listener.bad_frames
        counters.ignored_frames = self.listener.ignored
        with self._lock:
            counters.confirmed_dtcs = len(self.memory.confirmed_dtcs())
            counters.pending_dtcs = len(self.memory.pending_dtcs())
        if self.obd is not None:
            obd = self.obd.counters
            counters.obd_requests = obd.requests
            counters.obd_answers = obd.answers
            counters.obd_negative = obd.negative_answers
            counters.isotp_errors = obd.isotp_errors

    def status(self) -> ServiceCounters:
        """The counters as of now."""
        self._refresh_counters()
        return self.counters

    # --- state ---------------------------------------------------------------------------

    def _save_dtc_snapshot(self, snapshot: dict[str, Any]) -> None:
        try:
            self.store.write_json(DTC_MEMORY_FILE, snapshot)
        except OSError as exc:
            self._error_log.warning("DTC memory not saved to %s: %s", self.store.directory, exc)
        else:
            self.counters.saves += 1

    def save_state(self) -> None:
        """Save the DTC memory and the adapted classifier (atomically, each its own file)."""
        with self._lock:
            snapshot = self.memory.to_dict()
        self._save_dtc_snapshot(snapshot)
        try:
            with self._model_lock:
                save_model(self.classifier, self.store.path(ADAPTED_MODEL_FILE))
        except OSError as exc:
            self._error_log.warning("adapted model not saved to %s: %s", self.store.directory, exc)
        else:
            self.counters.saves += 1
