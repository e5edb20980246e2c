"""Benchmark of the diagnostic service on python-can's virtual bus.

``python -m bench.service_bench`` measures, on this machine, the whole service (listener,
sampler, classifier adapting on every sample, DTC memory, OBD server) in one process:

1. **decoding throughput**: pre-encoded valid sensor frames (0x120/0x121 alternately, with
   their alive counters and simulated time stamps, so the classifier runs on a sample every
   0.5 s of frame time) are pushed onto the bus as fast as one sender goes; the rate is the
   frames the service decoded over the wall time until the last one was, and "none lost"
   means every frame sent was counted as a valid frame. Then the same at the rate of a
   saturated 1 Mbit/s CAN bus (about 9,000 eight-byte frames/s), paced, to see it keep up;
2. **OBD and UDS latency**: from the tester's ``send`` of a single-frame request on 0x7E0 to
   the arrival of the first response frame on 0x7E8 (what P2CAN = 50 ms bounds), for ``01 0C``
   (engine speed), ``03`` (DTCs) and ``09 02`` (VIN, first frame of a multi-frame answer),
   and the UDS requests of ``bench.hub_latency.UDS_REQUESTS`` (``3E 00``, ``22 F1 90``, three
   live DIDs, ``19 02 FF``, ``19 0A``), on an idle bus and while the sensor frames flood it at
   the saturated-bus rate;
3. **detection latency**: simulated time from the fault's onset to the pending and the
   confirmed DTC, per fault family, with the shipped model and the default debouncing;
4. **sampling**: the spread of the samples and the verdicts with the period mean (the
   default) and with the latest value (docs/service.md says why the mean);
5. **OBD and UDS latency against the transport's floor** (``bench.hub_latency``):
   ``fdi-service run`` and a minimal echo ECU (``bench.echo_ecu``, canned answers of the
   service's lengths) as separate processes on a python-can-remote hub with the simulator at
   real time, one can-isotp tester timing both in turn, idle and under 4,000 frames/s of
   other traffic (``bench.bus_load``); p50/p99 of both, their ratio against the targets
   (1.2x p50, 1.5x p99), and the answer path inside one process (``bench.answer_path``) with
   the diagnosis thread idle and busy, for the canned answer and the service's own handler.

It prints the figures and writes them to ``docs/service-bench.md``.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import tempfile
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from bench.answer_path import (
    ServicePath,
    answer_path_lines,
    answer_paths,
    service_answer_paths,
    service_path_lines,
)
from bench.hub_latency import LOAD_FPS, REQUESTS, HubRun, hub_run, nearest_rank
from dbc import load_engine_database
from dbc.codec import FrameCodec
from dbc.states import FaultFamily
from service.diagnostics.memory import DtcEventKind
from service.runtime import SampleReport, Service
from service.settings import ServiceSettings, load_settings
from simulator.broadcast import SensorBroadcaster
from simulator.faults import parse_fault
from simulator.simulation import EngineSimulation

OUT = Path(__file__).resolve().parents[1] / "docs" / "service-bench.md"
SATURATED_BUS_FPS = 9000
P2CAN_MS = 50.0
CODEC = FrameCodec(load_engine_database())
OBD_REQUESTS = REQUESTS  # OBD-II and UDS (bench.hub_latency)
P50_TARGET = 1.2
P99_TARGET = 1.5
"""Issue 22: answers within 1.2x (p50) and 1.5x (p99) of the echo ECU's, as for OBD."""
DETECTION_CASES = (
    "leak:0.20@10",
    "egr:1.0@10",
    "temp-sensor:0.8@10",
    "pressure-sensor:1.2@10",
)
SAMPLING_CASES: tuple[tuple[str | None, float], ...] = (
    (None, 120.0),
    ("pressure-sensor:1.1@10", 60.0),
    ("temp-sensor:1.1@10", 60.0),
)


def sensor_frames(count: int) -> list[can.Message]:
    """Valid frames as the engine sends them: 0x120 every 10 ms, 0x121 every 20 ms."""
    frames: list[can.Message] = []
    counters = {0x120: 0, 0x121: 0}
    tick = 0
    while len(frames) < count:
        t = tick / 100
        due = [0x120] if tick % 2 else [0x120, 0x121]
        for frame_id in due:
            values = (
                {"EngineSpeed": 3300.0, "ThrottleAngle": 30.0}
                if frame_id == 0x120
                else {"ManifoldPressure": 0.615, "ManifoldTemperature": 331.0}
            )
            payload = CODEC.encode(frame_id, values, counters[frame_id])
            counters[frame_id] = (counters[frame_id] + 1) % 16
            frames.append(
                can.Message(
                    arbitration_id=frame_id, data=payload, is_extended_id=False, timestamp=t
                )
            )
        tick += 1
    return frames[:count]


class Rig:
    def __init__(self, state_dir: Path, **settings: Any) -> None:
        self.channel = f"service-bench-{uuid.uuid4().hex[:8]}"
        self.sender = can.Bus(interface="virtual", channel=self.channel, preserve_timestamps=True)
        self.service_bus = can.Bus(interface="virtual", channel=self.channel)
        self.tester = can.Bus(interface="virtual", channel=self.channel)
        self.settings: ServiceSettings = load_settings(
            state_dir=state_dir, watchdog_timeout_s=0.0, **settings
        )
        self.service = Service(self.service_bus, self.settings)
        self.service.start()
        self._response = threading.Event()
        self._complete = threading.Event()
        self._remaining = 0
        self.response_at = 0.0
        self.tester_notifier = can.Notifier(self.tester, [self._on_tester_frame], timeout=0.05)

    def _on_tester_frame(self, msg: can.Message) -> None:
        # The tester's half of ISO-TP, just enough to time answers: the first frame of an
        # answer (single or first frame) stamps the latency, every first frame gets its flow
        # control, and the answer is complete when its announced length has arrived.
        if msg.arbitration_id != 0x7E8 or not msg.data:
            return
        kind = msg.data[0] >> 4
        if kind == 0 and not self._response.is_set():
            self.response_at = time.perf_counter()
            self._response.set()
            self._complete.set()
        elif kind == 1:
            if not self._response.is_set():
                self.response_at = time.perf_counter()
                self._response.set()
            self._remaining = ((msg.data[0] & 0x0F) << 8 | msg.data[1]) - 6
            self.tester.send(
                can.Message(
                    arbitration_id=0x7E0, data=bytes([0x30]) + bytes(7), is_extended_id=False
                )
            )
        elif kind == 2:
            self._remaining -= 7
            if self._remaining <= 0:
                self._complete.set()

    def obd_latency_ms(self, request: bytes) -> float:
        self._response.clear()
        self._complete.clear()
        frame = bytes([len(request)]) + request
        start = time.perf_counter()
        self.tester.send(
            can.Message(arbitration_id=0x7E0, data=frame.ljust(8, b"\xaa"), is_extended_id=False)
        )
        if not self._response.wait(1.0):
            return math.inf
        latency = (self.response_at - start) * 1000
        self._complete.wait(1.0)  # the whole answer before the next request
        return latency

    def wait_decoded(self, total: int, timeout_s: float = 120.0) -> float:
        deadline = time.perf_counter() + timeout_s
        listener = self.service.listener
        while listener.frames + listener.bad_frames < total and time.perf_counter() < deadline:
            time.sleep(0.001)
        return time.perf_counter()

    def close(self) -> None:
        self.tester_notifier.stop()
        self.service.stop()
        for bus in (self.sender, self.service_bus, self.tester):
            bus.shutdown()


@dataclass(frozen=True)
class Throughput:
    label: str
    frames: int
    decoded: int
    bad: int
    wall_s: float
    sent_fps: float
    samples: int

    @property
    def decoded_fps(self) -> float:
        return self.decoded / self.wall_s


def flood(rig: Rig, frames: list[can.Message], fps: float | None, label: str) -> Throughput:
    """Send ``frames`` unpaced (fps None) or paced at ``fps``; wait until all are decoded."""
    listener = rig.service.listener
    before_frames, before_bad = listener.frames, listener.bad_frames
    before_samples = rig.service.counters.samples
    start = time.perf_counter()
    for i, msg in enumerate(frames):
        if fps is not None:
            due = start + i / fps
            while (now := time.perf_counter()) < due:
                time.sleep(min(0.001, due - now))
        rig.sender.send(msg)
    sent_at = time.perf_counter()
    end = rig.wait_decoded(before_frames + before_bad + len(frames))
    rig.service.wait_for_sample(math.floor(frames[-1].timestamp / 0.5) * 0.5, timeout_s=30)
    return Throughput(
        label=label,
        frames=len(frames),
        decoded=listener.frames - before_frames,
        bad=listener.bad_frames - before_bad,
        wall_s=end - start,
        sent_fps=len(frames) / (sent_at - start),
        samples=rig.service.counters.samples - before_samples,
    )


@dataclass(frozen=True)
class Latency:
    condition: str
    request: bytes
    values_ms: list[float]

    def quantile(self, q: float) -> float:
        return nearest_rank(self.values_ms, q)


def latencies(rig: Rig, condition: str, count: int) -> list[Latency]:
    return [
        Latency(condition, request, [rig.obd_latency_ms(request) for _ in range(count)])
        for request in OBD_REQUESTS
    ]


def under_load(rig: Rig, count: int, fps: float) -> tuple[list[Latency], Throughput]:
    frames = sensor_frames(int(fps * (count * len(OBD_REQUESTS) * 0.012 + 2)))
    # Continue the time stamps after what the service has seen.
    offset = math.ceil(rig.service.last_sample_end_s + 1)
    for msg in frames:
        msg.timestamp += offset
    result: dict[str, object] = {}
    thread = threading.Thread(
        target=lambda: result.setdefault("t", flood(rig, frames, fps, f"paced {fps:,.0f}/s + OBD"))
    )
    thread.start()
    time.sleep(0.5)
    measured = latencies(rig, f"sensor flood {fps:,.0f} frames/s", count)
    thread.join()
    throughput = result["t"]
    assert isinstance(throughput, Throughput)
    return measured, throughput


@dataclass(frozen=True)
class Detection:
    fault: str
    onset_s: float
    pending_s: float | None
    confirmed_s: float | None
    dtc: str | None
    size_percent: float | None


def simulated_run(
    fault_text: str | None, state_dir: Path, run_s: float, **settings: Any
) -> tuple[list[SampleReport], Service]:
    """The engine (constant 30 deg, 2 % noise, seed 1) and the service, as fast as possible."""
    channel = f"service-bench-run-{uuid.uuid4().hex[:8]}"
    engine_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    service_bus = can.Bus(interface="virtual", channel=channel)
    service = Service(
        service_bus, load_settings(state_dir=state_dir, watchdog_timeout_s=0.0, **settings)
    )
    reports: list[SampleReport] = []
    service.add_observer(reports.append)
    service.start()
    try:
        faults = [parse_fault(fault_text)] if fault_text else []
        simulation = EngineSimulation(faults=faults, noise_fraction=0.02, seed=1)
        SensorBroadcaster(engine_bus, simulation, speed=math.inf).run_until(run_s)
        service.wait_for_sample(run_s, timeout_s=60)
    finally:
        service.stop()
        engine_bus.shutdown()
        service_bus.shutdown()
    return reports, service


def detection(fault_text: str, state_dir: Path, run_s: float = 40.0) -> Detection:
    fault = parse_fault(fault_text)
    reports, service = simulated_run(fault_text, state_dir, run_s)

    def first(kind: DtcEventKind) -> tuple[float, str] | tuple[None, None]:
        for report in reports:
            for event in report.events:
                if event.kind is kind:
                    return report.end_s, str(event.dtc)
        return None, None

    pending_at, _ = first(DtcEventKind.PENDING)
    confirmed_at, dtc = first(DtcEventKind.CONFIRMED)
    size = None
    if dtc is not None:
        size = service.memory.monitor_result(fault.family).test_value_percent
    return Detection(fault_text, fault.onset_s, pending_at, confirmed_at, dtc, size)


@dataclass(frozen=True)
class SamplingRun:
    mode: str
    fault: str | None
    samples: int
    relative_std_percent: tuple[float, float, float]
    """Spread of manifold pressure, manifold temperature and engine speed samples."""
    expected: int
    """Samples (after the onset) that name the injected fault family, or no fault."""
    fault_named: int
    """Samples that name any fault."""


def sampling_run(mode: str, fault_text: str | None, state_dir: Path, run_s: float) -> SamplingRun:
    reports, _ = simulated_run(fault_text, state_dir, run_s, sample_mode=mode)
    onset = parse_fault(fault_text).onset_s if fault_text else 0.0
    family = parse_fault(fault_text).family if fault_text else FaultFamily.NONE
    after = [r for r in reports if r.diagnosis is not None and r.end_s > onset + 1.0]
    values = [r.sample.x_raw for r in after if r.sample is not None]
    spread = tuple(
        100 * statistics.pstdev(column) / statistics.fmean(column)
        for column in list(zip(*values, strict=True))[1:]
    )
    return SamplingRun(
        mode=mode,
        fault=fault_text,
        samples=len(after),
        relative_std_percent=(spread[0], spread[1], spread[2]),
        expected=sum(r.diagnosis.family is family for r in after if r.diagnosis),
        fault_named=sum(r.diagnosis.family is not FaultFamily.NONE for r in after if r.diagnosis),
    )


def _ms(value: float) -> str:
    return "timeout" if math.isinf(value) else f"{value:.2f}"


def report(
    throughputs: list[Throughput],
    lat: list[Latency],
    detections: list[Detection],
    sampling: list[SamplingRun],
    settings: ServiceSettings,
    command: str,
    hub: HubRun | None = None,
    paths: list[tuple[str, str, list[float]]] | None = None,
    service_paths: list[ServicePath] | None = None,
) -> str:
    lines = [
        "# Diagnostic service benchmark",
        "",
        f"Written by `{command}` (do not edit by hand). The whole service runs: the",
        "sensor listener (CRC-8, alive counter, cantools decode), the sampler, the classifier",
        "adapting on every 0.5 s sample, the DTC memory and the OBD server, on python-can's",
        "`virtual` bus with one `can.Notifier`, all in one Python process.",
        "",
        f"Machine: {platform.machine()}, {os.cpu_count()} cores (shared with other work while",
        f"measured: load average {os.getloadavg()[0]:.1f} at the end of the run), Python "
        f"{platform.python_version()}, python-can {can.__version__}.",
        "",
        "## Sensor frames decoded",
        "",
        "| run | frames | decoded | bad | lost | sender rate /s | decoded /s | samples |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for t in throughputs:
        lost = t.frames - t.decoded - t.bad
        lines.append(
            f"| {t.label} | {t.frames:,} | {t.decoded:,} | {t.bad} | {lost} | "
            f"{t.sent_fps:,.0f} | {t.decoded_fps:,.0f} | {t.samples} |"
        )
    lines += [
        "",
        "A saturated 1 Mbit/s CAN bus carries about 7,400-9,000 eight-byte frames/s; "
        f"'paced {SATURATED_BUS_FPS:,}/s' sends at that rate. 'decoded /s' counts until the "
        "last frame was decoded, so a service that falls behind shows a rate below the "
        "sender's; 'lost' is frames sent minus frames counted.",
        "",
        "## OBD and UDS request to first response frame",
        "",
        f"| condition | request | n | median (ms) | p99 (ms) | max (ms) | <= {P2CAN_MS:g} ms |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for entry in lat:
        within = sum(v <= P2CAN_MS for v in entry.values_ms)
        lines.append(
            f"| {entry.condition} | `{entry.request.hex(' ')}` | {len(entry.values_ms)} | "
            f"{_ms(statistics.median(entry.values_ms))} | {_ms(entry.quantile(0.99))} | "
            f"{_ms(max(entry.values_ms))} | {within}/{len(entry.values_ms)} |"
        )
    lines += [
        "",
        "Measured from the tester's `bus.send` of the single-frame request on 0x7E0 to the",
        "tester's Notifier receiving the first frame on 0x7E8 (for `09 02`, `22 f1 90`, the",
        "three DIDs and `19 0a` the first frame of the multi-frame answer; the tester then",
        "sends its flow control). `19 02 ff` lists the DTCs whose status matches: on this",
        "constant healthy engine, once the monitors have run, only P2227 and P0071, whose checks a",
        "short drive at part throttle cannot run, and P0068, which runs only with",
        '`engine_load = "vehicle"` (testNotCompleted); every DTC before.',
        "",
        "## Detection latency (simulated time)",
        "",
        f"Fault at t = 10 s, engine at constant 30 deg, 2 % noise; debouncing: pending after "
        f"{settings.pending_after_samples} faulty samples, confirmed after "
        f"{settings.confirmed_after_samples}, at {settings.sample_period_s:g} s a sample.",
        "",
        "| fault | DTC | onset -> pending (s) | onset -> confirmed (s) | size read (mode 06) |",
        "| --- | --- | --- | --- | --- |",
    ]
    for d in detections:
        pending = "-" if d.pending_s is None else f"{d.pending_s - d.onset_s:.1f}"
        confirmed = "not confirmed" if d.confirmed_s is None else f"{d.confirmed_s - d.onset_s:.1f}"
        size = "-" if d.size_percent is None else f"{d.size_percent:+.1f} %"
        lines.append(f"| `{d.fault}` | {d.dtc or '-'} | {pending} | {confirmed} | {size} |")
    lines += [
        "",
        "Confirmation cannot come sooner than the debouncing allows: "
        f"{settings.confirmed_after_samples} x {settings.sample_period_s:g} s = "
        f"{settings.confirmed_after_samples * settings.sample_period_s:g} s after the first "
        "faulty sample; the rest is the classifier's own reaction time. A fault that is not "
        "confirmed is one the shipped model does not recognise at this operating point "
        "(docs/classifier-bench.md).",
        "",
        "## Sampling: period mean against the latest value",
        "",
        "The same engine runs (constant 30 deg, 2 % noise per frame, seed 1) with "
        "`--sample-mode mean` (the default) and `latest`; spread = standard deviation of the "
        "samples over their mean, after the fault's onset + 1 s.",
        "",
        "| sample mode | fault | samples | spread p_i / T_i / n (%) | samples as expected | "
        "samples naming a fault |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for run in sampling:
        spread = " / ".join(f"{v:.2f}" for v in run.relative_std_percent)
        lines.append(
            f"| {run.mode} | `{run.fault or 'none'}` | {run.samples} | {spread} | "
            f"{run.expected} | {run.fault_named} |"
        )
    lines += [
        "",
        "'as expected' counts samples naming the injected fault's family (no fault for the "
        "fault-free run); in the fault-free run every sample naming a fault is a false alarm "
        "the debouncing has to absorb.",
        "",
    ]
    if hub is not None:
        lines += hub_section(hub, paths or [], service_paths or [])
    return "\n".join(lines)


def _verdict(ratio: float, target: float) -> str:
    return "met" if ratio <= target else f"missed (+{ratio / target * 100 - 100:.0f} %)"


def target_rows(hub: HubRun) -> list[tuple[str, bytes, float, float, str, str]]:
    """(condition, request, p50 ratio, p99 ratio, p50 verdict, p99 verdict) per comparison."""
    rows = []
    for c in hub.comparisons:
        e50, e99, s50, s99 = c.figures()
        r50, r99 = s50 / e50, s99 / e99
        rows.append(
            (
                c.condition,
                c.request,
                r50,
                r99,
                _verdict(r50, P50_TARGET),
                _verdict(r99, P99_TARGET),
            )
        )
    return rows


def _lengths(values: tuple[int, ...]) -> str:
    return "/".join(str(v) for v in values) or "-"


def hub_section(
    hub: HubRun,
    paths: list[tuple[str, str, list[float]]],
    service_paths: list[ServicePath] | None = None,
) -> list[str]:
    """The service against the echo ECU through the hub (bench.hub_latency)."""
    before, after = hub.load_average
    lines = [
        "## OBD and UDS answers against the transport's floor (python-can-remote hub)",
        "",
        "Separate processes on one python-can-remote hub: `engine-sim run --noise` at real",
        "time, `fdi-service run` diagnosing its frames (a sample every 0.5 s, the shipped",
        "model adapting), the echo ECU `python -m bench.echo_ecu` (can-isotp's `CanStack`,",
        "canned answers of the service's lengths, nothing else in its process) and, for the",
        f"loaded rows, `python -m bench.bus_load --fps {LOAD_FPS:.0f}` (other IDs). One can-isotp",
        "tester in the benchmark's process asks both ECUs in turn (order alternating, 0-10 ms",
        "random pause); latency = the request's single frame handed to `bus.send` to the",
        "first answer frame at the tester's Notifier (for a multi-frame answer its first frame;",
        "the tester then sends the flow control and takes the whole answer).",
        f"Every process's bus is opened with acceptance filters, which the hub applies. n = "
        f"{len(hub.comparisons[0].echo_ms)} per request, ECU and condition. The UDS requests",
        "wait until the service's monitors have run (`19 02 ff` lists only P2227, P0071, P0068),",
        "so that its answers have the echo ECU's lengths ('bytes': the lengths each gave).",
        "",
        f"Load average (1 min) while measured: {before:.1f} at the start, {after:.1f} at the",
        f"end, on {os.cpu_count()} cores shared with other jobs. Both ECUs are measured in the",
        "same run, interleaved, so the ratio compares them under the same load; the tails",
        "(p99) of both are mostly the scheduler's.",
        "",
        "| condition | request | bytes echo / service | echo ECU p50 / p99 ms "
        "| fdi-service p50 / p99 ms | ratio p50 / p99 "
        f"| p50 <= {P50_TARGET:g}x | p99 <= {P99_TARGET:g}x |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for c, (_, _, r50, r99, v50, v99) in zip(hub.comparisons, target_rows(hub), strict=True):
        e50, e99, s50, s99 = c.figures()
        lines.append(
            f"| {c.condition} | `{c.request.hex(' ')}` "
            f"| {_lengths(c.echo_lengths)} / {_lengths(c.service_lengths)} "
            f"| {_ms(e50)} / {_ms(e99)} "
            f"| {_ms(s50)} / {_ms(s99)} | {r50:.2f} / {r99:.2f} | {v50} | {v99} |"
        )
    verdicts = target_rows(hub)
    met = sum(v50 == "met" and v99 == "met" for *_, v50, v99 in verdicts)
    lines += [
        "",
        f"Rows meeting both targets in this run: {met} of {len(verdicts)}. One run on a shared",
        "machine: a ratio near its target can fall either side in the next run.",
        "",
        f"The service while measured: {hub.service_status}.",
        f"The load process: {hub.load_report or 'no report'}.",
        "",
        "What was in the service's way, and what was done (docs/service.md, threads):",
        "",
        "- *Other traffic*: the service filtered its frames with `bus.set_filters` after",
        "  opening the bus, which on a remote bus filters in the client: every frame of the",
        "  4,000/s crossed the websocket and was parsed in the service's Notifier thread.",
        "  `fdi-service run` now opens the bus with `can_filters`, which the hub applies",
        "  ('ignored_frames' above: what still reaches the process).",
        "- *Thread hand-offs*: can-isotp's threaded `TransportLayer` passed each request",
        "  through a relay thread and a worker thread to the answering thread and the answer",
        "  back to the worker, four wake-ups each waiting for the GIL; the answering thread",
        "  now runs can-isotp's state machine (`TransportLayerLogic`) itself: one hand-off",
        "  (the table below).",
        "- *The GIL against the diagnosis thread*: it holds the GIL for at most one classifier",
        "  step (docs/classifier-bench.md), twice a second. The table's 'diagnosis thread",
        "  busy' rows are the worst case, the shipped model stepped back to back: its 4:60:17",
        "  network's operations are too small for numpy to release the GIL, so there the",
        "  answers wait for it (tens of ms at p99; with the 4:300:17 raw model, whose larger",
        "  operations release it, under 1 ms, and a shorter `sys.setswitchinterval` did not",
        "  help). The service never runs so: the hub rows above are taken while it diagnoses.",
        "- *The Notifier*: one thread for every listener; with the filters in the hub it sees",
        "  only the 150 sensor frames/s and the OBD requests.",
        "- *UDS and the diagnosis step*: a UDS request takes no lock the classifier step holds",
        "  (the step runs under the recorder's `model_lock`, which no answer takes); the UDS",
        "  view takes the service lock for its snapshot, and the diagnosis thread holds that",
        "  lock only to record a sample into the DTC memory, not while it steps. What a UDS",
        "  answer costs beyond OBD is its view (profiled: the DTC memory's copy, `to_dict` and",
        "  a validating `from_dict`, was ~80 % of a 0x22 answer's handler time, built under",
        "  that lock on every request). Now only `to_dict` runs under the lock and the copy is",
        "  built outside it, only for the requests that read the memory (0x19). What is left",
        "  in the 'diagnosis thread busy' rows is the GIL, as for OBD (the handler's share in",
        "  the last table): not fixed here, it needs the step out of the GIL's way (its own",
        "  process, or numpy operations large enough to release it), not a small change.",
        "",
    ]
    if paths:
        lines += [
            "Where the service's time went: the answer path inside one process "
            "(`python -m bench.answer_path`),",
            "from the router's hand-off of a `01 0C` request frame to the first answer frame "
            "at the send function,",
            f"n = {len(paths[0][2])} each: the server as it is (its thread runs can-isotp's "
            "`TransportLayerLogic`),",
            "and can-isotp's threaded `TransportLayer` fed the same way (the server before: "
            "relay thread, worker thread,",
            "answering thread, worker again), with the process idle and with a thread "
            "stepping the shipped classifier",
            "back to back (every sample learned).",
            "",
            *answer_path_lines(paths),
            "",
        ]
    if paths and service_paths:
        lines += [
            "The same path with the running service's own handler (`Service._answer_obd`: "
            "OBD-II, and UDS",
            "through `service.uds` with the view of its snapshot) in place of the canned "
            "answer, for OBD and UDS",
            f"requests, n = {len(service_paths[0].total_ms)} each; 'handler' is the time "
            "spent inside the handler call (in the",
            "answering thread), the ratio is to the canned `ObdServer` row of the same "
            "condition above, against the same targets (an in-process floor: with the",
            "diagnosis thread busy the canned answer waits for the GIL too, so a ratio met",
            "there does not say the answer did not wait; the p99 in ms does).",
            "",
            *service_path_lines(service_paths, paths, (P50_TARGET, P99_TARGET)),
            "",
        ]
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=60_000, help="frames of the unpaced flood")
    parser.add_argument("--requests", type=int, default=200, help="OBD requests per kind")
    parser.add_argument("--no-write", action="store_true", help="print only")
    parser.add_argument(
        "--hub-only", action="store_true", help="only the hub comparison (section 5), printed"
    )
    args = parser.parse_args(argv)
    if args.hub_only:
        floor = answer_paths()
        print("\n".join(hub_section(hub_run(args.requests), floor, service_answer_paths())))
        return 0
    command = "python -m bench.service_bench"
    with tempfile.TemporaryDirectory() as scratch:
        rig = Rig(Path(scratch) / "flood")
        try:
            throughputs = [flood(rig, sensor_frames(args.frames), None, "unpaced")]
            print(throughputs[-1])
            idle = latencies(rig, "idle bus", args.requests)
            loaded, paced = under_load(rig, args.requests, SATURATED_BUS_FPS)
            throughputs.append(paced)
            print(paced)
        finally:
            rig.close()
        detections = []
        for i, fault in enumerate(DETECTION_CASES):
            detections.append(detection(fault, Path(scratch) / f"det{i}"))
            print(detections[-1])
        sampling = [
            sampling_run(mode, fault, Path(scratch) / f"sampling-{mode}-{i}", run_s)
            for i, (fault, run_s) in enumerate(SAMPLING_CASES)
            for mode in ("mean", "latest")
        ]
        for run in sampling:
            print(run)
        hub = hub_run(args.requests)
        paths = answer_paths()
        service_paths = service_answer_paths()
        text = report(
            throughputs,
            idle + loaded,
            detections,
            sampling,
            rig.settings,
            command,
            hub,
            paths,
            service_paths,
        )
    print(text)
    if not args.no_write:
        OUT.write_text(text, encoding="utf-8")
        print(f"written to {OUT}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
