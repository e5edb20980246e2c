"""OBD latency through a python-can-remote hub: fdi-service beside the echo ECU, in one run.

Separate OS processes on one hub (README, "Running the parts as separate processes"): the hub,
``engine-sim run`` at real time (2 % noise), ``fdi-service run`` diagnosing its frames
(requests 0x7E0 -> 0x7E8), the echo ECU of ``bench.echo_ecu`` (0x7E1 -> 0x7E9, canned
answers, can-isotp's ``CanStack``) and, for the loaded runs, ``bench.bus_load`` at 4,000
frames/s of other traffic. This process is the tester: one can-isotp ``TransportLayer`` per
ECU on one remote bus, the same code for both. A latency is the time from the tester handing
the request's single frame to ``bus.send`` to its Notifier receiving the first frame of the
answer (for ``09 02`` the first frame of the multi-frame VIN; the tester then sends the flow
control and waits for the whole answer before the next request). Beside the OBD-II requests,
UDS ones (``UDS_REQUESTS``): the echo ECU answers them with canned answers of the service's
length, and each comparison keeps the answer lengths seen so that a different shape shows.
Requests go to the two ECUs in turn (the order alternating), with a random pause of 0-10 ms
between them so that they fall anywhere in the 10 ms sensor cycle.
"""

from __future__ import annotations

import math
import os
import queue
import random
import re
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import can
import isotp

from bench.echo_ecu import ANSWERS
from service.bus.obd_server import isotp_params

OBD_REQUESTS = (b"\x01\x0c", b"\x03", b"\x09\x02")
UDS_REQUESTS = (
    b"\x3e\x00",  # TesterPresent
    b"\x22\xf1\x90",  # VIN: a 20-byte answer, first frame and consecutive frames
    b"\x22\x01\x00\x01\x02\x01\x30",  # live data: pressure, speed, decided state (12 bytes)
    b"\x19\x02\xff",  # by status mask: once the monitors ran, the two a short drive cannot run
    b"\x19\x0a",  # supported DTCs with their status: sixteen (67 bytes)
)
REQUESTS = OBD_REQUESTS + UDS_REQUESTS
LOAD_FPS = 4000.0
SERVICE_IDS = (0x7E0, 0x7E8)
ECHO_IDS = (0x7E1, 0x7E9)
REPO = Path(__file__).resolve().parents[1]


def nearest_rank(values: Sequence[float], q: float) -> float:
    """The q-quantile by the nearest-rank rule (p99 of 200 values: the 198th)."""
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, max(0, math.ceil(q * len(ordered)) - 1))]


class TesterChannel(can.Listener):
    """A can-isotp ``TransportLayer`` to one ECU, fed by the tester's Notifier; stamps the
    request's single frame going to the bus and the first frame of the answer."""

    def __init__(self, bus: can.BusABC, request_id: int, response_id: int) -> None:
        self.bus = bus
        self.response_id = response_id
        self.inbox: queue.Queue[isotp.CanMessage] = queue.Queue()
        self.sent_at: float | None = None
        self.first_at: float | None = None
        self.answer_lengths: set[int] = set()
        self.last_answer = b""
        self.stack = isotp.TransportLayer(
            rxfn=self._rx,
            txfn=self._tx,
            address=isotp.Address(
                isotp.AddressingMode.Normal_11bits, txid=request_id, rxid=response_id
            ),
            params=isotp_params(padding=0x55),
        )
        self.stack.start()

    def on_message_received(self, msg: can.Message) -> None:
        if msg.arbitration_id != self.response_id:
            return
        if self.first_at is None:
            self.first_at = time.perf_counter()
        self.inbox.put(isotp.CanMessage(msg.arbitration_id, data=bytes(msg.data)))

    def _rx(self, timeout: float) -> isotp.CanMessage | None:
        try:
            return self.inbox.get(timeout=timeout)
        except queue.Empty:
            return None

    def _tx(self, frame: isotp.CanMessage) -> None:
        if self.sent_at is None:
            self.sent_at = time.perf_counter()
        self.bus.send(
            can.Message(arbitration_id=frame.arbitration_id, data=frame.data, is_extended_id=False)
        )

    def latency_ms(self, request: bytes, timeout_s: float = 1.0) -> float:
        """One request, its latency (inf without an answer); waits for the whole answer."""
        self.sent_at = self.first_at = None
        self.stack.send(request)
        answer = self.stack.recv(block=True, timeout=timeout_s)
        if answer is None or self.sent_at is None or self.first_at is None:
            return math.inf
        self.answer_lengths.add(len(answer))
        self.last_answer = bytes(answer)
        return (self.first_at - self.sent_at) * 1e3

    def close(self) -> None:
        self.stack.stop()


@dataclass
class _Child:
    name: str
    popen: subprocess.Popen[bytes]
    log_path: Path
    log_file: IO[bytes]

    def stop(self) -> str:
        if self.popen.poll() is None:
            self.popen.terminate()
            try:
                self.popen.wait(20)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait()
        self.log_file.close()
        return self.log_path.read_text(encoding="utf-8", errors="replace")


@dataclass(frozen=True)
class Comparison:
    condition: str
    request: bytes
    echo_ms: list[float]
    service_ms: list[float]
    echo_lengths: tuple[int, ...] = ()
    service_lengths: tuple[int, ...] = ()
    """The answer lengths (bytes) each ECU gave: the same shape compared, or not."""

    def figures(self) -> tuple[float, float, float, float]:
        """(echo p50, echo p99, service p50, service p99) in ms."""
        return (
            nearest_rank(self.echo_ms, 0.5),
            nearest_rank(self.echo_ms, 0.99),
            nearest_rank(self.service_ms, 0.5),
            nearest_rank(self.service_ms, 0.99),
        )


@dataclass(frozen=True)
class HubRun:
    comparisons: list[Comparison]
    service_status: str
    load_report: str
    load_average: tuple[float, float] = (math.nan, math.nan)
    """The 1-minute load average at the start and at the end of the measurements."""


class HubRig:
    """The processes of one run, in a scratch directory."""

    def __init__(self, scratch: Path) -> None:
        self.scratch = scratch
        self.children: list[_Child] = []
        with socket.socket() as probe:
            probe.bind(("127.0.0.1", 0))
            self.port = int(probe.getsockname()[1])
        self.url = f"ws://127.0.0.1:{self.port}/"

    def start(self, name: str, argv: list[str]) -> _Child:
        log_path = self.scratch / f"{name}.log"
        log_file = log_path.open("wb")
        env = dict(os.environ, PYTHONPATH=str(REPO), PYTHONUNBUFFERED="1")
        popen = subprocess.Popen(
            argv, stdout=log_file, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env
        )
        child = _Child(name, popen, log_path, log_file)
        self.children.append(child)
        return child

    def bus_args(self) -> list[str]:
        return ["-i", "remote", "-c", self.url]

    def start_all(self) -> None:
        python = sys.executable
        self.start(
            "hub",
            [python, "-m", "can_remote", "-i", "virtual", "-c", "hub"]
            + ["-H", "127.0.0.1", "-p", str(self.port)],
        )
        deadline = time.monotonic() + 30
        while socket.socket().connect_ex(("127.0.0.1", self.port)) != 0:
            if time.monotonic() > deadline:
                raise RuntimeError("the python-can-remote hub did not start")
            time.sleep(0.2)
        bin_dir = Path(python).parent
        self.start(
            "service",
            [
                str(bin_dir / "fdi-service"),
                "run",
                *self.bus_args(),
                "--state-dir",
                str(self.scratch / "state"),
            ],
        )
        self.start("engine", [str(bin_dir / "engine-sim"), "run", *self.bus_args(), "--noise"])
        self.start("echo", [python, "-m", "bench.echo_ecu", *self.bus_args()])

    def stop(self, child: _Child) -> str:
        self.children.remove(child)
        return child.stop()

    def stop_all(self) -> dict[str, str]:
        return {child.name: child.stop() for child in reversed(self.children)}


def _ready(channel: TesterChannel, what: str, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while math.isinf(channel.latency_ms(b"\x01\x0c", timeout_s=0.5)):
        if time.monotonic() > deadline:
            raise RuntimeError(f"{what} did not answer 01 0C within {timeout_s:g} s")


def _settled(service: TesterChannel, timeout_s: float = 90.0) -> None:
    """Wait until the service's monitors have run on the healthy engine: ``19 02 FF`` then
    lists only the two DTCs whose checks a short drive at part throttle cannot run (P2227
    needs learnt-baro references at wide-open throttle, P0071 a cold soak; both read
    testNotCompleted), as the echo ECU's answer does; before, every DTC is listed."""
    deadline = time.monotonic() + timeout_s
    while True:
        service.latency_ms(b"\x19\x02\xff", timeout_s=0.5)
        if service.last_answer == ANSWERS[b"\x19\x02\xff"]:
            return
        if time.monotonic() > deadline:
            raise RuntimeError(f"19 02 FF still answered {service.last_answer.hex(' ')}")
        time.sleep(0.5)


def measure(
    echo: TesterChannel,
    service: TesterChannel,
    condition: str,
    count: int,
    seed: int,
    requests: tuple[bytes, ...] = REQUESTS,
) -> list[Comparison]:
    rng = random.Random(seed)
    out = []
    for request in requests:
        times: dict[str, list[float]] = {"echo": [], "service": []}
        echo.answer_lengths.clear()
        service.answer_lengths.clear()
        for i in range(count):
            order = (("echo", echo), ("service", service))
            for name, channel in order if i % 2 else order[::-1]:
                time.sleep(rng.uniform(0.0, 0.010))
                times[name].append(channel.latency_ms(request))
        out.append(
            Comparison(
                condition,
                request,
                times["echo"],
                times["service"],
                tuple(sorted(echo.answer_lengths)),
                tuple(sorted(service.answer_lengths)),
            )
        )
        print(condition, request.hex(" "), *(f"{v:.2f}" for v in out[-1].figures()), flush=True)
    return out


def hub_run(count: int = 200, seed: int = 0, requests: tuple[bytes, ...] = REQUESTS) -> HubRun:
    """Idle, then under ``LOAD_FPS`` of other traffic: ``count`` requests of each kind to each
    ECU, while the service diagnoses the simulator's frames at real time."""
    with tempfile.TemporaryDirectory() as scratch:
        rig = HubRig(Path(scratch))
        try:
            rig.start_all()
            tester_bus = can.Bus(
                interface="remote",
                channel=rig.url,
                can_filters=[
                    {"can_id": SERVICE_IDS[1], "can_mask": 0x7FF, "extended": False},
                    {"can_id": ECHO_IDS[1], "can_mask": 0x7FF, "extended": False},
                ],
            )
            service = TesterChannel(tester_bus, *SERVICE_IDS)
            echo = TesterChannel(tester_bus, *ECHO_IDS)
            notifier = can.Notifier(tester_bus, [service, echo], timeout=0.1)
            try:
                _ready(service, "fdi-service")
                _ready(echo, "the echo ECU")
                time.sleep(3.0)  # the service diagnosing: a few samples in
                if any(r[:1] == b"\x19" for r in requests):
                    _settled(service)
                measure(echo, service, "warm-up", 20, seed, requests)
                load_before = os.getloadavg()[0]
                comparisons = measure(echo, service, "idle", count, seed, requests)
                load = rig.start(
                    "load",
                    [
                        sys.executable,
                        "-m",
                        "bench.bus_load",
                        *rig.bus_args(),
                        "--fps",
                        str(LOAD_FPS),
                    ],
                )
                time.sleep(2.0)
                comparisons += measure(
                    echo,
                    service,
                    f"{LOAD_FPS:,.0f} frames/s other traffic",
                    count,
                    seed + 1,
                    requests,
                )
                load_log = rig.stop(load)
                load_after = os.getloadavg()[0]
            finally:
                notifier.stop()
                service.close()
                echo.close()
                tester_bus.shutdown()
        finally:
            logs = rig.stop_all()
    status = re.findall(r"stopped: (.*)", logs.get("service", ""))
    sent = re.findall(r"bus load: sent .*", load_log)
    return HubRun(
        comparisons,
        status[-1] if status else "no status",
        sent[-1] if sent else "",
        (load_before, load_after),
    )
