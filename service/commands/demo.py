"""``fdi-service demo``: engine simulator, diagnostic service and OBD-II scan tool in one process.

All three sit on one python-can ``virtual`` channel, each with its own bus object as separate
nodes would: the simulator's bus keeps its frames' simulated time stamps
(``preserve_timestamps``), so the service samples in engine time at whatever speed-up. The
engine runs, a fault starts part-way, and the demo prints what a user wants to see: the
measurements and the classifier's verdict every second of engine time, each DTC status change
as it happens, what the scan tool reads (modes 07 and 03, MIL status, the mode 06 fault size)
when the DTC becomes pending and confirmed, and a final read-out.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import can

from dbc.states import STATES, Fault, FaultFamily
from scantool.client import ObdClient
from scantool.decoders import DecodeError, decode_dtc_list, decode_monitor_status
from scantool.monitors import decode_test_results
from service.classifier.model_io import ModelFileError
from service.diagnostics.dtc_table import dtc_for_family
from service.diagnostics.memory import DtcEventKind
from service.obd.mode06 import MONITORS
from service.runtime import SampleReport, Service
from service.settings import SettingsError, load_settings
from simulator import options
from simulator.broadcast import SensorBroadcaster
from simulator.faults import parse_fault
from simulator.modes import OperatingMode
from simulator.simulation import EngineSimulation

__all__ = ["add_parser", "run"]

DEFAULT_FAULT = "leak:0.10"  # the paper's first fault family
DEFAULT_ONSET_S = 15.0
DEFAULT_DURATION_S = 40.0
DEFAULT_SPEED = 10.0
DEFAULT_NOISE = 0.02
RESPONSE_ID = 0x7E8
_MID_OF_FAMILY = {m.family: mid for mid, m in MONITORS.items() if m.dtc is None}


def _fault_text(text: str) -> str:
    """Check a --fault value; it is parsed with its onset in :func:`_fault`."""
    if text.strip().lower() not in ("none", "no-fault"):
        try:
            parse_fault(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def _fault(text: str, default_onset_s: float) -> Fault | None:
    if text.strip().lower() in ("none", "no-fault"):
        return None
    return parse_fault(text if "@" in text else f"{text}@{default_onset_s}")


def add_parser(sub: Any, summary: str) -> argparse.ArgumentParser:
    parser: argparse.ArgumentParser = sub.add_parser(
        "demo",
        help=summary,
        description=(
            "Run the engine simulator, the diagnostic service and an OBD-II scan tool on "
            "python-can's virtual bus: inject a fault part-way and watch the classifier's "
            "verdict, the DTC going pending then confirmed, and the scan tool's mode 03 / "
            "mode 06 read-out. Ends by itself."
        ),
        epilog=(
            "examples: fdi-service demo --fault egr-50-closed@10; "
            "fdi-service demo --fault pressure-sensor:1.2 --mode pid:sine:2.5:3.5:30 --speed max"
        ),
    )
    parser.add_argument(
        "--fault",
        type=_fault_text,
        default=DEFAULT_FAULT,
        metavar="FAMILY:SIZE[@TIME]|PRESET[@TIME]|none",
        help=(
            f"the fault to inject (default {DEFAULT_FAULT}): leak:0.20, egr:0.5, "
            "temp-sensor:0.8, pressure-sensor:1.2, a Table 1 preset such as egr-75-closed, "
            "or none for a fault-free run"
        ),
    )
    parser.add_argument(
        "--at",
        type=options.duration,
        default=DEFAULT_ONSET_S,
        metavar="S",
        help=f"fault onset [engine s] when --fault has no @TIME (default {DEFAULT_ONSET_S:g})",
    )
    parser.add_argument(
        "--duration",
        type=options.duration,
        default=DEFAULT_DURATION_S,
        metavar="S",
        help=f"engine seconds to run (default {DEFAULT_DURATION_S:g})",
    )
    parser.add_argument(
        "--mode",
        type=options.mode,
        default=None,
        metavar="PROFILE|pid:PROFILE",
        help="operating mode: throttle profile (30, step:22:38@5, sine:25:35:20) or a speed "
        "reference under PID (pid:3.0, pid:sine:2.5:3.5:30); default constant 30 deg",
    )
    parser.add_argument(
        "--speed",
        type=options.speed,
        default=DEFAULT_SPEED,
        metavar="N",
        help=f"times faster than real time, or max (default {DEFAULT_SPEED:g})",
    )
    parser.add_argument(
        "--noise",
        type=options.noise,
        default=DEFAULT_NOISE,
        metavar="FRACTION",
        help=f"measurement noise, fraction of each signal (Sec. 5.1; default {DEFAULT_NOISE})",
    )
    parser.add_argument("--seed", type=int, default=1, help="noise seed (default 1)")
    parser.add_argument("--model", type=Path, metavar="FILE", help="classifier model file")
    parser.add_argument(
        "--state-dir",
        type=Path,
        metavar="DIR",
        help="keep the service's state here (default: a fresh temporary directory)",
    )
    parser.set_defaults(func=run)
    return parser


class _Console:
    """What the demo prints, from the service's diagnosis thread and the main thread."""

    def __init__(self) -> None:
        self.lock = threading.Lock()

    def say(self, text: str = "") -> None:
        with self.lock:
            print(text, flush=True)


def _verdict(report: SampleReport) -> str:
    diagnosis = report.diagnosis
    if report.communication_lost or diagnosis is None:
        return "no sample: sensor frames stale"
    if diagnosis.unknown:
        return "unknown input (unlike every trained state)"
    return STATES[diagnosis.state].name


class _Scan:
    """The scan tool's side: requests over ISO-TP, bytes and their meaning printed."""

    def __init__(self, client: ObdClient, console: _Console) -> None:
        self.client = client
        self.console = console

    def ask(self, payload: bytes, what: str) -> bytes | None:
        start = time.perf_counter()
        answers = self.client.request(payload, ecu=RESPONSE_ID)
        elapsed_ms = (time.perf_counter() - start) * 1000
        if not answers:
            self.console.say(f"    scan  7E0 {payload.hex(' ')}  -> no answer  ({what})")
            return None
        data = answers[0].payload
        shown = data.hex(" ") if len(data) <= 12 else data[:12].hex(" ") + " ..."
        self.console.say(
            f"    scan  7E0 {payload.hex(' '):<6} -> 7E8 {shown:<38} {elapsed_ms:4.1f} ms  {what}"
        )
        return data

    def dtcs(self, mode: int, label: str) -> list[str]:
        data = self.ask(bytes([mode]), label)
        try:
            listed = decode_dtc_list(data) if data else []
        except DecodeError:
            listed = []
        codes = [f"{d['code']} {d['description'] or ''}".strip() for d in listed]
        self.console.say(f"          {label}: {', '.join(codes) if codes else 'none'}")
        return [d["code"] for d in listed]

    def monitor_status(self) -> None:
        data = self.ask(b"\x01\x01", "PID 01 monitor status")
        if data and len(data) >= 6:
            status = decode_monitor_status(data[2:6])
            self.console.say(
                f"          MIL {'ON' if status.mil_on else 'off'}, {status.dtc_count} DTC(s)"
            )

    def fault_size(self, family: FaultFamily) -> float | None:
        mid = _MID_OF_FAMILY.get(family)
        if mid is None:
            return None
        data = self.ask(bytes([0x06, mid]), f"mode 06 MID {mid:02X} {MONITORS[mid].name}")
        if not data or len(data) < 10:
            return None
        result = decode_test_results(data[1:])[0]
        verdict = "pass" if result.passed else "FAIL"
        self.console.say(
            f"          fault size test: {result.value:+.2f} {result.unit}  "
            f"(limits {result.minimum:g} .. {result.maximum:g}) {verdict}"
        )
        return result.value


def run(args: argparse.Namespace) -> int:
    console = _Console()
    fault = _fault(args.fault, args.at)
    if fault is not None and fault.onset_s >= args.duration:
        print(
            f"fdi-service demo: the fault starts at {fault.onset_s:g} s, after the end of the "
            f"{args.duration:g} s run; use a longer --duration",
            file=sys.stderr,
        )
        return 2
    with tempfile.TemporaryDirectory(prefix="fdi-demo-") as scratch:
        state_dir = args.state_dir or Path(scratch)
        try:
            settings = load_settings(state_dir=state_dir, model=args.model)
        except SettingsError as exc:
            print(f"fdi-service demo: {exc}", file=sys.stderr)
            return 2
        channel = f"fdi-demo-{uuid.uuid4().hex[:8]}"
        with (
            can.Bus(interface="virtual", channel=channel, preserve_timestamps=True) as engine_bus,
            can.Bus(interface="virtual", channel=channel) as service_bus,
            can.Bus(interface="virtual", channel=channel) as scan_bus,
        ):
            try:
                service = Service(service_bus, settings)
            except (ModelFileError, SettingsError, ValueError) as exc:
                print(f"fdi-service demo: {exc}", file=sys.stderr)
                return 2
            try:
                return _demo(args, console, fault, service, engine_bus, scan_bus)
            except KeyboardInterrupt:  # Ctrl-C: the parts have been stopped on the way out
                print("fdi-service demo: interrupted", file=sys.stderr)
                return 130


def _demo(
    args: argparse.Namespace,
    console: _Console,
    fault: Fault | None,
    service: Service,
    engine_bus: can.BusABC,
    scan_bus: can.BusABC,
) -> int:
    simulation = EngineSimulation(
        mode=args.mode, faults=[fault] if fault else [], noise_fraction=args.noise, seed=args.seed
    )
    broadcaster = SensorBroadcaster(engine_bus, simulation, speed=args.speed)
    mode = args.mode or simulation.mode
    speed = "as fast as possible" if math.isinf(args.speed) else f"at {args.speed:g}x real time"
    console.say("airpath-fdi demo: engine simulator + diagnostic service + OBD-II scan tool")
    console.say(f"  one python-can virtual bus, {args.duration:g} s of engine time {speed}")
    console.say(f"  operating mode: {_describe_mode(mode)}, noise {args.noise * 100:g} %")
    console.say(f"  classifier: {service.model_origin}")
    if fault is None:
        console.say("  no fault injected: the service should set no DTC")
    else:
        console.say(
            f"  fault: {_describe_fault(fault)} from t = {fault.onset_s:g} s"
            f" (expected DTC {dtc_for_family(fault.family)})"
        )
    console.say()
    console.say(
        "  t [s]  throttle   MAP [bar]  T_i [K]  speed [rpm]  classifier verdict"
        "                 size [%]"
    )

    triggers: list[tuple[DtcEventKind, str]] = []
    trigger_ready = threading.Event()
    last_verdict = [""]

    def observe(report: SampleReport) -> None:
        verdict = _verdict(report)
        on_second = abs(report.end_s - round(report.end_s)) < 1e-6
        if verdict != last_verdict[0] or on_second:
            sample = report.sample
            size = report.diagnosis.size_estimate_percent if report.diagnosis else 0.0
            if sample is not None:
                console.say(
                    f"  {report.end_s:5.1f}  {sample.throttle_deg:6.1f}°   "
                    f"{sample.manifold_pressure_bar:7.3f}   {sample.manifold_temperature_k:6.1f}"
                    f"   {sample.engine_speed_krpm * 1000:7.0f}     {verdict:<33}"
                    f"{size:+7.1f}" + ("  <- changed" if verdict != last_verdict[0] else "")
                )
            else:
                console.say(f"  {report.end_s:5.1f}  {verdict}")
            last_verdict[0] = verdict
        for event in report.events:
            if event.kind in (DtcEventKind.PENDING, DtcEventKind.CONFIRMED):
                text = event.dtc.text if event.dtc else ""
                extra = ", MIL on" if event.kind is DtcEventKind.CONFIRMED else ""
                console.say(
                    f"  >>> t = {report.end_s:.1f} s: DTC {event.dtc} {event.kind.value}"
                    f"{extra}: {text}"
                )
                triggers.append((event.kind, str(event.dtc)))
                trigger_ready.set()

    service.add_observer(observe)
    wall_start = time.monotonic()
    with ObdClient(scan_bus) as client:
        scan = _Scan(client, console)
        service.start()
        try:
            broadcaster.start(duration_s=args.duration)
            while broadcaster.running or trigger_ready.is_set():
                if trigger_ready.wait(0.05):
                    trigger_ready.clear()
                    while triggers:
                        kind, _ = triggers.pop(0)
                        if kind is DtcEventKind.PENDING:
                            scan.dtcs(0x07, "mode 07 pending DTCs")
                        else:
                            scan.monitor_status()
                            scan.dtcs(0x03, "mode 03 confirmed DTCs")
                            if fault is not None:
                                scan.fault_size(fault.family)
            broadcaster.wait()
            service.wait_for_sample(math.floor(broadcaster.t_s / 0.5) * 0.5, timeout_s=5.0)
            console.say()
            console.say(f"final read-out at t = {broadcaster.t_s:.1f} s (engine time):")
            scan.monitor_status()
            confirmed = scan.dtcs(0x03, "mode 03 confirmed DTCs")
            scan.dtcs(0x07, "mode 07 pending DTCs")
            scan.dtcs(0x0A, "mode 0A permanent DTCs")
            size = scan.fault_size(fault.family) if fault is not None else None
            scan.ask(b"\x09\x02", "mode 09 VIN")
        finally:
            broadcaster.stop()
            service.stop()
    console.say()
    counters = service.status()
    console.say(
        f"service: {counters.frames} frames, {counters.bad_frames} bad, {counters.samples} "
        f"samples, {counters.diagnoses} diagnoses, {counters.obd_requests} OBD requests, "
        f"{counters.obd_answers} answers; {time.monotonic() - wall_start:.1f} s wall"
    )
    console.say(_summary(fault, confirmed, size))
    return 0


def _summary(fault: Fault | None, confirmed: list[str], size: float | None) -> str:
    if fault is None:
        return (
            "result: no DTC, as expected for a fault-free run"
            if not confirmed
            else f"result: false alarm, DTC(s) {', '.join(confirmed)} with no fault injected"
        )
    expected = str(dtc_for_family(fault.family))
    if expected not in confirmed:
        found = ", ".join(confirmed) or "no DTC"
        return f"result: the {fault.family.value} fault was not confirmed as {expected} ({found})"
    estimate = f"{size:+.1f} %" if size is not None else "n/a"
    return (
        f"result: {fault.family.value} fault confirmed as {expected}; fault size read by mode 06 "
        f"{estimate}, injected {fault.size_percent:+.1f} %"
    )


def _describe_mode(mode: OperatingMode) -> str:
    profile = mode.speed_reference if mode.closed_loop else mode.throttle
    assert profile is not None  # an operating mode has exactly one of them
    fields = ", ".join(f"{k}={v}" for k, v in profile.model_dump().items() if k != "kind")
    what = "speed reference [krpm] under PID" if mode.closed_loop else "throttle [deg]"
    return f"{what} {profile.model_dump().get('kind')} ({fields})"


def _describe_fault(fault: Fault) -> str:
    size = fault.size_percent
    if fault.family is FaultFamily.LEAK:
        return f"intake air leak of {size:g} % of the air intake"
    if fault.family is FaultFamily.EGR:
        return f"EGR valve stuck {size:g} % closed"
    sensor = "temperature" if fault.family is FaultFamily.TEMP_SENSOR else "pressure"
    way = "over" if size > 0 else "under"
    return f"manifold {sensor} sensor reading {abs(size):g} % {way}"
