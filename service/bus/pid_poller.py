"""Poll a car's engine ECU for the air path's PIDs over ISO-TP on CAN (``fdi-service run
--poll``): the I/O side of service/bus/polled_pids.py.

One thread: read the ECU's support bitmaps (0x00, 0x20, 0x40) to learn whether it has the
ambient PIDs 0x33 / 0x46, then ask all the PIDs in one multi-PID mode 01 request (``01 11 0B 0F
0C [33] [46]``, physical 0x7E0 -> 0x7E8, can-isotp on the service's Notifier) and the next as
soon as the answer is in (or after ``interval_s``): the highest rate the ECU answers. Each
answer's inputs go to ``on_inputs(t_s, inputs)`` stamped with ``clock()`` at its arrival (the
receiver's clock, as a real bus interface stamps frames). A request without an answer within
``answer_timeout_s`` is counted and asked again; the service's wall-clock watchdog, fed only
by answers, makes a silent ECU lost communication (U0100), and its answers bring it back.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import can
import isotp

from dbc.obd_pids import Mode01Error, bitmap_pids_for, mode01_request, split_mode01_response
from service.bus.frames_rx import RateLimitedLog
from service.bus.polled_pids import AMBIENT_PIDS, PollPlan, PollPlanError, plan_poll, supported_pids

__all__ = [
    "ENGINE_ECU_REQUEST_ID",
    "ENGINE_ECU_RESPONSE_ID",
    "PollCounters",
    "CanPidPoller",
    "OnInputs",
]

log = logging.getLogger(__name__)

ENGINE_ECU_REQUEST_ID = 0x7E0
ENGINE_ECU_RESPONSE_ID = 0x7E8

_ISOTP_LOGGER = f"{__name__}.isotp"
# can-isotp logs every protocol error as a warning itself; the poller reports them instead,
# rate-limited (a car that stops answering in the middle of an answer is one of them).
logging.getLogger(_ISOTP_LOGGER).setLevel(logging.ERROR)

OnInputs = Callable[[float, Mapping[str, float]], None]
"""Called with (stamp, inputs in classifier units) for each answer."""


@dataclass
class PollCounters:
    """What the poller met (monotonic since start; plain ints updated by its thread)."""

    requests: int = 0
    answers: int = 0
    timeouts: int = 0
    bad_answers: int = 0
    started_s: float = field(default_factory=time.monotonic)

    def rate_hz(self, now_s: float | None = None) -> float:
        """Answers per second since start."""
        elapsed = (time.monotonic() if now_s is None else now_s) - self.started_s
        return self.answers / elapsed if elapsed > 0 else 0.0


class CanPidPoller:
    """Poll the engine ECU at ``request_id`` (answers on ``request_id + 8``) over ISO-TP."""

    def __init__(
        self,
        bus: can.BusABC,
        notifier: can.Notifier,
        on_inputs: OnInputs,
        *,
        request_id: int = ENGINE_ECU_REQUEST_ID,
        answer_timeout_s: float = 0.1,
        interval_s: float = 0.0,
        throttle_full_travel_deg: float | None = None,
        clock: Callable[[], float] = time.time,
        padding: int = 0xAA,
    ) -> None:
        self.bus = bus
        self.notifier = notifier
        self.on_inputs = on_inputs
        self.request_id = request_id
        self.response_id = request_id + 8
        self.answer_timeout_s = answer_timeout_s
        self.interval_s = interval_s
        self.throttle_full_travel_deg = throttle_full_travel_deg
        self.clock = clock
        self.padding = padding
        self.counters = PollCounters()
        self.plan: PollPlan | None = None
        self._stack: isotp.NotifierBasedCanStack | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._log = RateLimitedLog(log)

    def describe(self) -> str:
        return f"CAN, engine ECU 0x{self.request_id:03X} -> 0x{self.response_id:03X}"

    @property
    def listened_ids(self) -> tuple[int, ...]:
        return (self.response_id,)

    def start(self) -> None:
        self._stop.clear()
        self.counters = PollCounters()
        self._stack = isotp.NotifierBasedCanStack(
            self.bus,
            self.notifier,
            address=isotp.Address(
                isotp.AddressingMode.Normal_11bits, txid=self.request_id, rxid=self.response_id
            ),
            error_handler=lambda exc: self._log.warning("ISO-TP from the engine ECU: %s", exc),
            params={
                "tx_data_length": 8,
                "tx_data_min_length": 8,
                "tx_padding": self.padding,
                "stmin": 0,
                "blocksize": 0,
                "rx_consecutive_frame_timeout": max(100, int(self.answer_timeout_s * 1000)),
                "logger_name": _ISOTP_LOGGER,
            },
        )
        self._stack.start()
        self._thread = threading.Thread(target=self._run, name="fdi-poll-can", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None
        if self._stack is not None:
            with contextlib.suppress(Exception):
                self._stack.stop()
            self._stack = None

    # --- the poll loop ---------------------------------------------------------------------

    def _ask(self, request: bytes) -> bytes | None:
        stack = self._stack
        assert stack is not None
        while stack.available():  # a late answer to an earlier request
            stack.recv()
        self.counters.requests += 1
        stack.send(request)
        answer = stack.recv(block=True, timeout=self.answer_timeout_s)
        if answer is None:
            self.counters.timeouts += 1
            return None
        return bytes(answer)

    def _read_plan(self) -> PollPlan | None:
        """Read the bitmaps; None while the ECU does not answer (asked again later)."""
        bitmaps: dict[int, bytes] = {}
        wanted = bitmap_pids_for([*AMBIENT_PIDS])
        for base in wanted:
            if base and base not in supported_pids(bitmaps):
                break  # the previous bitmap says the next range is not supported
            answer = self._ask(mode01_request([base]))
            if answer is None:
                return None
            try:
                bitmaps.update(split_mode01_response(answer, [base]))
            except Mode01Error as exc:
                if base == 0:
                    self._log.warning("engine ECU: bitmap 0x00 not read: %s", exc)
                    return None
                break
        plan = plan_poll(
            supported_pids(bitmaps), throttle_full_travel_deg=self.throttle_full_travel_deg
        )
        log.info("polling the engine ECU (%s): %s", self.describe(), plan.describe())
        return plan

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                if self.plan is None:
                    self.plan = self._read_plan()
                    if self.plan is None:
                        self._stop.wait(self.answer_timeout_s)
                    continue
                self._poll_once(self.plan)
            except PollPlanError as exc:
                log.error("%s; asking again in 5 s", exc)
                self._stop.wait(5.0)
            except Exception:
                log.exception("polling failed; carrying on")
                self._stop.wait(0.1)
            if self.interval_s > 0:
                self._stop.wait(self.interval_s)

    def _poll_once(self, plan: PollPlan) -> None:
        answer = self._ask(mode01_request(plan.pids))
        if answer is None:
            return
        t_s = self.clock()
        try:
            inputs = plan.inputs(answer)
        except Mode01Error as exc:
            self.counters.bad_answers += 1
            self._log.warning("engine ECU answer not used: %s", exc)
            return
        self.counters.answers += 1
        self.on_inputs(t_s, inputs)
