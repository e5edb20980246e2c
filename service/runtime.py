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
- the parts (frame pipeline, classifier, diagnosis, DTC memory, the period recorder) are
  service/assembly.py's, built as for the replay of a recorded log; this module adds only the
  threads, the locks, the bus, the state files and the life cycle;
- with ``poll`` set, the **poller** thread (service/bus/pid_poller.py, elm327_poller.py) asks
  the car's engine ECU for the air path's PIDs instead of reading broadcast frames, and feeds
  each answer to the pipeline as a PID log's row is fed (the sensor listener is then off);
- two **OBD server** threads (service/bus/obd_server.py), answering from the DTC memory under the
  same lock as the diagnosis thread updates it.

The classifier's clock is the frames' time stamps (service/bus/sampling.py); the wall clock only
paces housekeeping. State lives in the state directory: ``dtc-memory.json`` (written on every
DTC status change, so a kill -9 loses no confirmed DTC), ``adapted-model.npz`` (the
classifier as it has adapted), ``baseline-trims.json`` (the residual front end's learnt
trims, service/features/baseline.py) and ``ambient.json`` (the baro learnt from MAP, the
value at key-off), saved every ``save_interval_s`` and at shutdown.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from typing import Any, Protocol

import can

from dbc import load_engine_database
from dbc.codec import COUNTER_MODULO, FrameCodec
from infra.reopening_bus import BusLostError
from service.assembly import (
    ADAPTED_MODEL_FILE,
    AMBIENT_FILE,
    TRIMS_FILE,
    ambient_state,
    assemble,
    configure,
    live_poll_settings,
    prepare_state_dir,
)
from service.bus.frame_time import stamp_text
from service.bus.frames_rx import RateLimitedLog
from service.bus.obd_server import ObdServer
from service.bus.pending import DeferredAnswer
from service.bus.pid_poller import CanPidPoller, PollCounters
from service.bus.polled_pids import PollPlan
from service.bus.sampling import Outcome, Sample, WallClockWatchdog
from service.classifier.model_io import save_model
from service.classifier.online import Diagnosis
from service.diagnostics.fault_frame import FAULT_FRAME, FaultFramePacer, FaultStatus
from service.diagnostics.live_values import LiveValues
from service.diagnostics.memory import DtcEvent, DtcMemory
from service.obd import handle as obd_handle
from service.obd.ecu_view import EcuView
from service.recorder import Period
from service.settings import POLL_ELM327, POLLED_ECU_REQUEST_ID, ServiceSettings
from service.state_store import DTC_MEMORY_FILE, StateStore
from service.uds import UdsActions, UdsView, is_uds_request
from service.uds.endpoint import build_server, snapshot_view

__all__ = ["Service", "ServiceCounters", "SampleReport", "sensor_filters"]

log = logging.getLogger(__name__)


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
    polls: int = 0
    poll_timeouts: int = 0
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


def sensor_filters(
    request_ids: tuple[int, ...], sensor_ids: tuple[int, ...]
) -> list[can.typechecking.CanFilter]:
    """Hardware acceptance filters: exactly the mapped sensor frames and the OBD request IDs."""
    ids = (*sensor_ids, *request_ids)
    return [{"can_id": fid, "can_mask": 0x7FF, "extended": False} for fid in ids]


class Poller(Protocol):
    """A source of polled inputs (service/bus/pid_poller.py, service/bus/elm327_poller.py)."""

    counters: PollCounters
    plan: PollPlan | None
    """What is polled (None until the ECU's PIDs are known)."""

    @property
    def listened_ids(self) -> tuple[int, ...]: ...

    def describe(self) -> str: ...

    def start(self) -> None: ...

    def stop(self) -> None: ...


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
        poll_clock: Callable[[], float] = time.time,
    ) -> None:
        settings = live_poll_settings(settings)
        self.bus = bus
        self.settings = settings
        self.poll_clock = poll_clock
        """The stamp of a polled answer (the receiver's clock; a test may pass the simulated
        engine's)."""
        self.codec = codec or FrameCodec(load_engine_database())
        self.config = configure(settings, self.codec.database)
        prepare_state_dir(settings)
        self.store = StateStore(settings.state_dir)
        self.counters = ServiceCounters()
        self._outcomes: queue.Queue[Outcome | _WatchdogExpired] = queue.Queue()
        parts = assemble(
            settings,
            self.counters,
            self._outcomes.put,
            store=self.store,
            codec=self.codec,
            config=self.config,
            on_frame=self._feed_watchdog,
            now_unix_s=time.time(),
        )
        self.model_origin = parts.model_origin
        self.classifier = parts.classifier
        self.signal_map = self.config.signal_map
        self.identity = self.config.identity
        self.pipeline = parts.pipeline
        self.recorder = parts.recorder
        self.memory = parts.memory
        self.diagnosis = parts.diagnosis
        self.listener = self.pipeline.listener
        self.watchdog = (
            WallClockWatchdog(settings.watchdog_timeout_s)
            if settings.watchdog_timeout_s > 0
            else None
        )
        self.pacer = FaultFramePacer(settings.fault_frame_cycle_s)
        self._error_log = RateLimitedLog(log)
        self._lock = threading.RLock()  # DTC memory, last diagnosis, fault frame
        self._send_lock = threading.Lock()
        self._progress = threading.Condition()
        self._observers: list[Observer] = []
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.last_sample_end_s = -math.inf
        self._fault_frame_counter = 0
        self.notifier: can.Notifier | None = None
        self.obd: ObdServer | None = None
        self.poller: Poller | None = None
        self.uds = build_server(settings, self.store, self._uds_view, self._uds_actions())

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
        polling = self.settings.poll is not None
        self.notifier = can.Notifier(
            self.bus,
            [
                *(() if polling else (self.listener,)),
                _BusErrorListener(self.counters, self._error_log),
            ],
            timeout=0.1,
        )
        sensor_ids = self.signal_map.frame_ids
        if polling:
            self.poller = self._make_poller(self.notifier)
            sensor_ids = self.poller.listened_ids
            log.info("inputs polled from the car's engine ECU: %s", self.poller.describe())
        request_id, response_id = self.config.request_id, self.config.response_id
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
            self.bus.set_filters(sensor_filters(self.obd.request_ids, sensor_ids))
        except (can.CanError, NotImplementedError) as exc:
            log.warning("bus filters not set (%s); filtering in software", exc)
        self.obd.start()
        if self.poller is not None:
            self.poller.start()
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
        if self.poller is not None:
            self.poller.stop()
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
        """The bus went away (infra.reopening_bus.ReopeningBus reopens it): said once."""
        self.counters.bus_losses += 1
        with self._lock:
            kept = ",".join(d.code for d in self.memory.confirmed_dtcs()) or "none confirmed"
        log.warning("bus lost (%s): DTC memory kept: %s; reopening with back-off", reason, kept)

    def bus_back(self, downtime_s: float, attempts: int) -> None:
        """The lost bus is open again: diagnosis and OBD answers go on by themselves."""
        log.info("bus back after %.1f s (%d attempts to reopen it)", downtime_s, attempts)

    def _make_poller(self, notifier: can.Notifier) -> Poller:
        settings = self.settings
        kind, _, port = (settings.poll or "").partition(":")
        if kind == POLL_ELM327:
            from service.bus.elm327_poller import Elm327PidPoller  # python-OBD: an extra

            return Elm327PidPoller(
                port,
                self._on_polled,
                answer_timeout_s=settings.poll_answer_timeout_s,
                interval_s=settings.poll_interval_s,
                throttle_full_travel_deg=settings.throttle_full_travel_deg,
                clock=self.poll_clock,
            )
        return CanPidPoller(
            self.bus,
            notifier,
            self._on_polled,
            request_id=POLLED_ECU_REQUEST_ID,
            answer_timeout_s=settings.poll_answer_timeout_s,
            interval_s=settings.poll_interval_s,
            throttle_full_travel_deg=settings.throttle_full_travel_deg,
            clock=self.poll_clock,
        )

    def _on_polled(self, t_s: float, inputs: Mapping[str, float]) -> None:
        # The poller's thread: as the Notifier's for a frame, short and never raising.
        try:
            self._feed_watchdog()
            self.pipeline.feed_inputs(t_s, inputs)
        except Exception:
            self.counters.internal_errors += 1
            log.exception("failed to use a polled answer; carrying on")

    def _feed_watchdog(self) -> None:
        if self.watchdog is not None:
            self.watchdog.feed(time.monotonic())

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

    def _process_guarded(self, outcome: Outcome | _WatchdogExpired) -> None:
        try:
            self._process(outcome)
        except Exception:
            self.counters.internal_errors += 1
            log.exception("failed to process %r; carrying on", outcome)

    def _process(self, outcome: Outcome | _WatchdogExpired) -> None:
        """One outcome: its periods (the recorder's), each recorded in the DTC memory under the
        lock the OBD server reads with, then the frames and files that follow, then the
        observers."""
        if isinstance(outcome, _WatchdogExpired):
            if not self.recorder.communication_lost:
                log.warning(
                    "no valid sensor frame on the wall clock: lost communication"
                    if self.memory.sensors_seen_this_cycle
                    else "no valid sensor frame yet in this cycle: no sample (no U0100 before "
                    "the sensor frames have been seen)"
                )
            periods = [self.recorder.without_sample(self.last_sample_end_s, silent=self._silent())]
        else:
            periods = self.recorder.periods(outcome, silent=self._silent())
        for period in periods:
            self._record(period)

    def _record(self, period: Period) -> None:
        with self._lock:
            events = self.recorder.record(period)
            snapshot = self.memory.to_dict() if events else None
            frame = self.pacer.due(self.recorder.fault_statuses(), time.monotonic())
        if snapshot is not None:
            self._persist_events(events, snapshot, period.end_s)
        if frame is not None:
            self._send_fault_frame(frame)
        self._publish(
            SampleReport(
                period.end_s, period.sample, period.diagnosis, events, period.sample is None
            )
        )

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

    @property
    def communication_lost(self) -> bool:
        return self.recorder.communication_lost

    @property
    def last_diagnosis(self) -> Diagnosis | None:
        step = self.recorder.last_step
        return None if step is None else step.diagnosis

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

    def _silent(self) -> bool:
        return self.watchdog is not None and self.watchdog.expired(time.monotonic())

    def live_values(self) -> LiveValues:
        """The latest received values; a frame is valid while fresh (stamps and wall clock)."""
        return self.pipeline.latest.live_values(silent=self._silent())

    def _answer_obd(self, request: bytes, functional: bool) -> bytes | DeferredAnswer | None:
        if not functional and is_uds_request(request):  # UDS: physical addressing only
            return self.uds.handle(request)
        live = self.live_values()
        with self._lock:
            view = EcuView(live, self.memory, self.identity, self._clear_diagnostics)
            return obd_handle(request, view, functional)

    def _clear_diagnostics(self) -> None:
        # Service 04, called by the OBD handler with self._lock held.
        with self._lock:
            events = self.memory.clear()
            snapshot = self.memory.to_dict()
            frame = self.pacer.due(self.recorder.fault_statuses(), time.monotonic())
        self.counters.dtc_events += len(events)
        log.info("service 04: DTCs, freeze frame and monitor results cleared")
        self._save_dtc_snapshot(snapshot)
        if frame is not None:
            self._send_fault_frame(frame)

    # --- UDS (service/uds/): the view a request reads, the actions it may take --------------

    def _uds_view(self) -> UdsView:
        # Under the lock only the snapshot (the memory's to_dict: plain values); the copy is
        # built from it outside the lock, and only if the request reads the memory (0x19).
        live = self.live_values()
        trims = self.diagnosis.trims
        config = self.memory.config
        with self._lock:
            state = self.memory.to_dict()
            step, lost = self.recorder.last_step, self.communication_lost
            diagnosis = None if lost or step is None else step.diagnosis
            fault_type = int(self.recorder.fault_status().fault_type)
        return snapshot_view(
            live=live,
            memory=lambda: DtcMemory.from_dict(state, config),
            identity=self.identity,
            provenance=self.classifier.provenance,
            diagnosis=diagnosis,
            fault_type=fault_type,
            size_percent=None if step is None else step.size_percent,
            residuals=None if lost or step is None else step.residuals,
            trims=None if trims is None else trims.trims.tolist(),
            trims_learning=None if trims is None else bool(trims.learning),
        )

    def _uds_actions(self) -> UdsActions:
        def relearn_and_save() -> None:
            self.relearn()
            self.save_state()

        def end_operation_cycle() -> None:
            with self._lock:
                events = self.memory.end_operation_cycle()
                snapshot = self.memory.to_dict()
            self.counters.dtc_events += len(events)
            self._save_dtc_snapshot(snapshot)

        def restart() -> None:
            # ECUReset softReset, after its answer (the state was saved before it): the
            # diagnosis starts again as after a gap in the samples. In a thread of its own:
            # the model lock may be held by a save, and the answer path must not wait for it.
            def reset_diagnosis() -> None:
                with self.recorder.model_lock:
                    self.diagnosis.reset()
                log.info("UDS ECU reset: diagnosis restarted from the saved state")

            threading.Thread(target=reset_diagnosis, name="uds-reset", daemon=True).start()

        return UdsActions(
            clear_diagnostics=self._clear_diagnostics,
            save_state=self.save_state,
            restart=restart,
            relearn_trims=relearn_and_save if self.diagnosis.trims is not None else None,
            end_operation_cycle=end_operation_cycle,
        )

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
                    frame = self.pacer.due(self.recorder.fault_statuses(), now)
                if frame is not None:
                    self._send_fault_frame(frame)
                if now >= next_save_s:
                    next_save_s = now + self.settings.save_interval_s
                    self.save_state()
                if now >= next_status_s:
                    next_status_s = now + self.settings.status_interval_s
                    self._refresh_counters()
                    rate = (
                        ""
                        if self.poller is None
                        else f" poll_rate_hz={self.poller.counters.rate_hz(now):.1f}"
                    )
                    log.info("status %s%s", self.counters.line(), rate)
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
        if self.poller is not None:
            counters.polls = self.poller.counters.answers
            counters.poll_timeouts = self.poller.counters.timeouts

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
        """Save the DTC memory, the adapted classifier and the baseline trims (atomically,
        each its own file)."""
        with self._lock:
            snapshot = self.memory.to_dict()
        self._save_dtc_snapshot(snapshot)
        trims_state = None
        try:
            with self.recorder.model_lock:
                save_model(self.classifier, self.store.path(ADAPTED_MODEL_FILE))
                trims = self.diagnosis.trims
                trims_state = None if trims is None else trims.to_dict()
        except OSError as exc:
            self._error_log.warning("adapted model not saved to %s: %s", self.store.directory, exc)
        else:
            self.counters.saves += 1
        if trims_state is not None:
            try:
                self.store.write_json(TRIMS_FILE, trims_state)
            except OSError as exc:
                self._error_log.warning("trims not saved to %s: %s", self.store.directory, exc)
        if self.recorder.ambient is not None:
            try:
                self.store.write_json(
                    AMBIENT_FILE, ambient_state(self.recorder.ambient, time.time())
                )
            except OSError as exc:
                self._error_log.warning("baro not saved to %s: %s", self.store.directory, exc)

    def relearn(self) -> None:
        """Forget the baseline trims (after a repair): the next samples are a new learning
        phase, during which the air-path monitors do not run."""
        self.recorder.relearn()
