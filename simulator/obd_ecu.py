"""The simulated car's engine ECU on OBD-II: answers mode 01 requests from the engine's state.

A real car's engine ECU gives its sensor values only when asked (OBD-II mode 01 PIDs, ISO
15765-4 on CAN), not as this project's broadcast frames. ``engine-sim run --obd-ecu`` plays it:
:class:`EngineEcu` answers on the engine ECU's addresses, physical 0x7E0 and functional 0x7DF
-> 0x7E8, over ISO-TP (can-isotp), from the measurement of the simulation's latest tick
(:attr:`simulator.broadcast.SensorBroadcaster.latest`: the values its frames carry, noise
included), after a configurable answer time (production ECUs answer in 5-50 ms; P2CAN is
50 ms).

Served: the support bitmaps 0x00/0x20/0x40 and the live PIDs of :mod:`dbc.obd_pids` (engine
speed, MAP, intake air temperature, throttle position, and barometric pressure / ambient air
temperature where the engine measures them), up to six in one request as ISO 15031-5 allows.
Anything else is ``7F SID 11`` (service) or ``7F 01 12`` (no PID asked is supported) on
physical addressing, and silence on functional addressing, as ECUs do.

Limitation: the flow control of a multi-frame answer to a *functional* request is expected on
0x7DF (the Linux isotp socket's way); a tester that sends it on 0x7E0 gets the first frame
only. The service polls physically, where this does not arise.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import can
import isotp

from dbc.obd_pids import (
    LIVE_PID_SCALINGS,
    MAX_PIDS_PER_REQUEST,
    MODE_01,
    PID_AMBIENT_AIR_TEMPERATURE,
    PID_BAROMETRIC_PRESSURE,
    PID_ENGINE_SPEED,
    PID_INTAKE_AIR_TEMPERATURE,
    PID_MANIFOLD_PRESSURE,
    PID_THROTTLE_POSITION,
    THROTTLE_FULL_TRAVEL_DEG,
    is_bitmap_pid,
    support_bitmap,
)
from simulator.simulation import Measurement

__all__ = [
    "ENGINE_ECU_REQUEST_ID",
    "ENGINE_ECU_RESPONSE_ID",
    "FUNCTIONAL_REQUEST_ID",
    "DEFAULT_ANSWER_TIME_S",
    "ECU_PIDS",
    "EcuCounters",
    "EngineEcu",
    "mode01_answer",
]

log = logging.getLogger(__name__)

ENGINE_ECU_REQUEST_ID = 0x7E0
ENGINE_ECU_RESPONSE_ID = 0x7E8
FUNCTIONAL_REQUEST_ID = 0x7DF
DEFAULT_ANSWER_TIME_S = 0.010
"""10 ms: within the 5-50 ms that production engine ECUs take (P2CAN is 50 ms)."""

SERVICE_NOT_SUPPORTED = 0x11
SUBFUNCTION_NOT_SUPPORTED = 0x12

_KELVIN_AT_0_DEGC = 273.15

ECU_PIDS: dict[int, Callable[[Measurement], float]] = {
    PID_ENGINE_SPEED: lambda m: m.engine_speed_krpm * 1000.0,
    PID_MANIFOLD_PRESSURE: lambda m: m.manifold_pressure_bar * 100.0,
    PID_INTAKE_AIR_TEMPERATURE: lambda m: m.manifold_temperature_k - _KELVIN_AT_0_DEGC,
    PID_THROTTLE_POSITION: lambda m: m.throttle_deg / THROTTLE_FULL_TRAVEL_DEG * 100.0,
    PID_BAROMETRIC_PRESSURE: lambda m: m.barometric_pressure_bar * 100.0,
    PID_AMBIENT_AIR_TEMPERATURE: lambda m: m.ambient_temperature_k - _KELVIN_AT_0_DEGC,
}
"""The live PIDs the ECU can serve, each the measurement's value in the PID's J1979 unit."""


def mode01_answer(
    request: bytes, measurement: Measurement | None, supported: frozenset[int], functional: bool
) -> bytes | None:
    """The answer to one request (pure): ``41 PID data ...``, a negative answer, or None (no
    answer: functional addressing of something not supported, or no measurement yet)."""
    if not request:
        return None
    if request[0] != MODE_01:
        return None if functional else bytes((0x7F, request[0], SERVICE_NOT_SUPPORTED))
    pids = request[1:]
    out = bytearray((MODE_01 + 0x40,))
    if 1 <= len(pids) <= MAX_PIDS_PER_REQUEST:
        for pid in pids:
            if is_bitmap_pid(pid):
                if any(p > pid for p in supported):
                    out += bytes((pid,)) + support_bitmap(pid, supported)
            elif pid in supported and measurement is not None:
                value = ECU_PIDS[pid](measurement)
                if math.isfinite(value):  # an ambient sensor the engine does not have: left out
                    out += bytes((pid,)) + LIVE_PID_SCALINGS[pid].encode(value)
    if len(out) > 1:
        return bytes(out)
    return None if functional else bytes((0x7F, MODE_01, SUBFUNCTION_NOT_SUPPORTED))


@dataclass
class EcuCounters:
    requests: int = 0
    answers: int = 0
    isotp_errors: int = 0


class EngineEcu:
    """Answer OBD-II mode 01 on 0x7E0/0x7DF -> 0x7E8 from ``measurement()`` (the latest one).

    :meth:`start` / :meth:`stop` may be called again: a stopped ECU is a car that has stopped
    answering (its requests go unanswered), a started one answers again.
    """

    def __init__(
        self,
        bus: can.BusABC,
        measurement: Callable[[], Measurement | None],
        *,
        answer_time_s: float = DEFAULT_ANSWER_TIME_S,
        pids: Iterable[int] = tuple(ECU_PIDS),
        padding: int = 0xAA,
    ) -> None:
        if not (math.isfinite(answer_time_s) and 0.0 <= answer_time_s <= 1.0):
            raise ValueError(f"answer time {answer_time_s!r} s must be within 0-1 s")
        unknown = set(pids) - set(ECU_PIDS)
        if unknown:
            raise ValueError(
                f"PID(s) {', '.join(f'0x{p:02X}' for p in sorted(unknown))} not served "
                f"(served: {', '.join(f'0x{p:02X}' for p in ECU_PIDS)})"
            )
        self.bus = bus
        self.measurement = measurement
        self.answer_time_s = answer_time_s
        self.supported = frozenset(pids)
        self.padding = padding
        self.counters = EcuCounters()
        self._notifier: can.Notifier | None = None
        self._stacks: list[tuple[isotp.NotifierBasedCanStack, bool]] = []
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()

    @property
    def running(self) -> bool:
        return self._notifier is not None

    def start(self) -> None:
        if self._notifier is not None:
            return
        self._stop.clear()
        self._notifier = can.Notifier(self.bus, [], timeout=0.05)
        params = {
            "tx_data_length": 8,
            "tx_data_min_length": 8,
            "tx_padding": self.padding,
            "stmin": 0,
            "blocksize": 0,
        }
        for request_id, functional in (
            (ENGINE_ECU_REQUEST_ID, False),
            (FUNCTIONAL_REQUEST_ID, True),
        ):
            stack = isotp.NotifierBasedCanStack(
                self.bus,
                self._notifier,
                address=isotp.Address(
                    isotp.AddressingMode.Normal_11bits,
                    txid=ENGINE_ECU_RESPONSE_ID,
                    rxid=request_id,
                ),
                error_handler=self._on_error,
                params=params,
            )
            stack.start()
            self._stacks.append((stack, functional))
            thread = threading.Thread(
                target=self._serve,
                args=(stack, functional),
                name=f"engine-ecu-0x{request_id:03X}",
                daemon=True,
            )
            thread.start()
            self._threads.append(thread)
        log.info(
            "engine ECU: OBD-II mode 01 on 0x%03X/0x%03X -> 0x%03X, PIDs %s, answer time %g ms",
            ENGINE_ECU_REQUEST_ID,
            FUNCTIONAL_REQUEST_ID,
            ENGINE_ECU_RESPONSE_ID,
            " ".join(f"{p:02X}" for p in sorted(self.supported)),
            self.answer_time_s * 1000.0,
        )

    def stop(self) -> None:
        self._stop.set()
        for thread in self._threads:
            thread.join(2.0)
        self._threads.clear()
        for stack, _ in self._stacks:
            with contextlib.suppress(Exception):
                stack.stop()
        self._stacks.clear()
        if self._notifier is not None:
            self._notifier.stop()
            self._notifier = None

    def _serve(self, stack: isotp.NotifierBasedCanStack, functional: bool) -> None:
        while not self._stop.is_set():
            request = stack.recv(block=True, timeout=0.05)
            if request is None:
                continue
            self.counters.requests += 1
            answer = mode01_answer(bytes(request), self.measurement(), self.supported, functional)
            if answer is None:
                continue
            if self.answer_time_s > 0 and self._stop.wait(self.answer_time_s):
                return
            stack.send(answer)
            self.counters.answers += 1

    def _on_error(self, error: Exception) -> None:
        self.counters.isotp_errors += 1
        log.debug("engine ECU: ISO-TP error: %s", error)
