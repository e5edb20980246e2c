"""Broadcast the engine's sensor frames of ``dbc/engine.dbc`` on a CAN bus.

Two layers, as the rest of the project keeps them:

- pure: :class:`FrameSchedule` says which cyclic frames are due at a simulated time (from the
  DBC's ``GenMsgCycleTime``, in whole milliseconds so that no float drift creeps in over a long
  run), and :class:`SensorFrameEncoder` turns a :class:`~simulator.simulation.Measurement` into
  the payloads of those frames with their alive counters and checksums (via
  :class:`dbc.codec.FrameCodec`);
- I/O: :class:`SensorBroadcaster` advances an :class:`~simulator.simulation.EngineSimulation`
  from tick to tick and sends the due frames on a python-can bus, either paced against the
  wall clock with a speed factor (:meth:`~SensorBroadcaster.run`, :meth:`~SensorBroadcaster.start`)
  or as fast as possible in simulated time (:meth:`~SensorBroadcaster.run_until`).

Every frame sent carries ``msg.timestamp = timestamp_origin_s + t_s`` with ``t_s`` the
simulated time of its tick; a python-can ``virtual`` bus opened with
``preserve_timestamps=True`` hands that stamp to its receivers unchanged.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, TypeVar

import can
import cantools

from dbc import load_engine_database
from dbc.codec import COUNTER_MODULO, FrameCodec
from dbc.states import AnyFault, Fault, UntrainedFamily, UntrainedFault
from infra.reopening_bus import BusLostError

if TYPE_CHECKING:
    from simulator.simulation import EngineSimulation, Measurement

_F = TypeVar("_F", Fault, UntrainedFault)

__all__ = [
    "ENGINE_NODE",
    "SIGNAL_SOURCES",
    "SignalSource",
    "CyclicFrame",
    "cyclic_frames",
    "FrameSchedule",
    "sensor_signals",
    "SensorFrameEncoder",
    "SensorBroadcaster",
    "describe_fault",
    "frame_cycles_ms",
]

log = logging.getLogger(__name__)

ENGINE_NODE = "ENGINE"
"""The DBC node whose frames the simulator sends."""


def describe_fault(fault: AnyFault) -> str:
    """``leak 0.1 (+10.0 %) from t=20.000 s`` (``, reached over 600 s`` if it grows); a TPS
    offset in deg (``tps +2 deg (+2.2 % of the travel)``)."""
    if isinstance(fault, UntrainedFault) and fault.family is UntrainedFamily.TPS_OFFSET:
        size = f"{fault.magnitude:+g} deg ({fault.size_percent:+.1f} % of the travel)"
    else:
        size = f"{fault.magnitude:g} ({fault.size_percent:+.1f} %)"
    text = f"{fault.family.value} {size} from t={fault.onset_s:.3f} s"
    return f"{text}, reached over {fault.ramp_s:g} s" if fault.ramp_s > 0.0 else text


@dataclass(frozen=True)
class SignalSource:
    """Where a DBC signal's physical value comes from in a measurement."""

    attribute: str
    unit: str
    scale: float = 1.0  # measurement unit -> DBC unit


SIGNAL_SOURCES: Mapping[str, SignalSource] = {
    "EngineSpeed": SignalSource("engine_speed_krpm", "rpm", 1000.0),
    "ThrottleAngle": SignalSource("throttle_deg", "deg"),
    "ManifoldPressure": SignalSource("manifold_pressure_bar", "bar"),
    "ManifoldTemperature": SignalSource("manifold_temperature_k", "K"),
    "BaroPressure": SignalSource("barometric_pressure_bar", "bar"),
    "AmbientTemperature": SignalSource("ambient_temperature_k", "K"),
}
"""The DBC's sensor signals and the :class:`Measurement` fields that feed them (the four
air-path signals of the classifier, then the two ambient sensors of frame 0x122)."""


def sensor_signals(measurement: Measurement) -> dict[str, float]:
    """Physical values of every sensor signal of the DBC, in the DBC's units."""
    return {
        name: float(getattr(measurement, source.attribute)) * source.scale
        for name, source in SIGNAL_SOURCES.items()
    }


@dataclass(frozen=True)
class CyclicFrame:
    """A frame sent every ``cycle_ms`` milliseconds of simulated time, from t = 0 on."""

    name: str
    frame_id: int
    cycle_ms: int

    def due(self, t_ms: int) -> bool:
        return t_ms % self.cycle_ms == 0


def cyclic_frames(
    database: cantools.database.can.Database, sender: str = ENGINE_NODE
) -> tuple[CyclicFrame, ...]:
    """The frames ``sender`` sends cyclically, by their ``GenMsgCycleTime``, in frame-ID order.

    Raises ``ValueError`` when the sender has none, or when one of its frames carries a signal
    that no measurement feeds (the DBC and :data:`SIGNAL_SOURCES` disagree).
    """
    frames = []
    for message in sorted(database.messages, key=lambda m: m.frame_id):
        if sender not in message.senders or not message.cycle_time:
            continue
        for signal in message.signals:
            if signal.name.endswith(("_Checksum", "_AliveCounter")):
                continue
            source = SIGNAL_SOURCES.get(signal.name)
            if source is None:
                raise ValueError(f"{message.name}.{signal.name}: no measurement feeds it")
            if signal.unit != source.unit:
                raise ValueError(
                    f"{message.name}.{signal.name}: unit {signal.unit!r} in the DBC, "
                    f"expected {source.unit!r}"
                )
        frames.append(CyclicFrame(message.name, message.frame_id, int(message.cycle_time)))
    if not frames:
        raise ValueError(f"the database has no cyclic frames sent by {sender}")
    return tuple(frames)


def frame_cycles_ms(database: cantools.database.can.Database | None = None) -> dict[str, int]:
    """Per measurement column, the cycle time [ms] of the DBC frame that carries it: the four
    of :attr:`Measurement.COLUMNS` (an error if one is missing), then the ambient ones the
    database carries."""
    database = database or load_engine_database()
    cycles: dict[str, int] = {}
    for frame in cyclic_frames(database):
        for signal in database.get_message_by_name(frame.name).signals:
            source = SIGNAL_SOURCES.get(signal.name)
            if source is not None:
                cycles[source.attribute] = frame.cycle_ms
    from simulator.simulation import Measurement

    missing = [c for c in Measurement.COLUMNS if c not in cycles]
    if missing:
        raise ValueError(f"no DBC frame carries {missing}")
    return cycles


@dataclass(frozen=True)
class FrameSchedule:
    """Which cyclic frames are due at which simulated time.

    Time advances in ticks of the greatest common divisor of the cycle times (10 ms for
    ``engine.dbc``); a frame of cycle C is due at every multiple of C, starting at 0.
    """

    frames: tuple[CyclicFrame, ...]

    def __post_init__(self) -> None:
        if not self.frames:
            raise ValueError("a schedule needs at least one frame")
        for frame in self.frames:
            if frame.cycle_ms <= 0:
                raise ValueError(f"{frame.name}: cycle time {frame.cycle_ms} ms must be > 0")

    @classmethod
    def from_database(
        cls, database: cantools.database.can.Database, sender: str = ENGINE_NODE
    ) -> FrameSchedule:
        return cls(cyclic_frames(database, sender))

    @property
    def tick_ms(self) -> int:
        return math.gcd(*(frame.cycle_ms for frame in self.frames))

    def due_at(self, t_ms: int) -> tuple[CyclicFrame, ...]:
        """The frames due at ``t_ms`` (none between ticks)."""
        return tuple(frame for frame in self.frames if frame.due(t_ms))

    def first_tick_at_or_after(self, t_ms: float) -> int:
        tick = self.tick_ms
        return math.ceil(t_ms / tick - 1e-9) * tick

    def ticks(self, start_ms: float, end_ms: float) -> Iterator[int]:
        """The ticks in ``[start_ms, end_ms]``."""
        t_ms = self.first_tick_at_or_after(start_ms)
        while t_ms <= end_ms + 1e-9:
            yield t_ms
            t_ms += self.tick_ms


class SensorFrameEncoder:
    """Payloads of the sensor frames for one measurement, each with its own alive counter.

    The counter of a frame steps by one for every frame encoded, modulo 16, as the DBC says.
    """

    def __init__(self, codec: FrameCodec) -> None:
        self.codec = codec
        self._counters: dict[int, int] = {}

    def counter(self, frame_id: int) -> int:
        """The counter the next frame on ``frame_id`` will carry."""
        return self._counters.get(frame_id, 0)

    def encode(self, frame: CyclicFrame, signals: Mapping[str, float]) -> bytes:
        counter = self.counter(frame.frame_id)
        payload = self.codec.encode(frame.frame_id, signals, counter)
        self._counters[frame.frame_id] = (counter + 1) % COUNTER_MODULO
        return payload


class SensorBroadcaster:
    """Drive an engine simulation and send its sensor frames on a python-can bus.

    The simulation is advanced to each tick of the schedule, measured once (so the frames of a
    tick agree, and noise is drawn once per tick), and every frame due at that tick is sent.
    Thread-safe: :meth:`inject_fault` may be called while :meth:`start`'s thread runs.
    A send that the bus refuses is counted in :attr:`send_errors` and logged, not raised.
    """

    def __init__(
        self,
        bus: can.BusABC,
        simulation: EngineSimulation,
        *,
        codec: FrameCodec | None = None,
        speed: float = 1.0,
        timestamp_origin_s: float = 0.0,
        clock: Callable[[], float] = time.monotonic,
        recorders: Sequence[can.Listener] = (),
        send_frames: bool = True,
    ) -> None:
        if not (speed > 0):
            raise ValueError(f"speed {speed!r} must be > 0 (inf: as fast as possible)")
        self.bus = bus
        self.simulation = simulation
        self.codec = codec or FrameCodec(load_engine_database())
        self.schedule = FrameSchedule.from_database(self.codec.database)
        self.encoder = SensorFrameEncoder(self.codec)
        self.speed = speed
        self.timestamp_origin_s = timestamp_origin_s
        self._clock = clock
        self.recorders = tuple(recorders)
        """Listeners (python-can's ``can.Logger``, say) handed every frame put on the bus."""
        self.send_frames = send_frames
        """False: the engine runs and is measured at every tick, but its frames stay off the
        bus (a car whose values are only polled: simulator/obd_ecu.py reads :attr:`latest`)."""
        self.latest: Measurement | None = None
        """The measurement of the last tick (what the frames of that tick carry)."""
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._next_tick_ms = self.schedule.first_tick_at_or_after(simulation.t_s * 1000.0)
        self._announced: set[AnyFault] = set()
        self.frames_sent = 0
        self.send_errors = 0
        self.max_lag_s = 0.0
        """Largest delay of a paced tick behind its wall-clock deadline."""

    # -- simulated time ---------------------------------------------------------------------

    @property
    def t_s(self) -> float:
        """Simulated time of the last tick sent (the simulation's own time)."""
        return self.simulation.t_s

    @property
    def next_tick_s(self) -> float:
        return self._next_tick_ms / 1000.0

    def step(self) -> list[can.Message]:
        """Advance to the next tick, send the frames due there, and return them."""
        with self._lock:
            t_ms = self._next_tick_ms
            t_s = t_ms / 1000.0
            self.simulation.advance_to(t_s)
            self._announce_faults()
            self.latest = self.simulation.measure()
            if not self.send_frames:
                self._next_tick_ms = t_ms + self.schedule.tick_ms
                return []
            signals = sensor_signals(self.latest)
            messages = [
                can.Message(
                    timestamp=self.timestamp_origin_s + t_s,
                    arbitration_id=frame.frame_id,
                    is_extended_id=False,
                    data=self.encoder.encode(frame, signals),
                )
                for frame in self.schedule.due_at(t_ms)
            ]
            self._next_tick_ms = t_ms + self.schedule.tick_ms
        for message in messages:
            self._send(message)
        return messages

    def run_until(self, t_s: float) -> int:
        """Send every tick up to and including ``t_s`` as fast as possible; frames sent."""
        sent_before = self.frames_sent
        while self.next_tick_s <= t_s + 1e-9:
            self.step()
        return self.frames_sent - sent_before

    # -- paced against the wall clock -------------------------------------------------------

    def run(self, duration_s: float | None = None) -> None:
        """Send in real time divided by :attr:`speed` until :meth:`stop` or ``duration_s``.

        ``duration_s`` counts simulated seconds from the current simulated time. A tick that
        falls behind its deadline is sent at once (no frame is skipped), and the lag kept in
        :attr:`max_lag_s`.
        """
        end_s = math.inf if duration_s is None else self.t_s + duration_s
        sim_origin_s = self.next_tick_s
        wall_origin_s = self._clock()
        log.info(
            "broadcasting from t=%.3f s %s%s",
            sim_origin_s,
            "unpaced" if math.isinf(self.speed) else f"at {self.speed:g}x real time",
            "" if duration_s is None else f" for {duration_s:g} s",
        )
        while not self._stop.is_set() and self.next_tick_s <= end_s + 1e-9:
            if math.isinf(self.speed):
                self.step()
                continue
            deadline_s = wall_origin_s + (self.next_tick_s - sim_origin_s) / self.speed
            wait_s = deadline_s - self._clock()
            if wait_s > 0:
                if self._stop.wait(wait_s):
                    break
            else:
                self.max_lag_s = max(self.max_lag_s, -wait_s)
            self.step()
        log.info(
            "stopped at t=%.3f s: %d frames sent, %d send errors",
            self.t_s,
            self.frames_sent,
            self.send_errors,
        )

    def start(self, duration_s: float | None = None) -> None:
        """Run :meth:`run` in a daemon thread."""
        if self._thread is not None and self._thread.is_alive():
            raise RuntimeError("the broadcaster is already running")
        self._stop.clear()
        self._thread = threading.Thread(
            target=self.run, args=(duration_s,), name="engine-sim-broadcast", daemon=True
        )
        self._thread.start()

    def stop(self, timeout_s: float | None = 5.0) -> None:
        """Stop :meth:`run` (from any thread or a signal handler) and wait for its thread."""
        self._stop.set()
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout_s)

    def wait(self, timeout_s: float | None = None) -> bool:
        """Wait for :meth:`start`'s thread to end; True when it has."""
        if self._thread is None:
            return True
        self._thread.join(timeout_s)
        return not self._thread.is_alive()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # -- faults -----------------------------------------------------------------------------

    def inject_fault(self, fault: _F) -> _F:
        """Add ``fault`` to the running simulation; an onset already past means now.

        "Now" is the next tick, the first whose frames are not sent yet, so that the first
        frame after the onset carries the fault. Returns the fault as added (with its onset
        so moved if it was past).
        """
        with self._lock:
            if fault.onset_s < self.next_tick_s:
                fault = dataclasses.replace(fault, onset_s=self.next_tick_s)
            self.simulation.add_fault(fault)
            log.info("scheduled fault %s", describe_fault(fault))
        return fault

    def _announce_faults(self) -> None:
        # Log each fault once, at the first tick where the simulation reports it active.
        for fault in self.simulation.active_faults():
            if fault not in self._announced:
                self._announced.add(fault)
                log.info("t=%.3f s: fault active: %s", self.t_s, describe_fault(fault))

    # -- bus --------------------------------------------------------------------------------

    def _send(self, message: can.Message) -> None:
        try:
            self.bus.send(message)
        except BusLostError:
            self.send_errors += 1  # the loss itself was said once, by whoever reopens the bus
        except can.CanError as exc:
            self.send_errors += 1
            # A full transmit queue fails many frames in a row: log the first of each 1000.
            if self.send_errors % 1000 == 1:
                log.warning(
                    "t=%.3f s: 0x%03X not sent (%d send errors so far): %s",
                    self.t_s,
                    message.arbitration_id,
                    self.send_errors,
                    exc,
                )
        else:
            self.frames_sent += 1
            for recorder in self.recorders:
                recorder.on_message_received(message)
