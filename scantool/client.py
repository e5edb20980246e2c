"""The OBD-II client on the bus: ISO 15765-4 11-bit addressing over ISO-TP (can-isotp).

A functional request goes to 0x7DF; every emissions ECU may answer, each on its own
response ID 0x7E8-0x7EF. The client keeps one can-isotp stack per response ID, all reading
through one python-can Notifier, so that several ECUs answering at once are reassembled
side by side; a stack sends its flow control on the matching physical request ID
(0x7E0 + k), as real scan tools do. Physical requests go to one ECU through its stack.

This module only moves bytes; :mod:`scantool.decoders` gives them meaning.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from types import TracebackType

import can
import isotp

from scantool.decoders import NegativeResponse, answers_request, negative_response

__all__ = [
    "FUNCTIONAL_REQUEST_ID",
    "RESPONSE_IDS",
    "P2_CAN_S",
    "P2_STAR_CAN_S",
    "DEFAULT_TIMEOUT_S",
    "BusWriteError",
    "EcuAnswer",
    "ObdClient",
    "request_id_of",
    "bus_description",
]

log = logging.getLogger(__name__)

FUNCTIONAL_REQUEST_ID = 0x7DF
RESPONSE_IDS = tuple(range(0x7E8, 0x7F0))
P2_CAN_S = 0.050
"""ISO 15765-4: an ECU answers within 50 ms of the request."""
P2_STAR_CAN_S = 5.0
"""ISO 15765-4: after NRC 0x78 (response pending) the answer may take up to 5 s."""
DEFAULT_TIMEOUT_S = 0.2
"""Default wait for answers: P2CAN plus margin for a tester on a non-real-time OS."""
MULTI_FRAME_GRACE_S = 1.0
"""How long an answer already being received (first frame seen) may take to complete; the
ISO-TP N_Cr timeout of the stacks is the same 1000 ms."""
POLL_INTERVAL_S = 0.001
SEND_TIMEOUT_S = 1.0


class BusWriteError(RuntimeError):
    """A request that could not be put on the bus."""


def request_id_of(response_id: int) -> int:
    """The physical request ID of the ECU that answers on ``response_id`` (0x7E8 -> 0x7E0)."""
    return response_id - 8


def bus_description(bus: can.BusABC) -> str:
    return str(getattr(bus, "channel_info", None) or bus)


@dataclass(frozen=True)
class EcuAnswer:
    """One complete answer of one ECU, identified by its response CAN ID."""

    ecu_id: int
    payload: bytes

    @property
    def negative(self) -> NegativeResponse | None:
        return negative_response(self.payload)


def _stack_params(padding: int) -> dict[str, object]:
    return {
        "tx_data_min_length": 8,  # ISO 15765-4: every frame 8 bytes on the wire
        "tx_padding": padding,
        "stmin": 0,
        "blocksize": 0,  # let the ECU send all consecutive frames after one flow control
        "rx_consecutive_frame_timeout": int(MULTI_FRAME_GRACE_S * 1000),
        # send() returns once the request is on the bus, so the answer window starts there
        # (on a loaded tester the stack's thread may take a while to transmit it).
        "blocking_send": True,
    }


class ObdClient:
    """Send OBD requests and collect every ECU's answer within the response window.

    ``timeout`` is the window after a request: a functional request always waits it out
    (any number of ECUs may answer), a physical one returns on its ECU's answer. An answer
    whose first frame arrived in the window is waited for until it completes.
    """

    def __init__(
        self,
        bus: can.BusABC,
        *,
        timeout: float = DEFAULT_TIMEOUT_S,
        padding: int = 0xAA,
        notifier: can.Notifier | None = None,
        response_ids: tuple[int, ...] = RESPONSE_IDS,
    ) -> None:
        if timeout <= 0:
            raise ValueError(f"timeout must be positive, got {timeout}")
        self.bus = bus
        self.timeout = timeout
        self._own_notifier = notifier is None
        self._notifier = notifier
        self._lock = threading.Lock()
        self._params = _stack_params(padding)
        self._response_ids = response_ids
        self._stacks: dict[int, isotp.NotifierBasedCanStack] = {}
        self._functional: isotp.NotifierBasedCanStack | None = None
        self.isotp_errors = 0
        self.late_answers = 0
        """Answers dropped because they answered an earlier request (decoders.answers_request)."""

    # -- lifecycle ----------------------------------------------------------------------

    def start(self) -> ObdClient:
        if self._notifier is None:
            self._notifier = can.Notifier(self.bus, [], timeout=0.05)
        notifier = self._notifier
        for response_id in self._response_ids:
            address = isotp.Address(
                isotp.AddressingMode.Normal_11bits,
                txid=request_id_of(response_id),
                rxid=response_id,
            )
            stack = isotp.NotifierBasedCanStack(
                self.bus,
                notifier,
                address=address,
                params=self._params,
                error_handler=self._on_isotp_error,
            )
            stack.start()
            self._stacks[response_id] = stack
        # The functional request is one single frame on 0x7DF; its stack only transmits
        # (11-bit normal addressing has one rx ID per stack, so it listens on its own ID).
        functional = isotp.AsymmetricAddress(
            tx_addr=isotp.Address(
                isotp.AddressingMode.Normal_11bits, txid=FUNCTIONAL_REQUEST_ID, tx_only=True
            ),
            rx_addr=isotp.Address(
                isotp.AddressingMode.Normal_11bits, rxid=FUNCTIONAL_REQUEST_ID, rx_only=True
            ),
        )
        self._functional = isotp.NotifierBasedCanStack(
            self.bus,
            notifier,
            address=functional,
            params=self._params,
            error_handler=self._on_isotp_error,
        )
        self._functional.start()
        return self

    def stop(self) -> None:
        for stack in self._stacks.values():
            stack.stop()
        self._stacks.clear()
        if self._functional is not None:
            self._functional.stop()
            self._functional = None
        if self._own_notifier and self._notifier is not None:
            self._notifier.stop()
            self._notifier = None

    def __enter__(self) -> ObdClient:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    def _on_isotp_error(self, error: Exception) -> None:
        # Other testers' traffic and broken frames land here; count, never stop.
        self.isotp_errors += 1
        log.debug("ISO-TP: %s", error)

    # -- requests -----------------------------------------------------------------------

    @property
    def bus_name(self) -> str:
        return bus_description(self.bus)

    def request(
        self,
        payload: bytes,
        ecu: int | None = None,
        *,
        timeout: float | None = None,
        enough: Callable[[list[EcuAnswer]], bool] | None = None,
    ) -> list[EcuAnswer]:
        """Send ``payload`` functionally (``ecu`` None) or to the ECU answering on ``ecu``
        (e.g. 0x7E8) and return the answers, in order of arrival; empty if none came.

        ``timeout`` replaces the client's window for this request; ``enough`` ends the
        window early once it holds for the answers so far (an ELM327's response count).
        NRC 0x78 (response pending) is not returned: the client keeps waiting for that
        ECU's real answer for up to P2*CAN.
        """
        window = self.timeout if timeout is None else timeout
        if window <= 0:
            raise ValueError(f"timeout must be positive, got {window}")
        if not self._stacks or self._functional is None:
            raise RuntimeError("ObdClient used before start()")
        if ecu is not None and ecu not in self._stacks:
            raise ValueError(f"no ECU answers on 0x{ecu:03X}: response IDs are 0x7E8-0x7EF")
        with self._lock:
            self._drain()
            stack = self._functional if ecu is None else self._stacks[ecu]
            try:
                stack.send(bytes(payload), send_timeout=SEND_TIMEOUT_S)
            except isotp.BlockingSendFailure as exc:
                raise BusWriteError(
                    f"request {bytes(payload).hex(' ')} not sent on {self.bus_name}: {exc}"
                ) from exc
            if ecu is None:
                return self._collect(self._stacks, bytes(payload), window, enough)
            return self._collect({ecu: self._stacks[ecu]}, bytes(payload), window, enough or bool)

    def _drain(self) -> None:
        """Drop late answers to an earlier request, so they are not taken for this one."""
        for stack in (*self._stacks.values(), self._functional):
            while stack is not None and stack.available():
                stack.recv()

    def _collect(
        self,
        stacks: dict[int, isotp.NotifierBasedCanStack],
        request: bytes,
        window: float,
        enough: Callable[[list[EcuAnswer]], bool] | None,
    ) -> list[EcuAnswer]:
        start = time.monotonic()
        deadlines = dict.fromkeys(stacks, start + window)
        answers: list[EcuAnswer] = []
        while True:
            now = time.monotonic()
            for ecu_id, stack in stacks.items():
                while (data := stack.recv()) is not None:
                    answer = EcuAnswer(ecu_id, bytes(data))
                    if not answers_request(request, answer.payload):
                        # late answer to an earlier request, which timed out
                        self.late_answers += 1
                        log.info(
                            "0x%03X: dropped %s, not an answer to %s",
                            ecu_id,
                            answer.payload.hex(" "),
                            request.hex(" "),
                        )
                        continue
                    nrc = answer.negative
                    if nrc is not None and nrc.pending:
                        deadlines[ecu_id] = now + P2_STAR_CAN_S
                        continue
                    answers.append(answer)
                # A multi-frame answer under way keeps its ECU's window open, up to a cap.
                if stack.rx_state != isotp.TransportLayer.RxState.IDLE:
                    cap = start + window + MULTI_FRAME_GRACE_S
                    deadlines[ecu_id] = min(max(deadlines[ecu_id], now + 0.01), cap)
            if enough is not None and answers and enough(answers):
                return answers
            if now >= max(deadlines.values()):
                return answers
            time.sleep(POLL_INTERVAL_S)
