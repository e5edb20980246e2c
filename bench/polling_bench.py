"""A live car polled over OBD-II: ``python -m bench.polling_bench`` writes docs/polling-bench.md.

Three parts:

1. **Poll rate on CAN**: the real simulator as the car's engine ECU (``simulator.obd_ecu``,
   paced in real time, no broadcast frames) and the real service polling it (``Service`` with
   ``poll="can"``: bitmaps, then one 6-PID mode 01 request after the other over can-isotp) on
   a python-can ``virtual`` bus, the diagnosis thread running, for each ECU answer time
   (production ECUs: 5-50 ms). The rate is the service's answers per wall-clock second.
2. **Poll rate through an ELM327**: the real service with ``poll="elm327:PTY"`` against
   ELM327-emulator (PyPI, unmodified, batch mode on a pseudo-terminal): python-OBD asks one
   PID per request, so the rate of complete input sets is the PID rate over the PIDs polled.
3. **Diagnosis from polled PIDs** at a poll rate, on the nominal engine: a reduced grid of
   docs/robustness.md's (conditions below; every fault case of ``bench.robustness.
   fault_cases``, onset 60 s, 60 s of fault; 2 % noise). Each poll is the simulated engine's
   measurement at the poll's engine time, answered by the ECU's own code
   (``simulator.obd_ecu.mode01_answer``: J1979 bytes, 1 kPa / 1 degC / 0.4 % resolution),
   decoded by the service's poll plan (``service.bus.polled_pids``) and fed to the service's
   own assembly (``service.assembly.assemble`` with the polling settings: pipeline,
   sampler, diagnosis, DTC memory). Only the bus is left out: part 1 measures it. Two sample
   modes on the same polls: ``mean`` (the service's default for polling) and ``latest``.
   Scored with ``bench.robustness.score`` against the docs/robustness.md targets.
"""

from __future__ import annotations

import argparse
import math
import platform
import shutil
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Sequence
from pathlib import Path

import can
import numpy as np

from bench.robustness import (
    FAULT_S,
    ONSET_S,
    Cell,
    Condition,
    FaultCase,
    Trace,
    fault_cases,
    score,
)
from dbc.obd_pids import mode01_request
from dbc.states import FaultFamily
from service.assembly import assemble, live_poll_settings
from service.bus.polled_pids import plan_poll
from service.diagnostics.memory import DtcEventKind
from service.runtime import Service, ServiceCounters
from service.settings import load_settings
from simulator.broadcast import SensorBroadcaster
from simulator.modes import parse_mode
from simulator.obd_ecu import ECU_PIDS, EngineEcu, mode01_answer
from simulator.simulation import EngineSimulation

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "polling-bench.md"
NOISE = 0.02
ANSWER_TIMES_MS = (0.0, 5.0, 10.0, 20.0, 50.0)
DEFAULT_ANSWER_MS = 10.0
CONDITIONS = (
    Condition("throttle 20 deg", "throttle", "20"),
    Condition("throttle 30 deg", "throttle", "30"),
    Condition("throttle 40 deg", "throttle", "40"),
    Condition("PID sine 2.0-3.8 krpm, 30 s", "pid", "pid:sine:2.0:3.8:30"),
)
MODES = ("mean", "latest")


# --- 1. the poll rate on CAN ------------------------------------------------------------------


def measured_rate(service: Service, duration_s: float) -> tuple[float, int]:
    """Answers per wall second over ``duration_s`` once the first answer is in, and the PIDs
    each answer set has."""
    poller = service.poller
    assert poller is not None
    deadline = time.monotonic() + 30.0
    while poller.counters.answers == 0 and time.monotonic() < deadline:
        time.sleep(0.01)
    start_answers, start_s = poller.counters.answers, time.monotonic()
    time.sleep(duration_s)
    answers, elapsed = poller.counters.answers - start_answers, time.monotonic() - start_s
    return answers / elapsed, len(poller.plan.pids) if poller.plan is not None else 1


def can_rate(answer_ms: float, duration_s: float) -> dict[str, float]:
    """The service polling the simulated engine ECU for ``duration_s`` wall seconds."""
    channel = f"pollbench-{uuid.uuid4().hex[:8]}"
    engine_bus = can.Bus(interface="virtual", channel=channel)
    service_bus = can.Bus(interface="virtual", channel=channel)
    broadcaster = SensorBroadcaster(
        engine_bus, EngineSimulation(noise_fraction=NOISE, seed=1), speed=1.0, send_frames=False
    )
    ecu = EngineEcu(engine_bus, lambda: broadcaster.latest, answer_time_s=answer_ms / 1000.0)
    with tempfile.TemporaryDirectory() as state_dir:
        service = Service(service_bus, load_settings(state_dir=state_dir, poll="can"))
        ecu.start()
        broadcaster.start()
        service.start()
        try:
            rate, _ = measured_rate(service, duration_s)
            status = service.status()
        finally:
            service.stop()
            broadcaster.stop()
            ecu.stop()
            engine_bus.shutdown()
            service_bus.shutdown()
    return {
        "answer_ms": answer_ms,
        "rate_hz": rate,
        "timeouts": float(status.poll_timeouts),
        "samples": float(status.samples),
        "diagnoses": float(status.diagnoses),
    }


# --- 2. through an ELM327 (ELM327-emulator) ------------------------------------------------------


def elm327_rate(duration_s: float) -> dict[str, float] | str:
    """The service polling ELM327-emulator; a sentence instead when it cannot run here."""
    elm = shutil.which("elm", path=str(Path(sys.executable).parent)) or shutil.which("elm")
    if elm is None:
        return "ELM327-emulator is not installed (pip install ELM327-emulator)"
    with tempfile.TemporaryDirectory() as work:
        out = Path(work) / "elm.txt"
        process = subprocess.Popen(
            [elm, "-b", str(out)],
            stdin=subprocess.PIPE,
            stdout=subprocess.DEVNULL,
            cwd=work,  # it writes its elm.log into the working directory
        )
        try:
            deadline = time.monotonic() + 20.0
            while not (out.exists() and out.read_text().strip()):
                if process.poll() is not None or time.monotonic() > deadline:
                    return "ELM327-emulator did not start"
                time.sleep(0.05)
            port = out.read_text().splitlines()[0].strip()
            bus = can.Bus(interface="virtual", channel=f"elmbench-{uuid.uuid4().hex[:8]}")
            service = Service(
                bus,
                load_settings(
                    state_dir=Path(work) / "state", poll=f"elm327:{port}", poll_answer_timeout_s=1
                ),
            )
            service.start()
            try:
                rate, pids = measured_rate(service, duration_s)
                status = service.status()
            finally:
                service.stop()
                bus.shutdown()
        finally:
            assert process.stdin is not None
            process.stdin.close()
            process.terminate()
            process.wait(10)
    return {
        "pid_rate_hz": rate,
        "set_rate_hz": rate / pids,
        "pids": float(pids),
        "samples": float(status.samples),
        "diagnoses": float(status.diagnoses),
    }


def bridge_rate(duration_s: float, answer_ms: float = DEFAULT_ANSWER_MS) -> dict[str, float]:
    """The service polling through this project's ELM327 (``obd-scan elm327``'s interpreter
    on a pseudo-terminal) to the simulated engine ECU on a CAN bus: python-OBD, an ELM327's
    command set and the ECU's answer time, all real; only the adapter is emulated."""
    from scantool.elm327.bus_sender import BusSender
    from scantool.elm327.interpreter import Elm327
    from scantool.elm327.serve import PtyPort

    channel = f"bridge-{uuid.uuid4().hex[:8]}"
    engine_bus = can.Bus(interface="virtual", channel=channel)
    bridge_bus = can.Bus(interface="virtual", channel=channel)
    service_bus = can.Bus(interface="virtual", channel=f"{channel}-service")
    broadcaster = SensorBroadcaster(
        engine_bus, EngineSimulation(noise_fraction=NOISE, seed=1), speed=1.0, send_frames=False
    )
    ecu = EngineEcu(engine_bus, lambda: broadcaster.latest, answer_time_s=answer_ms / 1000.0)
    sender = BusSender(bridge_bus)
    pty = PtyPort(Elm327(sender)).start()
    ecu.start()
    broadcaster.start()
    with tempfile.TemporaryDirectory() as state_dir:
        settings = load_settings(
            state_dir=state_dir, poll=f"elm327:{pty.path}", poll_answer_timeout_s=1.0
        )
        service = Service(service_bus, settings)
        service.start()
        try:
            rate, pids = measured_rate(service, duration_s)
        finally:
            service.stop()
            pty.stop()
            sender.close()
            broadcaster.stop()
            ecu.stop()
            for bus in (engine_bus, bridge_bus, service_bus):
                bus.shutdown()
    return {"pid_rate_hz": rate, "set_rate_hz": rate / pids}


# --- 3. the diagnosis from polled PIDs ----------------------------------------------------------


def polled_cell(
    condition: Condition, case: FaultCase, rate_hz: float, seed: int, state_dir: Path
) -> dict[str, Trace]:
    """One cell polled at ``rate_hz`` (engine time), through each sample mode."""
    faults = () if case.family is FaultFamily.NONE else (case.fault(ONSET_S),)
    simulation = EngineSimulation(
        condition.params,
        mode=parse_mode(condition.mode, condition.load),
        faults=list(faults),
        noise_fraction=NOISE,
        seed=seed,
    )
    plan = plan_poll(set(ECU_PIDS))
    request = mode01_request(plan.pids)
    supported = frozenset(ECU_PIDS)
    runs = []
    for mode in MODES:
        settings = live_poll_settings(
            load_settings(state_dir=state_dir, poll="can", sample_mode=mode)
        )
        outcomes: list = []
        parts = assemble(settings, ServiceCounters(), outcomes.append)
        runs.append((mode, parts, outcomes, Trace(np.zeros(0), [], np.zeros(0), np.zeros(0))))
    end_s = ONSET_S + FAULT_S
    ends: dict[str, list[float]] = {mode: [] for mode in MODES}
    states: dict[str, list[int]] = {mode: [] for mode in MODES}
    sizes: dict[str, list[float]] = {mode: [] for mode in MODES}
    step = 1.0 / rate_hz
    t = step
    while t <= end_s + 0.5:
        simulation.advance_to(t)
        answer = mode01_answer(request, simulation.measure(), supported, False)
        assert answer is not None
        inputs = plan.inputs(answer)
        for mode, parts, outcomes, trace in runs:
            parts.pipeline.feed_inputs(t, inputs)
            for outcome in outcomes:
                for period in parts.recorder.periods(outcome):
                    events = parts.recorder.record(period)
                    for event in events:
                        if event.kind in (DtcEventKind.PENDING, DtcEventKind.CONFIRMED):
                            trace.events.append((period.end_s, event.kind.value, str(event.dtc)))
                    diagnosis = period.diagnosis
                    if diagnosis is None:
                        continue
                    ends[mode].append(period.end_s)
                    trace.family.append(diagnosis.family)
                    states[mode].append(int(diagnosis.state))
                    sizes[mode].append(float(period.size_percent or 0.0))
            outcomes.clear()
        t += step
    out = {}
    for mode, _, _, trace in runs:
        out[mode] = Trace(
            np.array(ends[mode]),
            trace.family,
            np.array(states[mode], dtype=np.int64),
            np.array(sizes[mode]),
            trace.events,
        )
    return out


def diagnosis_grid(
    rate_hz: float, conditions: Sequence[Condition], cases: Sequence[FaultCase]
) -> list[Cell]:
    cells: list[Cell] = []
    with tempfile.TemporaryDirectory() as state_dir:
        for i, condition in enumerate(conditions):
            for j, case in enumerate(cases):
                traces = polled_cell(condition, case, rate_hz, 1000 * i + j, Path(state_dir))
                for mode, trace in traces.items():
                    cells.append(score(condition, case, mode, trace, ONSET_S, ONSET_S + FAULT_S))
    return cells


def _share(num: int, den: int) -> str:
    return f"{num}/{den}"


def summary(cells: Sequence[Cell], mode: str) -> dict[str, str]:
    mine = [c for c in cells if c.config == mode]
    faulty = [c for c in mine if c.family != FaultFamily.NONE.value]
    large = [c for c in faulty if c.large]
    between = [c for c in faulty if not c.large and not c.small]
    small = [c for c in faulty if c.small]
    within = [c for c in faulty if c.confirmed_after_s is not None and c.confirmed_after_s <= 10]
    confirmed = [c for c in faulty if c.confirmed_after_s is not None]
    fam = [c.right_family for c in confirmed if c.right_family is not None]
    cls = [c.right_class for c in confirmed if c.right_class is not None]
    errors = [e for c in confirmed for e in c.size_errors]
    free = [c for c in mine if c.family == FaultFamily.NONE.value]
    hours = sum(c.fault_free_s for c in free) / 3600.0
    return {
        "large faults confirmed within 10 s": _share(sum(c in within for c in large), len(large)),
        "in-between sizes confirmed within 10 s": _share(
            sum(c in within for c in between), len(between)
        ),
        "leak 5 % and EGR 25 % confirmed": (
            f"{100.0 * sum(c.confirmed_after_s is not None for c in small) / len(small):.1f} %"
            if small
            else "-"
        ),
        "all faults confirmed (any time)": _share(len(confirmed), len(faulty)),
        "right family after confirmation (mean, min)": (
            f"{100 * np.mean(fam):.1f} % (min {100 * min(fam):.1f} %)" if fam else "-"
        ),
        "right Table 1 size class after confirmation": (
            f"{100 * np.mean(cls):.1f} % (min {100 * min(cls):.1f} %)" if cls else "-"
        ),
        "size error, median (points)": f"{np.median(errors):.2f}" if errors else "-",
        "size error, p95 (points)": f"{np.percentile(errors, 95):.2f}" if errors else "-",
        "wrong DTCs set in faulty cells": str(sum(len(c.wrong_dtcs) for c in faulty)),
        "fault-free time (h)": f"{hours:.3f}",
        "fault-free pending DTCs": str(sum(c.pending for c in free)),
        "fault-free confirmed DTCs": str(sum(c.confirmed for c in free)),
    }


TARGETS = {
    "large faults confirmed within 10 s": "all",
    "in-between sizes confirmed within 10 s": "all",
    "leak 5 % and EGR 25 % confirmed": ">= 90 %",
    "right family after confirmation (mean, min)": ">= 98 %",
    "right Table 1 size class after confirmation": ">= 95 %",
    "size error, median (points)": "<= 2.5",
    "size error, p95 (points)": "<= 5",
    "fault-free pending DTCs": "0",
    "fault-free confirmed DTCs": "0",
}


def misses(cells: Sequence[Cell], mode: str) -> list[str]:
    out = []
    for c in cells:
        if c.config != mode or c.family == FaultFamily.NONE.value:
            continue
        if c.confirmed_after_s is None or c.confirmed_after_s > 10 or c.wrong_dtcs:
            when = "never" if c.confirmed_after_s is None else f"after {c.confirmed_after_s:.1f} s"
            wrong = f", wrong DTCs {', '.join(c.wrong_dtcs)}" if c.wrong_dtcs else ""
            out.append(f"- {c.condition}, {c.case}: confirmed {when}{wrong}")
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=8.0, help="wall s per rate point")
    parser.add_argument(
        "--rate", type=float, help="poll rate of the diagnosis grid (default: part 1's rate)"
    )
    parser.add_argument("--quick", action="store_true", help="Table 1 faults only, 2 conditions")
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args(argv)
    started = time.time()
    rates = [can_rate(ms, args.duration) for ms in ANSWER_TIMES_MS]
    for r in rates:
        print(f"CAN, answer time {r['answer_ms']:g} ms: {r['rate_hz']:.1f} polls/s", flush=True)
    elm = elm327_rate(args.duration)
    print(f"ELM327: {elm}", flush=True)
    bridge = bridge_rate(args.duration)
    print(f"ELM327 bridge to the simulated ECU: {bridge}", flush=True)
    default = next(r for r in rates if r["answer_ms"] == DEFAULT_ANSWER_MS)
    grid_rate = args.rate or math.floor(default["rate_hz"])
    cases = fault_cases()
    conditions: Sequence[Condition] = CONDITIONS
    if args.quick:
        cases = [c for c in cases if "." not in c.label and "-15" not in c.label]
        conditions = (CONDITIONS[1], CONDITIONS[3])
    grid_started = time.time()
    cells = diagnosis_grid(grid_rate, conditions, cases)
    grid_s = time.time() - grid_started
    tables = {mode: summary(cells, mode) for mode in MODES}
    for key in tables["mean"]:
        print(f"{key}: " + " | ".join(f"{m} {tables[m][key]}" for m in MODES), flush=True)
    lines = [
        "# Polling a live car: poll rate and diagnosis from polled PIDs",
        "",
        f"Generated by `python -m bench.polling_bench{' --quick' if args.quick else ''}` "
        f"({time.time() - started:.0f} s wall, Python {platform.python_version()}, "
        f"{platform.machine()}, a 2-core machine shared with other work). What it runs: the "
        "module docstring of `bench/polling_bench.py`.",
        "",
        "## 1. Poll rate on CAN (virtual bus, the real simulator ECU and service)",
        "",
        "| ECU answer time | polls/s (6 PIDs each) | timeouts | samples | diagnoses |",
        "| --- | --- | --- | --- | --- |",
    ]
    lines += [
        f"| {r['answer_ms']:g} ms | {r['rate_hz']:.1f} | {r['timeouts']:.0f} | "
        f"{r['samples']:.0f} | {r['diagnoses']:.0f} |"
        for r in rates
    ]
    lines += [
        "",
        f"Each point {args.duration:g} s of wall time after the bitmaps were read; the "
        "service's diagnosis thread ran throughout (samples / diagnoses: its counts). One "
        "request is two CAN frames out (request, flow control) and two back (first and "
        "consecutive frame of the 14-byte answer), so the round trip is the answer time plus "
        "the ISO-TP hand-offs of both ends.",
        "",
        "## 2. Poll rate through an ELM327 (ELM327-emulator, unmodified)",
        "",
    ]
    if isinstance(elm, str):
        lines.append(f"Not measured: {elm}.")
    else:
        lines += [
            f"{elm['pid_rate_hz']:.1f} PID answers/s, one PID per request (python-OBD): "
            f"{elm['set_rate_hz']:.1f} complete sets of the {elm['pids']:.0f} PIDs per s; "
            f"{elm['samples']:.0f} samples, {elm['diagnoses']:.0f} diagnoses of its canned "
            "values in the run. The emulator answers at once over a pseudo-terminal; a real "
            "adapter on a car's bus takes 30-100 ms per request (serial at 38.4 kbit/s, the "
            "car's answer time), about 10-30 PIDs/s: 2-5 complete sets/s, still several "
            "per 0.5 s sample period.",
        ]
    lines += [
        "",
        "Through this project's ELM327 interpreter (`obd-scan elm327`, scantool/elm327/) on a "
        "pseudo-terminal, bridging to the simulated engine ECU on a CAN bus "
        f"({DEFAULT_ANSWER_MS:g} ms answer time): {bridge['pid_rate_hz']:.1f} PID answers/s, "
        f"{bridge['set_rate_hz']:.1f} complete sets/s. python-OBD is opened with `fast=True`, "
        "so it appends the response count (`010C1`) and the adapter returns at the first "
        "answer instead of waiting out its timeout (with `fast=False`, measured by hand: "
        "4.4 PID answers/s, less than one set per second). Part 3 is not repeated at the "
        "ELM327 rates.",
    ]
    lines += [
        "",
        f"## 3. Diagnosis from polled PIDs at {grid_rate:g} polls/s (engine time)",
        "",
        f"The CAN rate at the default {DEFAULT_ANSWER_MS:g} ms answer time; a reduced grid "
        f"of docs/robustness.md's: {len(conditions)} conditions on the nominal engine "
        f"({'; '.join(c.name for c in conditions)}) x {len(cases)} fault cases (every Table 1 "
        "state and the in-between sizes, and none), 60 s healthy then 60 s of fault, default "
        f"debouncing. {grid_s:.0f} s wall. The targets are docs/robustness.md's; its "
        "fault-free hours (>= 10 h of driving) are not run here: the fault-free cells below "
        "are only the 60 s after each learning phase, too short for a rate per hour.",
        "",
        "| figure | target | mean (default) | latest |",
        "| --- | --- | --- | --- |",
    ]
    for key in tables["mean"]:
        lines.append(
            f"| {key} | {TARGETS.get(key, '')} | {tables['mean'][key]} | {tables['latest'][key]} |"
        )
    lines += [
        "",
        "Why `latest` confirms nothing: the simulated baro sensor carries the same 2 % noise "
        "per reading as every signal (about 0.02 bar), and one reading per period makes the "
        "baro jump by more than the 0.05 bar the ambient check allows "
        "(service/features/ambient_checks.py): P2230 (baro erratic) is set and the air-path "
        "monitors wait for a plausible ambient, so no fault is diagnosed. The period mean of "
        f"about {grid_rate * 0.5:.0f} answers cuts that noise by about "
        f"{math.sqrt(grid_rate * 0.5):.0f} and the check passes. This is why the live poller "
        "keeps `sample_mode` mean (docs/service.md), unlike the PID-log replay.",
    ]
    for mode in MODES:
        missed = misses(cells, mode)
        lines += ["", f"Cells missing 'confirmed within 10 s' or with wrong DTCs, {mode}:", ""]
        lines += missed or ["- none"]
    lines.append("")
    args.out.write_text("\n".join(lines))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
