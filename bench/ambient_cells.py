"""Altitude and weather cells of ``python -m bench.robustness`` (issue 19).

The same cells as the sea-level grid (bench/robustness.py: a condition, 60 s healthy, then a
fault for 60 s or none, scored alike), and hours of fault-free driving, with the engine in
another ambient (``simulator.modes.Ambient``: pressure and temperature profiles), for the
service's configuration only (residual front end, trims and on-line adaptation:
``residual-adaptive``; the other three configurations are left out of these cells for run
time). Every cell has the ambient sensors a vehicle would send (engine.dbc's Ambient frame
0x122, 100 ms, the ambient sensors' own noise per frame, ``simulator.simulation.
ambient_noise_std``: 0.05 kPa and 0.1 K; quantised as cantools encodes it) and runs either

- **with the baro sensor**: barometric pressure and ambient temperature mapped, or
- **without** (learnt baro): only the ambient temperature mapped; the service learns baro
  from MAP (``service.features.ambient.BaroLearner``) with the default ``baro_source``
  (``auto``).

The simulator has no engine-off state (``simulate_frames`` starts each engine at its steady
state), so every cell begins, as the service's integration tests do
(tests/service/ambient_drive.py), with a **key-on phase** of :data:`KEY_ON_S` written here:
the frames an ECU sends between key-on and cranking (speed 0, throttle closed, the manifold
at the ambient pressure and temperature with the simulator's 2 % noise per frame on MAP
and manifold temperature, the Ambient frame with its own noise as while driving). The
simulated run follows it; times reported are the simulation's (the key-on phase is at -4..0 s).

Each engine's samples go through the service's own ambient path, in two passes:

1. the vectorised sampler (:func:`bench.robustness.period_samples`, checked against the
   service's ``SampleAssembler`` with the ambient inputs as its optional signals) gives the
   period means; each engine's ``AmbientMonitor`` (the service's class, with no air-path
   DTC held: a pre-pass) gives every sample's p_a, T_a and readiness;
2. the residual front end runs once for the whole batch with those per-row p_a and T_a
   (restarted where the engines start running, as the recorder restarts it after a
   not-running sample), and each engine's samples go through the service's recorder
   (``offline_recorder`` with an ``AmbientMonitor``: the real learner, checks, DTC hold and
   ambient DTCs) with the batch residuals. Every sample's ambient inputs in the recorder
   are compared with the pre-pass's: where one differs (an air-path DTC held the learner,
   an ambient DTC made a sensor unusable), that engine is run again through the service's
   path alone (the recorder's own front end on the sample's real inputs), and the report
   counts such engines. :func:`check_residuals` compares the batch residuals with the
   scalar front end's on the first and last engine of each batch.
"""

from __future__ import annotations

import argparse
import copy
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from bench import robustness as rb
from dbc.states import FaultFamily
from infra.atomic_file import write_text_atomically
from service.assembly import offline_recorder
from service.bus.sampling import Sample
from service.diagnostics.dtc_table import FAMILY_DTC
from service.diagnostics.memory import DtcEventKind
from service.engine_monitor import ENGINE_RUNNING_KRPM
from service.features.ambient_monitor import AmbientMonitor, BaroSourceSetting
from service.features.nominal_engine import NominalEngine
from service.features.residuals import ResidualFrontEnd
from simulator.batch import EngineRun
from simulator.engines import production_batch
from simulator.frame_traces import FrameTraces, simulate_frames
from simulator.modes import Ambient, parse_ambient_pressure, parse_ambient_temperature
from simulator.simulation import Measurement, ambient_noise_std, reference_measurement
from simulator.sweep import Sweep

CONFIG = "residual-adaptive"
KEY_ON_S = 4.0
"""Engine-off key-on phase before each simulated run (s): the learner's 2 s settle and the
mean of the samples that follow (tests/service/test_ambient_service.py uses the same)."""
AMBIENT_COLUMNS = Measurement.AMBIENT_COLUMNS  # barometric_pressure_bar, ambient_temperature_k
CELSIUS = 273.15
BARO = {"sensor": "baro sensor", "learnt": "learnt baro", "auto": "learnt baro, auto"}
"""How a cell's vehicle gets p_a: its baro sensor (``baro_source = auto``, the default);
no baro sensor and ``baro_source = learnt`` (the setting docs/diagnosis.md gives for it:
the monitors wait for a baro learnt in this drive cycle, and no longer than
``learnt_baro_max_age_s``, 150 s, after its last update); no baro sensor and the default
``auto`` (the learnt value however old)."""
DRIVE_S = 1200.0  # each fault-free drive: 20 min (a 1,500 m climb takes 20 min)
DRIVES = 32
"""Fault-free drives (each with and without the baro sensor): 32 x 19 min counted after the
learning phase, 10.1 h, the issue's "at least 10 h"."""
SECTION = "## Altitude and weather (issue 19)"


def drive_plan(quick: bool) -> tuple[int, float]:
    """The fault-free drives' count and length (s): :data:`DRIVES` of :data:`DRIVE_S`, or
    two of 3 min for ``--quick``."""
    return (2, 180.0) if quick else (DRIVES, DRIVE_S)


def standard_pressure_bar(altitude_m: float) -> float:
    """The ICAO standard atmosphere's pressure at ``altitude_m`` (bar)."""
    return 1.01325 * (1.0 - 2.25577e-5 * altitude_m) ** 5.25588


def _bar(altitude_m: float) -> float:
    return round(standard_pressure_bar(altitude_m), 4)


@dataclass(frozen=True)
class AmbientCase:
    """An ambient a cell runs in: pressure and temperature profiles (simulator texts) and
    whether the vehicle has a baro sensor."""

    name: str
    group: str
    pressure: str
    temperature: str
    baro: str = "sensor"
    off_grid: bool = False
    """An independent check: an altitude or temperature other than the issue's."""

    def ambient(self) -> Ambient:
        return Ambient(
            pressure=parse_ambient_pressure(self.pressure),
            temperature=parse_ambient_temperature(self.temperature),
        )

    @property
    def label(self) -> str:
        return f"{self.name}, {BARO[self.baro]}" + (" (off-grid check)" if self.off_grid else "")


def _c(celsius: float) -> str:
    return f"{celsius + CELSIUS:.2f}"


# A road climb of 1,500 m in 20 min at 1,500 m: about 1.25e-4 bar/s, 0.015 bar over a cell.
_CLIMB_RATE = (standard_pressure_bar(750.0) - standard_pressure_bar(2250.0)) / 1200.0


def _travel(start_bar: float, rate_bar_s: float) -> str:
    end = start_bar + rate_bar_s * (rb.ONSET_S + rb.FAULT_S)
    return f"ramp:{start_bar:.4f}:{end:.4f}:0:{rb.ONSET_S + rb.FAULT_S:g}"


def ambient_grid(quick: bool = False) -> list[tuple[AmbientCase, list[rb.Condition]]]:
    """The fault cells' ambients, each with its operating conditions: the issue's targets
    (2,000 m with and without the baro sensor, -20 and +45 degC) on three conditions, the
    other altitudes and temperatures, a climb and a descent at a road's rate, learnt baro at
    2,500 m and the off-grid checks on one."""
    batch = production_batch(5, seed=rb.BATCH_SEED)
    pid = rb.Condition("PID sine 2.0-3.8 krpm, 30 s", "pid", "pid:sine:2.0:3.8:30")
    three = [
        rb.Condition("throttle 24 deg", "throttle", "24"),
        pid,
        rb.Condition(
            "batch engine 3, PID sine 2.0-3.8 krpm", "batch", "pid:sine:2.0:3.8:30", params=batch[2]
        ),
    ]
    one = [pid]
    warm, sea, high = _c(25.0), f"{_bar(0)}", f"{_bar(2000)}"
    climb = _travel(_bar(1450), -_CLIMB_RATE)
    grid = [
        (AmbientCase("2,000 m, +25 degC", "altitude", high, warm), three),
        (AmbientCase("2,000 m, +25 degC", "learnt", high, warm, baro="learnt"), three),
        (AmbientCase("0 m, -20 degC", "temperature", sea, _c(-20.0)), three),
        (AmbientCase("0 m, +45 degC", "temperature", sea, _c(45.0)), three),
        (AmbientCase("0 m, +25 degC", "altitude", sea, warm), one),
        (AmbientCase("900 m, +25 degC", "altitude", f"{_bar(900)}", warm), one),
        (AmbientCase("2,500 m, +25 degC", "altitude", f"{_bar(2500)}", warm), one),
        (AmbientCase("0 m, -5 degC", "temperature", sea, _c(-5.0)), one),
        (AmbientCase("2,000 m, -20 degC", "temperature", high, _c(-20.0)), one),
        (AmbientCase("2,500 m, -5 degC", "learnt", f"{_bar(2500)}", _c(-5.0), "learnt"), one),
        (AmbientCase("climbing through 1,500 m", "climb", climb, _c(15.0)), one),
        (AmbientCase("climbing through 1,500 m", "climb", climb, _c(15.0), "learnt"), one),
        (
            AmbientCase(
                "descending through 1,500 m", "climb", _travel(_bar(1550), _CLIMB_RATE), _c(15.0)
            ),
            one,
        ),
        (AmbientCase("1,300 m, +8 degC", "off-grid", f"{_bar(1300)}", _c(8.0), off_grid=True), one),
        (
            AmbientCase("1,300 m, +8 degC", "off-grid", f"{_bar(1300)}", _c(8.0), "learnt", True),
            one,
        ),
        (AmbientCase("400 m, +36 degC", "off-grid", f"{_bar(400)}", _c(36.0), off_grid=True), one),
    ]
    if quick:
        return [(case, [pid]) for case, _ in grid[:3]]
    return grid


def _deg(celsius: float) -> str:
    return f"{celsius:+.0f} degC"


def drive_ambients(count: int) -> list[AmbientCase]:
    """Fault-free drives' ambients spread over 0-2,500 m and -20..+45 degC: climbs and
    descents of 1,500 m in 20 min (and the issue's 1.013 -> 0.75 bar in 20 min), constant
    altitudes, up and down again; the temperature constant, or on every third climb or
    descent changing 6.5 K per km (the standard lapse rate)."""
    d = f"{DRIVE_S:g}"
    pressures = [
        ("climb 0 -> 1,500 m", f"ramp:{_bar(0)}:{_bar(1500)}:0:{d}", 1500.0),
        ("descent 2,500 -> 1,000 m", f"ramp:{_bar(2500)}:{_bar(1000)}:0:{d}", -1500.0),
        ("2,500 m", f"{_bar(2500)}", 0.0),
        ("climb 1,000 -> 2,500 m", f"ramp:{_bar(1000)}:{_bar(2500)}:0:{d}", 1500.0),
        ("0 m", f"{_bar(0)}", 0.0),
        ("climb 1.013 -> 0.75 bar (0 -> 2,500 m)", f"ramp:1.013:0.75:0:{d}", 2500.0),
        ("2,000 m", f"{_bar(2000)}", 0.0),
        ("descent 1,500 -> 0 m", f"ramp:{_bar(1500)}:{_bar(0)}:0:{d}", -1500.0),
        ("900 m", f"{_bar(900)}", 0.0),
        (
            "1,000 -> 2,000 m and back (10 min each way)",
            f"roundtrip:{_bar(1000)}:{_bar(2000)}:0:{DRIVE_S / 2:g}",
            0.0,
        ),
    ]
    temperatures = [-20.0, 45.0, -5.0, 25.0, 35.0, -12.0, 10.0, 0.0, 40.0, 18.0, -18.0, 30.0]
    out = []
    for k in range(count):
        where, pressure, climb_m = pressures[k % len(pressures)]
        t0 = temperatures[(7 * k) % len(temperatures)]
        t1 = min(max(t0 - 6.5e-3 * climb_m, -20.0), 45.0)
        if climb_m and k % 3 == 0 and t1 != t0:
            temperature, what = f"ramp:{_c(t0)}:{_c(t1)}:0:{d}", f"{_deg(t0)} -> {_deg(t1)}"
        else:
            temperature, what = _c(t0), _deg(t0)
        out.append(AmbientCase(f"{where}, {what}", "drive", pressure, temperature))
    return out


# --- key-on, samples and the ambient pre-pass ---------------------------------------------------


def with_key_on(traces: FrameTraces, key_on_s: float = KEY_ON_S) -> FrameTraces:
    """``traces`` with ``key_on_s`` of engine-off frames before them (times shifted by
    ``key_on_s``; the fault truth arrays stay on the simulation's clock): speed 0, throttle
    0, the manifold at the run's starting ambient pressure and temperature with the
    simulator's 2 % noise per frame (of its reference measurement, as for its own frames),
    the Ambient frame as the simulator sends it (its sensors' own noise). Each engine's
    key-on noise is its own generator's, seeded by its run's seed."""
    times_s: dict[str, np.ndarray] = {}
    values: dict[str, np.ndarray] = {}
    n = len(traces.runs)
    start = [
        (
            r.ambient.pressure_profile(r.params)(0.0),
            r.ambient.temperature_profile(r.params)(0.0),
        )
        for r in traces.runs
    ]
    reference = [reference_measurement(r.params) for r in traces.runs]
    rngs = [np.random.default_rng([19, 0 if r.seed is None else r.seed]) for r in traces.runs]
    for column, cycle in traces.cycles_ms.items():
        if column not in traces.values:
            continue
        ticks = np.arange(0, int(round(key_on_s * 1000)), cycle) / 1000.0
        on = np.empty((n, ticks.size))
        for k, run in enumerate(traces.runs):
            p_a, t_a = start[k]
            noise = run.noise_fraction
            if column in ("throttle_deg", "engine_speed_krpm"):
                on[k] = 0.0
                continue
            if column == "manifold_pressure_bar":
                mean, std = p_a, abs(reference[k].manifold_pressure_bar) * noise
            elif column == "manifold_temperature_k":
                mean, std = t_a, abs(reference[k].manifold_temperature_k) * noise
            elif column == "barometric_pressure_bar":
                mean, std = p_a, float(ambient_noise_std(noise)[0])
            else:
                mean, std = t_a, float(ambient_noise_std(noise)[1])
            on[k] = mean + std * rngs[k].standard_normal(ticks.size)
        times_s[column] = np.concatenate([ticks, traces.times_s[column] + key_on_s])
        values[column] = np.concatenate([on, traces.values[column]], axis=1)
    return replace(traces, times_s=times_s, values=values)


def _optional(baro: str) -> tuple[str, ...]:
    return AMBIENT_COLUMNS if baro == "sensor" else AMBIENT_COLUMNS[1:]


def _monitor(baro: str) -> AmbientMonitor:
    return AmbientMonitor(
        NominalEngine(),
        BaroSourceSetting.LEARNT if baro == "learnt" else BaroSourceSetting.AUTO,
        has_baro_sensor=baro == "sensor",
        has_temperature_sensor=True,
    )


def _sample(x: np.ndarray, ambient: np.ndarray, end_s: float, baro: str) -> Sample:
    optional: tuple[tuple[str, float], ...] = (("ambient_temperature_k", float(ambient[1])),)
    if baro == "sensor":
        optional = (("ambient_pressure_bar", float(ambient[0])), *optional)
    return Sample(end_s - rb.PERIOD_S, end_s, (x[0], x[1], x[2], x[3]), (), optional)


def check_ambient_sampler(
    traces: FrameTraces,
    quantise: dict[str, tuple[float, float]],
    x: np.ndarray,
    ambient: np.ndarray,
    k: int,
    baro: str,
) -> None:
    """Engine k's vectorised samples, ambient included, equal the service's
    SampleAssembler's (to rounding)."""
    reference = rb.service_samples(traces, k, quantise, _optional(baro))
    expected = np.array([s.x_raw for s in reference])
    columns = [i for i, c in enumerate(AMBIENT_COLUMNS) if c in _optional(baro)]
    optional = np.array([[v for _, v in s.optional] for s in reference])
    ok = len(expected) == x.shape[1] and np.allclose(x[k], expected, rtol=1e-12, atol=1e-12)
    ok = ok and np.allclose(ambient[k][:, columns], optional, rtol=1e-12, atol=1e-12)
    if not ok:
        raise AssertionError(f"vectorised samples differ from SampleAssembler's on engine {k}")


@dataclass(frozen=True)
class Inputs:
    """One engine's ambient inputs per sample, as its AmbientMonitor gave them."""

    pressure_bar: np.ndarray
    temperature_k: np.ndarray
    ready: np.ndarray


def ambient_prepass(job: tuple[np.ndarray, np.ndarray, np.ndarray, str]) -> Inputs:
    """One engine's ambient inputs (a pre-pass: no air-path DTC held, no ambient DTC
    stored; the recorder's pass checks that assumption sample by sample)."""
    x, ambient, ends, baro = job
    monitor = _monitor(baro)
    n = len(ends)
    pressure, temperature, ready = np.empty(n), np.empty(n), np.zeros(n, dtype=bool)
    for i in range(n):
        sample = _sample(x[i], ambient[i], float(ends[i]), baro)
        step = monitor.update(
            sample.end_s,
            sample.x_raw,
            ambient_pressure_bar=sample.ambient_pressure_bar,
            ambient_temperature_k=sample.ambient_temperature_k,
        )
        pressure[i] = step.inputs.pressure_bar
        temperature[i] = step.inputs.temperature_k
        ready[i] = step.inputs.ready
    return Inputs(pressure, temperature, ready)


def check_residuals(
    x: np.ndarray, inputs: Inputs, residuals: np.ndarray, first: int, count: int = 120
) -> None:
    """One engine's batch residuals equal the scalar front end's on the same inputs (its
    first ``count`` running samples: the scalar path costs some 5 ms a sample)."""
    front_end = ResidualFrontEnd()
    for i in range(first, min(first + count, len(x))):
        r = front_end(x[i], inputs.pressure_bar[i], inputs.temperature_k[i])
        if not np.allclose(r, residuals[i], rtol=1e-12, atol=1e-12):
            raise AssertionError(f"batch residuals differ from the scalar front end at {i}")


# --- the recorder's pass -------------------------------------------------------------------------


@dataclass(frozen=True)
class AmbientTrace:
    trace: rb.Trace
    rerun: bool
    """The pre-pass's inputs differed somewhere: run again through the service's path."""
    not_ready: int
    """Running samples with ambient not ready (the monitors deferred)."""
    ambient_dtcs: tuple[str, ...] = ()


def _record(
    x: np.ndarray,
    ambient: np.ndarray,
    ends: np.ndarray,
    baro: str,
    residuals: np.ndarray | None,
    inputs: Inputs | None,
) -> tuple[rb.Trace, bool, int]:
    """The service's recorder on one engine's samples (``residuals`` None: its own front
    end). Returns the trace, whether it ran through (False: the recorder's ambient inputs
    differed from ``inputs``), and the running samples not ready."""
    classifier = copy.deepcopy(rb._models().residual)
    recorder = offline_recorder(classifier, trims=True, ambient=_monitor(baro))
    classifier.adapt = True
    classifier.reset()
    n = len(ends)
    trace = rb.Trace(ends - KEY_ON_S, [], np.zeros(n, dtype=np.int64), np.zeros(n))
    not_ready = 0
    for i in range(n):
        sample = _sample(x[i], ambient[i], float(ends[i]), baro)
        period = recorder.classify(sample, None if residuals is None else residuals[i])
        assert period is not None and period.ambient is not None
        got = period.ambient.inputs
        if inputs is not None and not (
            got.pressure_bar == inputs.pressure_bar[i]
            and got.temperature_k == inputs.temperature_k[i]
            and got.ready == bool(inputs.ready[i])
        ):
            return trace, False, not_ready
        for event in recorder.record(period):
            if event.kind in (DtcEventKind.PENDING, DtcEventKind.CONFIRMED):
                trace.events.append((float(ends[i]) - KEY_ON_S, event.kind.value, str(event.dtc)))
        if period.step is None:  # engine not running: nothing diagnosed
            trace.family.append(FaultFamily.NONE)
            continue
        not_ready += not got.ready
        trace.family.append(period.step.diagnosis.family)
        trace.state[i] = period.step.diagnosis.state
        trace.size[i] = period.step.size_percent
    return trace, True, not_ready


def ambient_engine(job: AmbientJob) -> AmbientTrace:
    """One engine through the service's recorder with the batch residuals; again through
    the service's own front end if the recorder's ambient inputs differ from the pre-pass's."""
    x, ambient, residuals, ends, inputs, baro = job
    trace, through, not_ready = _record(x, ambient, ends, baro, residuals, inputs)
    if not through:
        trace, _, not_ready = _record(x, ambient, ends, baro, None, None)
    air_path = {str(d) for d in FAMILY_DTC.values()} | {"P1110"}
    codes = {code for _, _, code in trace.events} - air_path
    return AmbientTrace(trace, not through, not_ready, tuple(sorted(codes)))


AmbientJob = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, Inputs, str]
"""One engine's samples, ambient readings, batch residuals, period ends, pre-pass inputs
and how it gets baro (:data:`BARO`): what :func:`ambient_engine` runs."""


def ambient_jobs(
    runs: Sequence[EngineRun],
    baro: Sequence[str],
    duration_s: float,
    sweep: Sweep | None = None,
) -> list[AmbientJob]:
    """The runs (one batch) simulated after their key-on phase, sampled, their ambient
    inputs from the pre-pass and their residuals from the batch front end (module
    docstring), checked against the service's sampler and scalar front end on the first
    and last engine."""
    quantise = rb._quantiser()
    traces = with_key_on(simulate_frames(runs, duration_s))
    x, ends = rb.period_samples(traces, quantise)
    ambient, _ = rb.period_samples(traces, quantise, AMBIENT_COLUMNS)
    for k in (0, len(x) - 1):
        check_ambient_sampler(traces, quantise, x, ambient, k, baro[k])
    del traces
    running = np.asarray(x[:, :, 3] >= ENGINE_RUNNING_KRPM)
    on = int(round(KEY_ON_S / rb.PERIOD_S))
    if running[:, :on].any() or not running[:, on:].all():
        raise AssertionError("the engines must run from the end of the key-on phase on")
    jobs = [(x[k], ambient[k], ends, baro[k]) for k in range(len(x))]
    if sweep is None:
        inputs = [ambient_prepass(job) for job in jobs]
    else:
        inputs = list(sweep.map(ambient_prepass, jobs, chunksize=8))
    pressure = np.stack([i.pressure_bar for i in inputs])
    temperature = np.stack([i.temperature_k for i in inputs])
    # The recorder restarts the front end on each not-running sample: here it starts at the
    # first running one.
    front_end = ResidualFrontEnd()
    residuals = np.zeros(x.shape)
    for i in range(on, len(ends)):
        residuals[:, i] = front_end(x[:, i, :], pressure[:, i], temperature[:, i])
    for k in (0, len(x) - 1):
        check_residuals(x[k], inputs[k], residuals[k], on)
    return [(x[k], ambient[k], residuals[k], ends, inputs[k], baro[k]) for k in range(len(x))]


def run_ambient_engines(
    runs: Sequence[EngineRun],
    baro: Sequence[str],
    duration_s: float,
    sweep: Sweep | None = None,
    progress: Callable[[int], object] | None = None,
    batch: int = rb.BATCH,
) -> list[AmbientTrace]:
    """Each run (after its key-on phase) through the service's ambient path and recorder
    (module docstring), ``batch`` engines simulated together."""
    out: list[AmbientTrace] = []
    for first in range(0, len(runs), batch):
        last = min(first + batch, len(runs))
        jobs = ambient_jobs(runs[first:last], baro[first:last], duration_s, sweep)
        if sweep is None:
            out += [ambient_engine(job) for job in jobs]
        else:
            out += list(sweep.map(ambient_engine, jobs, chunksize=8))
        if progress is not None:
            progress(len(jobs))
    return out


def service_path(job: AmbientJob) -> rb.Trace:
    """The engine of ``job`` through the service's path alone: the recorder's own ambient
    monitor and front end (some 5 ms a sample at altitude): the reference of the tests."""
    x, ambient, _, ends, _, baro = job
    return _record(x, ambient, ends, baro, None, None)[0]


# --- cells ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class AmbientCell:
    """A scored cell (``cell``, as the sea-level grid's) and its ambient."""

    cell: rb.Cell
    ambient: str
    group: str
    baro: str
    off_grid: bool
    rerun: bool
    not_ready_s: float
    ambient_dtcs: tuple[str, ...]


def ambient_fault_cells(
    grid: Sequence[tuple[AmbientCase, Sequence[rb.Condition]]],
    faults: Sequence[rb.FaultCase] | None = None,
    sweep: Sweep | None = None,
    progress: Callable[[int], object] | None = None,
) -> list[AmbientCell]:
    """Every fault case (default: all) on each ambient's conditions."""
    faults = rb.fault_cases() if faults is None else list(faults)
    cells = []
    for a, (case, conditions) in enumerate(grid):
        for i, condition in enumerate(conditions):
            for j, fault in enumerate(faults):
                run = replace(
                    rb._run(
                        condition,
                        () if fault.family is FaultFamily.NONE else (fault.fault(rb.ONSET_S),),
                        rb._seed(19, a, i, j),
                    ),
                    ambient=case.ambient(),
                )
                cells.append((case, condition, fault, run))
    end_s = rb.ONSET_S + rb.FAULT_S
    traces = run_ambient_engines(
        [r for *_, r in cells], [c.baro for c, *_ in cells], end_s, sweep, progress
    )
    return [
        _cell(rb.score(condition, fault, CONFIG, t.trace, rb.ONSET_S, end_s), case, t)
        for (case, condition, fault, _), t in zip(cells, traces, strict=True)
    ]


def _cell(cell: rb.Cell, case: AmbientCase, t: AmbientTrace) -> AmbientCell:
    return AmbientCell(
        cell,
        case.name,
        case.group,
        case.baro,
        case.off_grid,
        t.rerun,
        t.not_ready * rb.PERIOD_S,
        t.ambient_dtcs,
    )


def ambient_drive_cells(
    count: int,
    duration_s: float = DRIVE_S,
    sweep: Sweep | None = None,
    progress: Callable[[int], object] | None = None,
) -> list[AmbientCell]:
    """Fault-free random PID driving (as the sea-level drives) in :func:`drive_ambients`,
    each with and without the baro sensor; counted after the learning phase."""
    drives, _ = rb.fault_free_drives(quick=False)  # the same engines and driving
    cases = drive_ambients(count)
    rows = []
    for k, case in enumerate(cases):
        condition = drives[k]
        # every drive with the baro sensor and with learnt baro; every other one also with
        # learnt baro under the default 'auto' (for run time)
        for baro in ("sensor", "learnt", "auto") if k % 2 == 0 else ("sensor", "learnt"):
            run = replace(rb._run(condition, (), rb._seed(20, k)), ambient=case.ambient())
            rows.append((replace(case, baro=baro), condition, run))
    traces = run_ambient_engines(
        [r for *_, r in rows],
        [c.baro for c, *_ in rows],
        duration_s,
        sweep,
        progress,
        batch=30,
    )
    none = rb.fault_cases()[0]
    return [
        _cell(rb.score(condition, none, CONFIG, t.trace, rb.ONSET_S, duration_s), case, t)
        for (case, condition, _), t in zip(rows, traces, strict=True)
    ]


# --- the report ----------------------------------------------------------------------------------


def _within(xs: Sequence[AmbientCell], limit: float = 10.0) -> str:
    ok = sum(x.cell.confirmed_after_s is not None and x.cell.confirmed_after_s <= limit for x in xs)
    return f"{ok}/{len(xs)}"


def _family(xs: Sequence[AmbientCell]) -> str:
    values = [x.cell.right_family for x in xs if x.cell.right_family is not None]
    if not values:
        return "-"
    return f"{rb._pct(float(np.mean(values)))} (min {rb._pct(float(np.min(values)))})"


def _errors(xs: Sequence[AmbientCell], family: FaultFamily | None = None) -> list[float]:
    return [
        e for x in xs for e in x.cell.size_errors if family is None or x.cell.family == family.value
    ]


def _q(values: Sequence[float], q: float) -> str:
    return "-" if not values else f"{np.percentile(values, q):.2f}"


def _free(xs: Sequence[AmbientCell]) -> tuple[float, int, int]:
    free = [x for x in xs if x.cell.family == "none"]
    hours = sum(x.cell.fault_free_s for x in free) / 3600.0
    return hours, sum(x.cell.pending for x in free), sum(x.cell.confirmed for x in free)


def _met(ok: bool) -> str:
    return "met" if ok else "**missed**"


def report_lines(
    cells: Sequence[AmbientCell], drives: Sequence[AmbientCell], wall_s: float | None = None
) -> list[str]:
    """The "Altitude and weather" section of docs/robustness.md (``wall_s``: its part of
    the run's wall time)."""
    faulty = [x for x in cells if x.cell.family != "none"]

    def at(pred: Callable[[AmbientCell], bool]) -> list[AmbientCell]:
        return [x for x in faulty if pred(x)]

    targets = {
        "2,000 m, baro sensor": at(lambda x: x.ambient[:7] == "2,000 m" and x.baro == "sensor"),
        "2,000 m, learnt baro": at(lambda x: x.ambient[:7] == "2,000 m" and x.baro != "sensor"),
        "-20 degC": at(lambda x: "-20 degC" in x.ambient),
        "+45 degC": at(lambda x: "+45 degC" in x.ambient),
        "every on-grid ambient": at(lambda x: not x.off_grid),
        "off-grid checks": at(lambda x: x.off_grid),
    }
    lines = [
        SECTION,
        "",
        "What it runs: the docstring of `bench/ambient_cells.py`. The service's configuration "
        f"only ({CONFIG}); each cell starts with a {KEY_ON_S:g} s key-on phase (engine "
        "stopped, written by the bench: the simulator has no engine-off state), then the "
        f"sea-level cells' {rb.ONSET_S:g} s healthy and {rb.FAULT_S:g} s of fault; the "
        "Ambient frame (baro, ambient temperature, 100 ms, the ambient sensors' own noise: "
        "0.05 kPa and 0.1 K per frame, docs/engine-model.md) as the "
        "vehicle's sensors; *baro sensor*: both signals mapped (`baro_source = auto`, the "
        "default); *learnt baro*: only the ambient temperature mapped, baro learnt from MAP "
        "with `baro_source = learnt` (docs/diagnosis.md's setting for such a vehicle: not "
        "ready until learnt in this cycle, nor 150 s after its last update); *learnt baro, "
        "auto*: the same vehicle with the default `auto` (the learnt value however old)."
        + ("" if wall_s is None else f" These cells took {wall_s:.0f} s of the run's wall time."),
        "",
        "### Against the issue's targets",
        "",
        "| target | cells | measured | verdict |",
        "| --- | --- | --- | --- |",
    ]
    for baro, label in BARO.items():
        xs = [d for d in drives if d.baro == baro]
        if not xs:
            continue
        hours, pending, confirmed = _free(xs)
        deferred = sum(d.not_ready_s for d in xs) / 3600.0
        lines.append(
            "| 0 pending and 0 confirmed false DTCs over >= 10 h of fault-free driving "
            f"(0-2,500 m, -20..+45 degC, climbs), {label} | {len(xs)} drives of "
            f"{(xs[0].cell.fault_free_s + rb.ONSET_S) / 60:g} min | "
            f"{hours:.1f} h: {pending} pending, {confirmed} confirmed; "
            f"monitors not ready {deferred:.1f} h | "
            f"{_met(hours >= 10 and pending == 0 and confirmed == 0)} |"
        )
    free_cells = _free(cells)
    lines.append(
        "| 0 false DTCs in the fault cells' healthy cells | "
        f"{sum(x.cell.family == 'none' for x in cells)} | {free_cells[1]} pending, "
        f"{free_cells[2]} confirmed in {free_cells[0]:.1f} h | "
        f"{_met(free_cells[1] == free_cells[2] == 0)} |"
    )
    for name, xs in targets.items():
        if not xs:
            continue
        times_ok = all(
            x.cell.confirmed_after_s is not None and x.cell.confirmed_after_s <= 10 for x in xs
        )
        fam = [x.cell.right_family for x in xs if x.cell.right_family is not None]
        fam_mean = float(np.mean(fam)) if fam else 0.0
        errs = _errors(xs)
        egr = _errors(xs, FaultFamily.EGR)
        med = float(np.median(errs)) if errs else math.inf
        p95 = float(np.percentile(errs, 95)) if errs else math.inf
        egr_med = float(np.median(egr)) if egr else math.inf
        egr_p95 = float(np.percentile(egr, 95)) if egr else math.inf
        wrong = sum(bool(x.cell.wrong_dtcs) for x in xs)
        lines += [
            f"| {name}: faults confirmed within 10 s | {len(xs)} | {_within(xs)} | "
            f"{_met(times_ok)} |",
            f"| {name}: right family >= 98 % | {len(xs)} | {_family(xs)} | "
            f"{_met(fam_mean >= 0.98)} |",
            f"| {name}: size error median <= 2.5, p95 <= 5 points | {len(xs)} | "
            f"{med:.2f} / {p95:.2f} (EGR {egr_med:.2f} / {egr_p95:.2f}) | "
            f"{_met(max(med, egr_med) <= 2.5 and max(p95, egr_p95) <= 5)} |",
            f"| {name}: cells with another DTC | {len(xs)} | {wrong} | |",
        ]
    reruns = sum(x.rerun for x in (*cells, *drives))
    lines += [
        "",
        f"Engines whose recorder's ambient inputs differed from the pre-pass (run again "
        f"through the service's own front end): {reruns} of {len(cells) + len(drives)}.",
        "",
        "### By ambient (faults confirmed within 10 s, right family, size error median / p95, "
        "EGR size error median / p95, false DTCs in the healthy cells, monitors deferred)",
        "",
        "| ambient | baro | faults within 10 s | right family | size error (points) | "
        "EGR size error | healthy cells: pending / confirmed | not ready (s per cell) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    keys = list(dict.fromkeys((x.ambient, x.baro, x.off_grid) for x in cells))
    for name, baro, off in keys:
        xs = [x for x in cells if (x.ambient, x.baro, x.off_grid) == (name, baro, off)]
        fx = [x for x in xs if x.cell.family != "none"]
        errs, egr = _errors(fx), _errors(fx, FaultFamily.EGR)
        _, n_pending, n_confirmed = _free(xs)
        deferred = float(np.mean([x.not_ready_s for x in xs]))
        lines.append(
            f"| {name}{' (off-grid check)' if off else ''} | "
            f"{BARO[baro]} | {_within(fx)} | {_family(fx)} | "
            f"{_q(errs, 50)} / {_q(errs, 95)} | {_q(egr, 50)} / {_q(egr, 95)} | "
            f"{n_pending} / {n_confirmed} | "
            f"{deferred:.1f} |"
        )
    lines += ["", "### Cells that miss a target", ""]
    misses = []
    for x in cells:
        c = x.cell
        where = f"{x.ambient} ({BARO[x.baro]}), {c.condition}"
        if c.family != "none" and (c.confirmed_after_s is None or c.confirmed_after_s > 10):
            when = "never" if c.confirmed_after_s is None else f"after {c.confirmed_after_s:.1f} s"
            misses.append(f"- {where}, {c.case}: confirmed {when}")
        elif c.family != "none" and c.right_family is not None and c.right_family < 0.98:
            misses.append(f"- {where}, {c.case}: right family {rb._pct(c.right_family)}")
        elif c.family != "none" and c.size_errors and max(c.size_errors) > 5:
            misses.append(f"- {where}, {c.case}: size error up to {max(c.size_errors):.1f}")
        if c.wrong_dtcs:
            misses.append(f"- {where}, {c.case}: other DTCs {', '.join(c.wrong_dtcs)}")
        if c.family == "none" and (c.pending or c.confirmed):
            misses.append(f"- {where}, no fault: {c.pending} pending, {c.confirmed} confirmed")
    for d in drives:
        c = d.cell
        if c.pending or c.confirmed:
            misses.append(
                f"- fault-free {c.condition} ({d.ambient}, "
                f"{BARO[d.baro]}): {c.pending} pending, "
                f"{c.confirmed} confirmed"
            )
    lines += misses or ["- none"]
    lines += [
        "",
        "### Fault-free drives",
        "",
        "| drive | engine's ambient | baro | pending | confirmed | not ready (s) |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for d in drives:
        lines.append(
            f"| {d.cell.condition} | {d.ambient} | {BARO[d.baro]} | "
            f"{d.cell.pending} | {d.cell.confirmed} | {d.not_ready_s:.0f} |"
        )
    return lines


# --- python -m bench.robustness --only ambient ---------------------------------------------------


def replace_section(text: str, lines: Sequence[str], path: Path) -> str:
    """``text`` (a report file) with its altitude and weather section (from :data:`SECTION`
    to the next section of the same level, or the end) replaced by ``lines``; ValueError
    naming ``path`` if it has none. The sections after it (issue 21's) are kept."""
    at = text.find(f"\n{SECTION}\n")
    if at < 0:
        raise ValueError(f"{path}: no '{SECTION}' section to replace (run without --only)")
    after = text.find("\n## ", at + len(SECTION) + 2)
    tail = "" if after < 0 else "\n" + text[after + 1 :]
    return text[: at + 1] + "\n".join(lines) + "\n" + tail


def main_only(parser: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    """``python -m bench.robustness --only ambient``: the altitude and weather cells alone
    (the shipped or ``--residual-model`` model), printed, and with ``--out`` or without
    ``--quick`` written over that section of the report file."""
    from functools import partial

    from tqdm import tqdm

    from service.classifier.model_io import default_model_path
    from simulator.sweep import sweep_from_options

    out = args.out or rb.OUT
    if not args.quick or args.out:
        try:
            before = out.read_text()
            replace_section(before, [], out)
        except (OSError, ValueError) as error:
            parser.error(f"--only ambient: {error}")
    residual = args.residual_model or default_model_path("residual")
    raw = default_model_path("raw")
    setup = partial(rb.init_models_from_bytes, raw.read_bytes(), residual.read_bytes())
    grid = ambient_grid(args.quick)
    count, drive_s = drive_plan(args.quick)
    total = sum(len(c) for _, c in grid) * len(rb.fault_cases()) + 2 * count + (count + 1) // 2
    start = time.perf_counter()
    with (
        sweep_from_options(parser, args, setup) as sweep,
        tqdm(total=total, desc="ambient", unit="engine") as bar,
    ):
        cells = ambient_fault_cells(grid, sweep=sweep, progress=bar.update)
        drives = ambient_drive_cells(count, drive_s, sweep=sweep, progress=bar.update)
    lines = report_lines(cells, drives, time.perf_counter() - start)
    print("\n".join(lines))
    if not args.quick or args.out:
        write_text_atomically(out, replace_section(before, lines, out))
        print(f"wrote {out}")
    return 0
