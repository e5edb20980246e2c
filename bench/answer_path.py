"""Where an OBD answer's time goes inside the service process: the thread hand-offs, alone and
against a diagnosis thread that holds the GIL.

``python -m bench.answer_path`` feeds single-frame ``01 0C`` requests to the OBD server's
layer as the Notifier's router does (one ``queue.put`` from the calling thread) and times them
to the first answer frame handed to the send function, for

- ``ObdServer`` as it is (the answering thread runs can-isotp's ``TransportLayerLogic``: one
  hand-off), and
- can-isotp's threaded ``TransportLayer`` fed the same way with an answering thread beside it
  (how the server was built before: the frame passes the layer's relay thread and its worker
  thread to the answering thread, and the answer goes back to the worker to be sent),

each with the process otherwise idle and with a thread stepping the shipped classifier back
to back (every sample learned: the diagnosis thread's worst case, against whose Python the
waking threads must win the GIL). Printed; bench.service_bench includes the table.
"""

from __future__ import annotations

import copy
import queue
import random
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import can
import isotp

from bench.hub_latency import nearest_rank
from service.bus.obd_server import ObdServer, isotp_params
from service.classifier.model_io import default_model_path, load_model

REQUEST = can.Message(arbitration_id=0x7E0, data=b"\x02\x01\x0c" + bytes(5), is_extended_id=False)
ANSWER = bytes.fromhex("410c1a04")


class _Stamp:
    def __init__(self) -> None:
        self.at = 0.0
        self.event = threading.Event()

    def __call__(self, _frame: object) -> None:
        if not self.event.is_set():
            self.at = time.perf_counter()
            self.event.set()


def _times(feed: Callable[[], None], stamp: _Stamp, count: int, seed: int) -> list[float]:
    rng = random.Random(seed)
    out = []
    for _ in range(count):
        time.sleep(rng.uniform(0.0005, 0.003))
        stamp.event.clear()
        start = time.perf_counter()
        feed()
        out.append((stamp.at - start) * 1e3 if stamp.event.wait(1.0) else float("inf"))
    return out


def one_hand_off(count: int, seed: int) -> list[float]:
    """The service's ``ObdServer`` (its router called as the Notifier calls it)."""
    stamp = _Stamp()
    bus = can.Bus(interface="virtual", channel=f"answer-path-{seed}")
    notifier = can.Notifier(bus, [], timeout=0.1)
    server = ObdServer(stamp, notifier, lambda request, functional: ANSWER)
    server.start()
    try:
        return _times(lambda: server.router.on_message_received(REQUEST), stamp, count, seed)
    finally:
        server.stop()
        notifier.stop()
        bus.shutdown()


def threaded_transport_layer(count: int, seed: int) -> list[float]:
    """can-isotp's threaded ``TransportLayer`` fed from a queue, with an answering thread."""
    stamp = _Stamp()
    inbox: queue.Queue[isotp.CanMessage] = queue.Queue()

    def rx(timeout: float) -> isotp.CanMessage | None:
        try:
            return inbox.get(timeout=timeout)
        except queue.Empty:
            return None

    stack = isotp.TransportLayer(
        rxfn=rx,
        txfn=stamp,
        address=isotp.Address(isotp.AddressingMode.Normal_11bits, txid=0x7E8, rxid=0x7E0),
        params=isotp_params(),
        read_timeout=0.05,
    )
    stop = threading.Event()

    def serve() -> None:
        while not stop.is_set():
            request = stack.recv(block=True, timeout=0.1)
            if request is not None:
                stack.send(ANSWER)

    stack.start()
    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    frame = isotp.CanMessage(REQUEST.arbitration_id, data=bytes(REQUEST.data))
    try:
        return _times(lambda: inbox.put(frame), stamp, count, seed)
    finally:
        stop.set()
        thread.join(1.0)
        stack.stop()


@contextmanager
def busy_diagnosis(busy: bool) -> Iterator[None]:
    """A thread stepping the shipped classifier back to back, learning every sample."""
    if not busy:
        yield
        return
    classifier = copy.deepcopy(load_model(default_model_path()))
    classifier.confident_learning = False
    stop = threading.Event()

    def run() -> None:
        while not stop.is_set():
            classifier.step([30.0, 0.616, 331.7, 3.30])

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join(5.0)


def answer_paths(count: int = 300, seed: int = 0) -> list[tuple[str, str, list[float]]]:
    rows = []
    for busy in (False, True):
        condition = "diagnosis thread busy" if busy else "idle process"
        with busy_diagnosis(busy):
            for name, measure in (
                ("ObdServer (one hand-off)", one_hand_off),
                ("threaded TransportLayer", threaded_transport_layer),
            ):
                rows.append((condition, name, measure(count, seed)))
    return rows


def answer_path_lines(rows: list[tuple[str, str, list[float]]]) -> list[str]:
    lines = [
        "| process | answer path | p50 ms | p99 ms | max ms |",
        "| --- | --- | --- | --- | --- |",
    ]
    for condition, name, values in rows:
        lines.append(
            f"| {condition} | {name} | {nearest_rank(values, 0.5):.3f} "
            f"| {nearest_rank(values, 0.99):.3f} | {max(values):.3f} |"
        )
    return lines


def main() -> int:
    print("\n".join(answer_path_lines(answer_paths())))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
