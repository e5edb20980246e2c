"""The OBD-II server on ISO 15765-4 (11-bit): ISO-TP through can-isotp, answers from a handler.

Transport only; what an answer says is the pure OBD dispatcher's business (``service.obd``),
bound by the runtime into ``handler(request, functional) -> bytes | None``.

- Requests arrive on 0x7DF (functional: every emissions ECU answers, single frames only) and
  0x7E0 (physical, this ECU); responses go out on 0x7E8, every frame padded to 8 bytes. The
  physical pair is the runtime's to choose (``obd_request_id``: 0x7E1 -> 0x7E9 for a second
  ECU next to a real engine ECU).
- One :class:`isotp.TransportLayer` per request ID, since an 11-bit ``isotp.Address`` has a
  single receive ID (``physical_id``/``functional_id`` only apply to 29-bit addressing). Both
  are fed by one :class:`IsoTpRouter` listener on the service's single ``can.Notifier``, not
  by ``bus.recv`` or a listener of their own, so that the router can pass on a flow-control
  frame to whichever layer awaits one: after a functional request real scan tools send the
  flow control of a multi-frame answer on 0x7E0, others (the Linux isotp socket) on 0x7DF.
- A handler that raises is a general reject (``7F SID 10``) on physical addressing and
  silence on functional addressing; malformed ISO-TP sequences are reported by can-isotp's
  state machine to :meth:`ObdServer._on_isotp_error`, counted and logged (rate-limited), and
  the layer simply waits for the next valid frame.
- P2CAN (50 ms): the handler is pure and fast and runs in the server's own thread per
  layer, never behind the classifier. That thread runs can-isotp's state machine itself
  (:class:`_Layer`), so a request is one thread hand-off from the Notifier to its answer.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass

import can
import isotp

from service.bus.frames_rx import RateLimitedLog
from service.bus.pending import DeferredAnswer, run_deferred

__all__ = [
    "OBD_FUNCTIONAL_ID",
    "OBD_PHYSICAL_ID",
    "OBD_RESPONSE_ID",
    "ObdHandler",
    "ObdServerCounters",
    "IsoTpRouter",
    "ObdServer",
    "isotp_params",
]

log = logging.getLogger(__name__)

OBD_FUNCTIONAL_ID = 0x7DF
OBD_PHYSICAL_ID = 0x7E0
OBD_RESPONSE_ID = 0x7E8
GENERAL_REJECT = 0x10

ObdHandler = Callable[[bytes, bool], bytes | DeferredAnswer | None]
"""``handler(request, functional)``: the response payload, or None for no answer; or a
:class:`~service.bus.pending.DeferredAnswer` (UDS, NRC 0x78 while its work is slow)."""

_ISOTP_LOGGER = f"{__name__}.isotp"
# can-isotp logs every protocol error as a warning itself; the server reports them instead,
# rate-limited, so garbage on the request IDs cannot flood the log.
logging.getLogger(_ISOTP_LOGGER).setLevel(logging.ERROR)


def isotp_params(padding: int = 0xAA) -> dict[str, object]:
    """can-isotp parameters of an ISO 15765-4 ECU: 8-byte padded frames, no STmin."""
    return {
        "tx_data_length": 8,
        "tx_data_min_length": 8,
        "tx_padding": padding,
        "stmin": 0,
        "blocksize": 0,
        "max_frame_size": 4095,
        "rx_flowcontrol_timeout": 1000,
        "rx_consecutive_frame_timeout": 1000,
        "logger_name": _ISOTP_LOGGER,
    }


def _is_flow_control(data: bytes | bytearray) -> bool:
    return len(data) > 0 and data[0] >> 4 == 0x3


def _to_isotp(msg: can.Message, arbitration_id: int | None = None) -> isotp.CanMessage:
    return isotp.CanMessage(
        arbitration_id=msg.arbitration_id if arbitration_id is None else arbitration_id,
        data=bytes(msg.data),
        extended_id=msg.is_extended_id,
    )


class _Layer:
    """One ISO-TP layer for one request ID: can-isotp's state machine (``TransportLayerLogic``)
    driven by the server's thread for this ID, fed from a queue by the router.

    Not can-isotp's threaded ``TransportLayer``: that hands every frame on through a relay
    thread and its own worker thread to the thread that answers, and each answer back to the
    worker to be sent, each a thread wake-up (and a wait for the GIL) on the way of a request.
    Here the thread that answers runs the state machine itself: a request frame reaches it in
    one hand-off (router to queue), and the answer leaves in the same pass.
    """

    IDLE_WAIT_S = 0.05  # the state machine's timers (FC, CF timeouts) run at least this often

    def __init__(
        self,
        request_id: int,
        response_id: int,
        send: Callable[[can.Message], None],
        params: dict[str, object],
        on_error: Callable[[Exception], None],
    ) -> None:
        self.request_id = request_id
        self.inbox: queue.Queue[isotp.CanMessage] = queue.Queue()
        self._held: isotp.CanMessage | None = None

        def tx(frame: isotp.CanMessage) -> None:
            send(
                can.Message(
                    arbitration_id=frame.arbitration_id,
                    data=bytes(frame.data),
                    is_extended_id=False,
                )
            )

        self.stack = isotp.TransportLayerLogic(
            rxfn=self._rx,
            txfn=tx,
            address=isotp.Address(
                isotp.AddressingMode.Normal_11bits, txid=response_id, rxid=request_id
            ),
            error_handler=on_error,
            params=params,
        )

    def wait(self, stop: threading.Event) -> None:
        """Block until a frame is queued, the next consecutive frame of an answer is due, or
        the idle period has passed (then only the timers are run)."""
        if self.stack.is_tx_transmitting_cf() and not self.stack.is_rx_active():
            delay = self.stack.next_cf_delay() or 0.0  # the tester's STmin
            if delay > 0:
                stop.wait(delay)
        elif self._held is None:
            with contextlib.suppress(queue.Empty):
                self._held = self.inbox.get(timeout=self.IDLE_WAIT_S)

    def _rx(self, _timeout: float) -> isotp.CanMessage | None:
        # Never blocks: process() is called once a frame is queued (wait) and reads them all.
        if self._held is not None:
            frame, self._held = self._held, None
            return frame
        try:
            return self.inbox.get_nowait()
        except queue.Empty:
            return None


class IsoTpRouter(can.Listener):
    """Hand the frames of both request IDs to their layers; flow control to the one that waits.

    A flow-control frame goes to every layer that is transmitting (with its ID rewritten to
    that layer's own), and only when none is to the layer of its ID (which reports it as
    unexpected).
    """

    def __init__(self, layers: dict[int, _Layer]) -> None:
        self.layers = layers

    def on_message_received(self, msg: can.Message) -> None:
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            return
        own = self.layers.get(msg.arbitration_id)
        if own is None:
            return
        if _is_flow_control(msg.data):
            waiting = [layer for layer in self.layers.values() if layer.stack.transmitting()]
            for layer in waiting:
                layer.inbox.put(_to_isotp(msg, layer.request_id))
            if waiting:
                return
        own.inbox.put(_to_isotp(msg))


@dataclass
class ObdServerCounters:
    requests: int = 0
    answers: int = 0
    negative_answers: int = 0
    unanswered: int = 0
    handler_errors: int = 0
    isotp_errors: int = 0


class ObdServer:
    """Serve OBD-II requests on a bus shared with the rest of the service.

    ``send`` puts one frame on the bus (the runtime's thread-safe sender); ``notifier`` is the
    service's one ``can.Notifier``: :meth:`start` adds the router to it, :meth:`stop` removes it.
    """

    def __init__(
        self,
        send: Callable[[can.Message], None],
        notifier: can.Notifier,
        handler: ObdHandler,
        *,
        physical_id: int = OBD_PHYSICAL_ID,
        functional_id: int = OBD_FUNCTIONAL_ID,
        response_id: int = OBD_RESPONSE_ID,
        padding: int = 0xAA,
        log_interval_s: float = 5.0,
    ) -> None:
        self.notifier = notifier
        self.handler = handler
        self.counters = ObdServerCounters()
        self._lock = threading.Lock()
        self._error_log = RateLimitedLog(log, log_interval_s)
        params = isotp_params(padding)
        self.functional_id = functional_id
        self._layers = {
            request_id: _Layer(request_id, response_id, send, params, self._on_isotp_error)
            for request_id in (physical_id, functional_id)
        }
        self.router = IsoTpRouter(self._layers)
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []

    @property
    def request_ids(self) -> tuple[int, ...]:
        return tuple(self._layers)

    def start(self) -> None:
        self._stop.clear()
        for layer in self._layers.values():
            layer.stack.reset()
            thread = threading.Thread(
                target=self._serve,
                args=(layer,),
                name=f"obd-server-0x{layer.request_id:03X}",
                daemon=True,
            )
            thread.start()
            self._threads.append(thread)
        self.notifier.add_listener(self.router)

    def stop(self) -> None:
        with contextlib.suppress(ValueError):  # never started, or already removed
            self.notifier.remove_listener(self.router)
        self._stop.set()
        for thread in self._threads:
            thread.join(2.0)
        self._threads.clear()

    def _serve(self, layer: _Layer) -> None:
        functional = layer.request_id == self.functional_id
        stack = layer.stack
        while not self._stop.is_set():
            layer.wait(self._stop)
            stack.process()
            request = stack.recv()
            while request is not None:
                response = self.answer(bytes(request), functional)
                if isinstance(response, DeferredAnswer):
                    response = self._run_deferred(stack, response)
                if response is not None:
                    stack.send(response)
                    stack.process(do_rx=False)  # the single or first frame goes out now
                request = stack.recv()

    def _run_deferred(
        self, stack: isotp.TransportLayerLogic, deferred: DeferredAnswer
    ) -> bytes | None:
        """Send a deferred answer's NRC 0x78 while its work runs, then its answer; its
        ``after`` runs once the answer has gone out, before the next request."""

        def send_now(payload: bytes) -> None:
            stack.send(payload)
            stack.process(do_rx=False)

        def failed(exc: BaseException) -> bytes:
            log.error("deferred answer to service 0x%02X failed: %s", deferred.sid, exc)
            with self._lock:
                self.counters.handler_errors += 1
            return bytes([0x7F, deferred.sid, GENERAL_REJECT])

        final = run_deferred(deferred, send_now, on_error=failed)
        if final is not None:
            send_now(final)
        if deferred.after is not None:
            try:
                deferred.after()  # before the next request of this layer is read
            except Exception:
                log.exception("after the answer to service 0x%02X", deferred.sid)
        return None

    def answer(self, request: bytes, functional: bool) -> bytes | DeferredAnswer | None:
        """The handler's answer, counted; a crash of the handler is a general reject."""
        with self._lock:
            self.counters.requests += 1
        try:
            response = self.handler(request, functional)
        except Exception:
            log.exception("OBD handler failed on request %s", request.hex(" "))
            with self._lock:
                self.counters.handler_errors += 1
            response = (
                None if functional or not request else bytes([0x7F, request[0], GENERAL_REJECT])
            )
        with self._lock:
            if response is None:
                self.counters.unanswered += 1
            else:
                self.counters.answers += 1
                if isinstance(response, bytes) and response[:1] == b"\x7f":
                    self.counters.negative_answers += 1
        return response

    def _on_isotp_error(self, error: Exception) -> None:
        with self._lock:
            self.counters.isotp_errors += 1
        self._error_log.warning("malformed ISO-TP traffic ignored: %s", error)
