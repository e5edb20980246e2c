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
import math
import queue
import random
import tempfile
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import isotp

from bench.hub_latency import nearest_rank
from service.bus.obd_server import ObdServer, isotp_params
from service.classifier.model_io import default_model_path, load_model

REQUEST = can.Message(arbitration_id=0x7E0, data=b"\x02\x01\x0c" + bytes(5), is_extended_id=False)
ANSWER = bytes.fromhex("410c1a04")
SERVICE_REQUESTS = (
    b"\x01\x0c",  # OBD-II engine speed
    b"\x3e\x00",  # UDS TesterPresent
    b"\x22\xf1\x90",  # UDS VIN (multi-frame answer)
    b"\x22\x01\x00\x01\x02\x01\x30",  # UDS live data: pressure, speed, decided state
    b"\x19\x02\xff",  # UDS DTCs by status mask (P2227, P0071 not completed)
    b"\x19\x0a",  # UDS supported DTCs (multi-frame answer)
)
SETTLED_S = 20.0
FLOW_CONTROL = can.Message(
    arbitration_id=0x7E0, data=b"\x30\x00\x00" + bytes(5), is_extended_id=False
)


def single_frame(request: bytes) -> can.Message:
    """A request of up to 7 bytes as its ISO-TP single frame on 0x7E0."""
    if not 0 < len(request) <= 7:
        raise ValueError(f"not a single-frame request: {request.hex(' ')}")
    data = (bytes([len(request)]) + request).ljust(8, b"\x00")
    return can.Message(arbitration_id=0x7E0, data=data, is_extended_id=False)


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


class _AnswerStamp:
    """The send function of an answer path: stamps the first frame of an answer and follows a
    multi-frame one (its announced length) to its last consecutive frame."""

    def __init__(self) -> None:
        self.at = 0.0
        self.first = threading.Event()
        self.complete = threading.Event()
        self.multi_frame = False
        self._remaining = 0

    def clear(self) -> None:
        self.first.clear()
        self.complete.clear()
        self.multi_frame = False

    def __call__(self, frame: can.Message) -> None:
        kind = frame.data[0] >> 4
        if not self.first.is_set():
            self.at = time.perf_counter()
            self.multi_frame = kind == 1
            if kind == 1:
                self._remaining = ((frame.data[0] & 0x0F) << 8 | frame.data[1]) - 6
            else:
                self.complete.set()
            self.first.set()
        elif kind == 2:
            self._remaining -= 7
            if self._remaining <= 0:
                self.complete.set()


@dataclass(frozen=True)
class ServicePath:
    """One request kind through the service's own handler: the whole path and the handler."""

    condition: str
    request: bytes
    answer_bytes: int
    total_ms: list[float]
    handler_ms: list[float]


def _service(scratch: Path) -> tuple[Any, Callable[[], None]]:
    """A started ``Service`` that has diagnosed ``SETTLED_S`` of the nominal simulator's frames
    (its monitors have run: ``19 02 FF`` lists only P2227, P0071 and P0068 as not completed, as on
    a healthy engine: the first two need an engine-off reading, P0068 runs only with
    ``engine_load = "vehicle"``)."""
    from service.runtime import Service
    from service.settings import load_settings
    from simulator.broadcast import SensorBroadcaster
    from simulator.simulation import EngineSimulation

    channel = f"answer-path-service-{uuid.uuid4().hex[:8]}"
    engine_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    service_bus = can.Bus(interface="virtual", channel=channel)
    service = Service(service_bus, load_settings(state_dir=scratch, watchdog_timeout_s=0.0))
    service.start()
    SensorBroadcaster(
        engine_bus, EngineSimulation(noise_fraction=0.02, seed=1), speed=math.inf
    ).run_until(SETTLED_S)
    service.wait_for_sample(SETTLED_S, timeout_s=60)

    def close() -> None:
        service.stop()
        engine_bus.shutdown()
        service_bus.shutdown()

    return service, close


def service_answer_paths(
    count: int = 300, seed: int = 0, requests: tuple[bytes, ...] = SERVICE_REQUESTS
) -> list[ServicePath]:
    """Each request ``count`` times through an ``ObdServer`` with the running service's
    handler, the process idle and with the diagnosis thread busy (:func:`busy_diagnosis`)."""
    rows = []
    with tempfile.TemporaryDirectory() as scratch:
        service, close = _service(Path(scratch))
        stamp = _AnswerStamp()
        handler_ms: list[float] = []
        answer_bytes = [0]

        def handler(request: bytes, functional: bool) -> Any:
            start = time.perf_counter()
            answer = service._answer_obd(request, functional)
            handler_ms.append((time.perf_counter() - start) * 1e3)
            answer_bytes[0] = len(answer) if isinstance(answer, bytes) else -1
            return answer

        bus = can.Bus(interface="virtual", channel=f"answer-path-uds-{uuid.uuid4().hex[:8]}")
        notifier = can.Notifier(bus, [], timeout=0.1)
        server = ObdServer(stamp, notifier, handler)
        server.start()
        rng = random.Random(seed)
        try:
            for busy in (False, True):
                condition = "diagnosis thread busy" if busy else "idle process"
                with busy_diagnosis(busy):
                    for request in requests:
                        frame = single_frame(request)
                        totals: list[float] = []
                        handler_ms.clear()
                        for _ in range(count):
                            time.sleep(rng.uniform(0.0005, 0.003))
                            stamp.clear()
                            start = time.perf_counter()
                            server.router.on_message_received(frame)
                            if not stamp.first.wait(1.0):
                                totals.append(math.inf)
                                continue
                            totals.append((stamp.at - start) * 1e3)
                            if stamp.multi_frame:
                                server.router.on_message_received(FLOW_CONTROL)
                            stamp.complete.wait(1.0)
                        rows.append(
                            ServicePath(
                                condition, request, answer_bytes[0], totals, list(handler_ms)
                            )
                        )
        finally:
            server.stop()
            notifier.stop()
            bus.shutdown()
            close()
    return rows


def service_path_lines(
    rows: list[ServicePath],
    floor: list[tuple[str, str, list[float]]],
    targets: tuple[float, float] = (1.2, 1.5),
) -> list[str]:
    """The service's rows, with their ratio to the canned ``ObdServer`` row of the condition
    and whether it is within ``targets`` (p50, p99), then what the handler's share says."""
    floors = {
        condition: values for condition, name, values in floor if name.startswith("ObdServer")
    }
    lines = [
        "| process | request | answer bytes | p50 / p99 ms | handler p50 / p99 ms "
        f"| ratio to canned p50 / p99 | p50 <= {targets[0]:g}x | p99 <= {targets[1]:g}x |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for row in rows:
        t50, t99 = nearest_rank(row.total_ms, 0.5), nearest_rank(row.total_ms, 0.99)
        h50, h99 = nearest_rank(row.handler_ms, 0.5), nearest_rank(row.handler_ms, 0.99)
        base = floors.get(row.condition)
        if base is None:
            ratio, v50, v99 = "-", "-", "-"
        else:
            r50, r99 = t50 / nearest_rank(base, 0.5), t99 / nearest_rank(base, 0.99)
            ratio = f"{r50:.2f} / {r99:.2f}"
            v50, v99 = (
                "met" if r <= t else "missed" for r, t in zip((r50, r99), targets, strict=True)
            )
        lines.append(
            f"| {row.condition} | `{row.request.hex(' ')}` | {row.answer_bytes} "
            f"| {t50:.3f} / {t99:.3f} | {h50:.3f} / {h99:.3f} | {ratio} | {v50} | {v99} |"
        )
    for condition in dict.fromkeys(row.condition for row in rows):
        of = [row for row in rows if row.condition == condition]
        handler = max(nearest_rank(row.handler_ms, 0.99) for row in of)
        total = max(nearest_rank(row.total_ms, 0.99) for row in of)
        lines += [
            "",
            f"{condition}: the handler's p99 at most {handler:.3f} ms, the whole path's p99 "
            f"up to {total:.3f} ms (the rest is outside the handler: the hand-off to the "
            "answering thread and, with another thread running, its wait for the GIL).",
        ]
    return lines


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
    floor = answer_paths()
    print("\n".join(answer_path_lines(floor)))
    print()
    print("\n".join(service_path_lines(service_answer_paths(), floor)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
