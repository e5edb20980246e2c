"""Diagnosis wherever the engine runs: ``python -m bench.robustness`` writes docs/robustness.md.

Every cell runs an engine through the service's own pipeline on simulated frame time: the
batch simulator's sensor frames (``simulator.frame_traces.simulate_frames``: 0x120 every
10 ms, 0x121 every 20 ms, 2 % noise per frame, values quantised to the DBC signals'
resolution as cantools encodes them), the service's ``SampleAssembler`` (0.5 s period
means), the diagnosis (``service.engine_monitor.EngineDiagnosis``: front end, trims, RBF
classifier, size) and DTC memory (default debouncing), built and recorded by the service's
own assembly (``service.assembly.offline_recorder``). Only the bus and the frame checks are
left out.

Four configurations on the same frames:

- ``raw-fixed`` / ``raw-adaptive``: the paper's classifier on the raw measurements (4:60:17,
  trained on the same ``envelope`` data), without / with the on-line adaptation of Fig. 4;
- ``residual-fixed``: the residual front end, no trims, network fixed;
- ``residual-adaptive``: the residual front end with baseline trims (learning phase, then
  confident no-fault tracking) and the network's on-line adaptation (the service's default).

The grid: constant throttle every 1 deg from 20 to 40, random throttle steps, ramps, sines,
PID speed control (fixed, sine and saw references 2.0-3.8 krpm), load sine and saw +-20 %,
ageing +1/+2/+3 % displacement, five production-batch engines never used in training. Each
cell runs healthy for ``ONSET_S`` (the trims' learning phase, then tracking) and then a fault
(every Table 1 state and the sizes between: leak 7.5 / 12.5 %, EGR 40 / 60 %, sensor factors
0.85 / 1.15) or none. Then
hours of fault-free random PID driving with random load changes across the aged and batch
engines, and a leak growing from 0 to 20 % over 10 minutes.

Then the altitude and weather cells of issue 19 (``bench/ambient_cells.py``: the same cells
and 20-minute fault-free drives at 0-2,500 m and -20..+45 degC, with climbs and descents, a
key-on phase before each run, with and without a baro sensor) for the service's
configuration only, in a section of their own; ``--only ambient`` runs only those and
replaces that section of the report file (everything before its heading is kept as it is).
Then the cells of issue 21 (``bench/fault_pair_cells.py``: every pair of the four families,
each fault outside Table 1, three at once), in a section of their own;
``--only-fault-pairs`` runs only those (as ``python -m bench.fault_pair_cells``) and
rewrites just their section. ``--only sea-level`` runs everything before those two and keeps
their sections of the report file as they are.

Per cell: confirmed with the right DTC or not, time from onset to confirmation, the share of
samples after it that name the right family and the right Table 1 size class (for a size
between two Table 1 sizes either neighbour counts), the reported size's error; fault-free:
pending and confirmed DTCs per hour (counted after the learning phase, in every
configuration alike). Each engine's pass through the pipeline is a task for a worker process
(``simulator.sweep``; each worker loads the models first); results do not depend on their
number, nor on where they run: ``--scheduler tcp://HOST:8786`` runs the engines on a Dask
distributed cluster instead of local processes (the ``dask`` extra), with the same results
(tests/bench/test_robustness.py compares the two).
"""

from __future__ import annotations

import argparse
import copy
import os
import platform
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path

import numpy as np

from dbc import load_engine_database
from dbc.states import STATES, AnyFault, FaultFamily
from infra.atomic_file import write_text_atomically
from service.assembly import offline_recorder, residual_front_end
from service.bus.sampling import Sample, SampleAssembler
from service.classifier.model_io import load_model
from service.classifier.online import OnlineClassifier
from service.diagnostics.dtc_table import FAMILY_DTC
from service.diagnostics.memory import DtcEventKind
from service.features.residuals import ResidualFrontEnd
from service.settings import ServiceSettings
from simulator.batch import EngineRun
from simulator.broadcast import SIGNAL_SOURCES
from simulator.engines import production_batch
from simulator.faults import Fault
from simulator.frame_traces import FrameTraces, simulate_frames
from simulator.modes import parse_mode
from simulator.params import DEFAULT_PARAMETERS, EngineParameters
from simulator.sweep import Sweep, add_options, sweep_from_options

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "robustness.md"
IMG = ROOT / "docs" / "img"
NOISE = 0.02
PERIOD_S = 0.5
ONSET_S = 60.0
FAULT_S = 60.0
BATCH_SEED = 2027  # production_batch seed of the test engines (training uses the nominal one)
CONFIGS = ("raw-fixed", "raw-adaptive", "residual-fixed", "residual-adaptive")
COLUMNS = ("throttle_deg", "manifold_pressure_bar", "manifold_temperature_k", "engine_speed_krpm")


# --- the grid ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Condition:
    """An operating condition: the engine and how it is driven."""

    name: str
    group: str
    mode: str
    load: str | None = None
    params: EngineParameters = DEFAULT_PARAMETERS


@dataclass(frozen=True)
class FaultCase:
    """A fault (or none) injected at ``ONSET_S``; ``states`` are the Table 1 states that
    count as the right size class."""

    label: str
    family: FaultFamily
    magnitude: float
    states: tuple[int, ...]

    @property
    def size_percent(self) -> float:
        if self.family is FaultFamily.NONE:
            return 0.0
        return Fault(self.family, self.magnitude).size_percent

    def fault(self, onset_s: float, ramp_s: float = 0.0) -> Fault:
        return Fault(self.family, self.magnitude, onset_s, ramp_s)


def fault_cases() -> list[FaultCase]:
    cases = [FaultCase("none", FaultFamily.NONE, 0.0, (0,))]
    cases += [FaultCase(s.slug, s.family, s.magnitude, (s.index,)) for s in STATES[1:]]

    def between(family: FaultFamily, magnitude: float, label: str) -> FaultCase:
        members = [s for s in STATES if s.family is family]
        if family.is_sensor:  # same direction only
            members = [s for s in members if (s.magnitude > 1) == (magnitude > 1)]
        ordered = sorted(members, key=lambda s: abs(s.magnitude - magnitude))[:2]
        return FaultCase(label, family, magnitude, tuple(sorted(s.index for s in ordered)))

    cases += [
        between(FaultFamily.LEAK, 0.075, "leak-7.5"),
        between(FaultFamily.LEAK, 0.125, "leak-12.5"),
        between(FaultFamily.EGR, 0.40, "egr-40-closed"),
        between(FaultFamily.EGR, 0.60, "egr-60-closed"),
        between(FaultFamily.TEMP_SENSOR, 0.85, "temp-under-15"),
        between(FaultFamily.TEMP_SENSOR, 1.15, "temp-over-15"),
        between(FaultFamily.PRESSURE_SENSOR, 0.85, "pressure-under-15"),
        between(FaultFamily.PRESSURE_SENSOR, 1.15, "pressure-over-15"),
    ]
    return cases


def conditions(quick: bool = False) -> list[Condition]:
    batch = production_batch(5, seed=BATCH_SEED)
    if quick:
        return [
            Condition("throttle 24 deg", "throttle", "24"),
            Condition("PID sine 2.0-3.8 krpm", "pid", "pid:sine:2.0:3.8:30"),
            Condition("batch engine 1, PID 2.9 krpm", "batch", "pid:2.9", params=batch[0]),
        ]
    grid = [Condition(f"throttle {a} deg", "throttle", f"{a}") for a in range(20, 41)]
    grid += [
        Condition("random throttle steps 20-40 deg every 7 s", "steps", "random:20:40:7:11"),
        Condition("throttle ramp 20 -> 40 deg over 60 s", "ramps", "saw:20:40:60"),
        Condition("throttle ramp 20 -> 40 deg over 20 s", "ramps", "saw:20:40:20"),
        Condition("throttle sine 20-40 deg, 30 s", "sines", "sine:20:40:30"),
        Condition("throttle sine 25-35 deg, 10 s", "sines", "sine:25:35:10"),
        Condition("PID 2.0 krpm", "pid", "pid:2.0"),
        Condition("PID 2.9 krpm", "pid", "pid:2.9"),
        Condition("PID 3.8 krpm", "pid", "pid:3.8"),
        Condition("PID sine 2.0-3.8 krpm, 30 s", "pid", "pid:sine:2.0:3.8:30"),
        Condition("PID saw 2.0-3.8 krpm, 30 s", "pid", "pid:saw:2.0:3.8:30"),
        Condition("30 deg, load sine 0.8-1.2, 30 s", "load", "30", "sine:0.8:1.2:30"),
        Condition("PID 2.9 krpm, load saw 0.8-1.2, 30 s", "load", "pid:2.9", "saw:0.8:1.2:30"),
    ]
    grid += [
        Condition(
            f"aged +{pct} %, PID sine 2.0-3.8 krpm",
            "aged",
            "pid:sine:2.0:3.8:30",
            params=DEFAULT_PARAMETERS.aged(pct / 100.0),
        )
        for pct in (1, 2, 3)
    ]
    grid += [
        Condition(
            f"batch engine {k + 1}, PID sine 2.0-3.8 krpm",
            "batch",
            "pid:sine:2.0:3.8:30",
            params=engine,
        )
        for k, engine in enumerate(batch)
    ]
    return grid


def fault_free_drives(quick: bool) -> tuple[list[Condition], float]:
    """Random PID driving with random load changes on the nominal, aged and batch engines."""
    engines = [DEFAULT_PARAMETERS, *(DEFAULT_PARAMETERS.aged(p / 100) for p in (1, 2, 3))]
    engines += production_batch(5, seed=BATCH_SEED)
    count, minutes = (8, 3.0) if quick else (150, 6.0)
    drives = [
        Condition(
            f"drive {k + 1}",
            "drive",
            f"pid:random:2.0:3.8:8:{k}",
            f"random:0.8:1.2:20:{k}",
            params=engines[k % len(engines)],
        )
        for k in range(count)
    ]
    return drives, minutes * 60.0


# --- one task: a condition's engines through the pipeline --------------------------------------


@dataclass
class Models:
    raw: OnlineClassifier
    residual: OnlineClassifier


@dataclass
class Trace:
    """What one configuration did on one engine."""

    end_s: np.ndarray
    family: list[FaultFamily]
    state: np.ndarray
    size: np.ndarray
    events: list[tuple[float, str, str]] = field(default_factory=list)  # (t, kind, dtc)


def _quantiser() -> dict[str, tuple[float, float]]:
    """Per measurement column: (scale, offset) of its DBC signal in the column's unit."""
    database = load_engine_database()
    out: dict[str, tuple[float, float]] = {}
    for message in database.messages:
        for signal in message.signals:
            source = SIGNAL_SOURCES.get(signal.name)
            if source is not None:
                # The DBC value is column * source.scale; its raw step is signal.scale.
                out[source.attribute] = (signal.scale / source.scale, signal.offset / source.scale)
    return out


def service_samples(
    traces: FrameTraces,
    k: int,
    quantise: dict[str, tuple[float, float]],
    optional: Sequence[str] = (),
) -> list[Sample]:
    """Engine k's frames through the service's own SampleAssembler, tick by tick (the
    reference that :func:`period_samples` is checked against); ``optional``: the ambient
    columns the vehicle has (``barometric_pressure_bar``, ``ambient_temperature_k``), as
    the sampler's optional inputs (``ambient_pressure_bar``, ``ambient_temperature_k``)."""
    engine = traces.engine(k)
    by_tick: dict[int, dict[str, float]] = {}
    for column in (*COLUMNS, *optional):
        times, values = engine[column]
        if column in OPTIONAL_INPUT:  # the service's name, in the column's unit
            source_name, factor = OPTIONAL_INPUT[column], 1.0
        else:
            source_name, factor = _SIGNAL_OF[column]
        quantised = _quantised(values, quantise[column])
        for t, v in zip(
            np.rint(times * 1000.0).astype(np.int64).tolist(),
            (quantised * factor).tolist(),
            strict=True,
        ):
            by_tick.setdefault(t, {})[source_name] = v
    assembler = SampleAssembler(
        period_s=PERIOD_S, optional_signals=tuple((OPTIONAL_INPUT[c], 1.0) for c in optional)
    )
    samples: list[Sample] = []
    for t_ms in sorted(by_tick):
        samples += [o for o in assembler.add(t_ms / 1000.0, by_tick[t_ms]) if isinstance(o, Sample)]
    return samples


def _quantised(values: np.ndarray, scale_offset: tuple[float, float]) -> np.ndarray:
    scale, offset = scale_offset
    return np.round((values - offset) / scale) * scale + offset


_SIGNAL_OF = {source.attribute: (name, source.scale) for name, source in SIGNAL_SOURCES.items()}
OPTIONAL_INPUT = {
    "barometric_pressure_bar": "ambient_pressure_bar",
    "ambient_temperature_k": "ambient_temperature_k",
}
"""The simulator's ambient columns and the service's optional inputs they feed."""


def period_samples(
    traces: FrameTraces,
    quantise: dict[str, tuple[float, float]],
    columns_of: Sequence[str] = COLUMNS,
) -> tuple[np.ndarray, np.ndarray]:
    """Every engine's samples at once: (N, S, 4) period means of its quantised frames, and
    the S period ends. The same arithmetic as ``SampleAssembler`` in mode ``mean`` (each
    period [k T, (k + 1) T) closed by the first frame at or after its end), vectorised;
    :func:`check_sampler` compares the two on real engines. ``columns_of``: the columns
    averaged (default the four inputs; the ambient ones, sent in every period, the same
    way), the periods always those the four inputs close."""
    period_ms = int(round(PERIOD_S * 1000))
    last_ms = min(int(round(traces.times_s[c][-1] * 1000)) for c in COLUMNS)
    count = last_ms // period_ms  # periods closed by a later frame
    columns = []
    for column in columns_of:
        times_ms = np.rint(traces.times_s[column] * 1000).astype(np.int64)
        index = times_ms // period_ms
        used = index < count
        starts = np.searchsorted(index[used], np.arange(count))
        values = _quantised(traces.values[column][:, used], quantise[column])
        sums = np.add.reduceat(values, starts, axis=1)
        frames = np.diff(np.r_[starts, used.sum()])
        columns.append(sums / frames)
    ends = (np.arange(count) + 1) * PERIOD_S
    return np.stack(columns, axis=-1), ends


def check_sampler(
    traces: FrameTraces, quantise: dict[str, tuple[float, float]], x: np.ndarray, k: int
) -> None:
    """Engine k's vectorised samples equal the service's SampleAssembler's (to rounding)."""
    reference = service_samples(traces, k, quantise)
    expected = np.array([s.x_raw for s in reference])
    got = x[k, : len(expected)]
    if len(expected) != x.shape[1] or not np.allclose(got, expected, rtol=1e-12, atol=1e-12):
        raise AssertionError(f"vectorised samples differ from SampleAssembler's on engine {k}")


def engine_traces(
    configs: Sequence[str],
    x: np.ndarray,
    residuals: np.ndarray,
    ends: np.ndarray,
    settings: ServiceSettings | None = None,
) -> dict[str, Trace]:
    """One engine's samples through every configuration (in a worker: models loaded)."""
    models = _models()
    return {c: _run_config(c, models, x, residuals, ends, settings) for c in configs}


def _engine_job(
    job: tuple[Sequence[str], np.ndarray, np.ndarray, np.ndarray, ServiceSettings | None],
) -> dict[str, Trace]:
    return engine_traces(*job)


def _run_config(
    config: str,
    models: Models,
    x: np.ndarray,
    residuals: np.ndarray,
    ends: np.ndarray,
    settings: ServiceSettings | None = None,
) -> Trace:
    adaptive = config.endswith("adaptive")
    raw = config.startswith("raw")
    classifier = copy.deepcopy(models.raw if raw else models.residual)
    # The service's own diagnosis, DTC memory and record step (default settings, or the
    # given ones: a commissioned engine's), fed the samples and residuals computed for the
    # whole batch: no frames.
    recorder = offline_recorder(classifier, trims=adaptive, settings=settings)
    classifier.adapt = adaptive
    classifier.reset()
    n = len(ends)
    trace = Trace(ends, [], np.zeros(n, dtype=np.int64), np.zeros(n))
    for i in range(n):
        sample = Sample(float(ends[i]) - PERIOD_S, float(ends[i]), tuple(x[i]), ())
        period = recorder.classify(sample, None if raw else residuals[i])
        assert period is not None and period.step is not None  # finite samples
        for event in recorder.record(period):
            if event.kind in (DtcEventKind.PENDING, DtcEventKind.CONFIRMED):
                trace.events.append((float(ends[i]), event.kind.value, str(event.dtc)))
        trace.family.append(period.step.diagnosis.family)
        trace.state[i] = period.step.diagnosis.state
        trace.size[i] = period.step.size_percent
    return trace


BATCH = 512  # engines simulated together: the batch simulator's speed, in bounded memory


def run_engines(
    runs: Sequence[EngineRun],
    duration_s: float,
    configs: Sequence[str] = CONFIGS,
    sweep: Sweep | None = None,
    progress: Callable[[int], object] | None = None,
    settings: ServiceSettings | None = None,
) -> list[dict[str, Trace]]:
    """Every configuration's trace for each run: the frames simulated in batches, sampled,
    the residuals computed for the whole batch (the front end's own code, one row per
    engine; the one ``settings`` give if given), then each engine through the pipeline (on
    ``sweep``'s workers if given)."""
    out: list[dict[str, Trace]] = []
    for batch in engine_jobs(runs, duration_s, configs, settings=settings):
        jobs = [(*job, settings) for job in batch]
        if sweep is None:
            out += [_engine_job(job) for job in jobs]
        else:
            out += list(sweep.map(_engine_job, jobs, chunksize=8))
        if progress is not None:
            progress(len(jobs))
    return out


def engine_jobs(
    runs: Sequence[EngineRun],
    duration_s: float,
    configs: Sequence[str] = CONFIGS,
    *,
    settings: ServiceSettings | None = None,
) -> Iterator[list[tuple[Sequence[str], np.ndarray, np.ndarray, np.ndarray]]]:
    """Per batch of :data:`BATCH` runs: the frames simulated, sampled and the residuals
    computed for the whole batch (the front end ``settings`` give, else the default one),
    one job ``(configs, x, residuals, ends)`` per engine."""
    quantise = _quantiser()
    for first in range(0, len(runs), BATCH):
        traces = simulate_frames(runs[first : first + BATCH], duration_s)
        x, ends = period_samples(traces, quantise)
        check_sampler(traces, quantise, x, 0)
        check_sampler(traces, quantise, x, len(x) - 1)
        front_end = ResidualFrontEnd() if settings is None else residual_front_end(settings)
        residuals = np.stack([front_end(x[:, i, :]) for i in range(len(ends))], axis=1)
        yield [(tuple(configs), x[k], residuals[k], ends) for k in range(len(x))]


def _seed(*keys: int) -> int:
    return int(np.random.SeedSequence([20261215, *keys]).generate_state(1)[0])


# --- scoring -----------------------------------------------------------------------------------


LARGE = {
    FaultFamily.LEAK: 10.0,
    FaultFamily.EGR: 50.0,
    FaultFamily.TEMP_SENSOR: 10.0,
    FaultFamily.PRESSURE_SENSOR: 10.0,
}
"""The issue's 'every fault of at least ...' sizes (|size %|): these must always confirm."""


@dataclass(frozen=True)
class Cell:
    """One (condition, fault case, configuration)."""

    condition: str
    group: str
    case: str
    config: str
    family: str
    size_percent: float
    confirmed_after_s: float | None = None  # right DTC confirmed, seconds after onset
    wrong_dtcs: tuple[str, ...] = ()  # other DTCs pending or confirmed after onset
    right_family: float | None = None  # share of samples after confirmation
    right_class: float | None = None
    size_errors: tuple[float, ...] = ()  # |reported - true| after confirmation, right family
    pending: int = 0  # fault-free: pending DTCs after the learning phase
    confirmed: int = 0
    fault_free_s: float = 0.0

    @property
    def large(self) -> bool:
        family = FaultFamily(self.family)
        return family is not FaultFamily.NONE and abs(self.size_percent) >= LARGE[family] - 1e-9

    @property
    def small(self) -> bool:
        return self.case in ("leak-5", "egr-25-closed")


def score(
    condition: Condition, case: FaultCase, config: str, trace: Trace, onset_s: float, end_s: float
) -> Cell:
    cell = Cell(
        condition.name,
        condition.group,
        case.label,
        config,
        case.family.value,
        case.size_percent,
    )
    if case.family is FaultFamily.NONE:
        kinds = [kind for t, kind, _ in trace.events if t > onset_s]
        return replace(
            cell,
            pending=kinds.count("pending"),
            confirmed=kinds.count("confirmed"),
            fault_free_s=end_s - onset_s,
        )
    dtc = str(FAMILY_DTC[case.family])
    confirmed = [
        t for t, kind, code in trace.events if kind == "confirmed" and code == dtc and t > onset_s
    ]
    wrong = tuple(sorted({code for t, _, code in trace.events if t > onset_s and code != dtc}))
    if not confirmed:
        return replace(cell, wrong_dtcs=wrong)
    at = confirmed[0]
    post = trace.end_s >= at
    family_ok = np.array([f is case.family for f in trace.family])[post]
    class_ok = np.isin(trace.state[post], case.states)
    errors = np.abs(trace.size[post][family_ok] - case.size_percent)
    return replace(
        cell,
        confirmed_after_s=at - onset_s,
        wrong_dtcs=wrong,
        right_family=float(family_ok.mean()),
        right_class=float(class_ok.mean()),
        size_errors=tuple(np.round(errors, 3).tolist()),
    )


@dataclass(frozen=True)
class SlowLeak:
    condition: str
    config: str
    pending_at_percent: float | None
    confirmed_at_percent: float | None


# --- tasks (picklable: run in worker processes) ------------------------------------------------

_MODELS: Models | None = None
SLOW_RAMP_S = 600.0
SLOW_SIZE = 0.20


def init_models(raw_path: str, residual_path: str) -> None:
    """Load the models a worker (or a test) runs the tasks with."""
    global _MODELS
    _MODELS = Models(load_model(raw_path), load_model(residual_path))


def init_models_from_bytes(raw: bytes, residual: bytes) -> None:
    """:func:`init_models` from the files' contents (a remote worker sees no local file)."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        raw_path, residual_path = Path(tmp) / "raw.npz", Path(tmp) / "residual.npz"
        raw_path.write_bytes(raw)
        residual_path.write_bytes(residual)
        init_models(str(raw_path), str(residual_path))


def _models() -> Models:
    if _MODELS is None:
        raise RuntimeError("worker not initialised with the models")
    return _MODELS


def _run(condition: Condition, faults: tuple[AnyFault, ...], seed: int) -> EngineRun:
    return EngineRun(
        params=condition.params,
        mode=parse_mode(condition.mode, condition.load),
        faults=faults,
        noise_fraction=NOISE,
        seed=seed,
    )


def grid_runs(
    grid: Sequence[Condition], cases: Sequence[FaultCase], onset_s: float = ONSET_S
) -> list[tuple[Condition, FaultCase, EngineRun]]:
    """Every (condition, case) cell: the fault at ``onset_s``, seeded by its place."""
    return [
        (
            condition,
            case,
            _run(
                condition,
                () if case.family is FaultFamily.NONE else (case.fault(onset_s),),
                _seed(1, i, j),
            ),
        )
        for i, condition in enumerate(grid)
        for j, case in enumerate(cases)
    ]


def grid_cells(
    grid: Sequence[Condition],
    cases: Sequence[FaultCase] | None = None,
    configs: Sequence[str] = CONFIGS,
    sweep: Sweep | None = None,
    progress: Callable[[int], object] | None = None,
    *,
    settings: ServiceSettings | None = None,
    onset_s: float = ONSET_S,
) -> list[Cell]:
    """Every fault case (default: all) on every condition, in every configuration; the
    diagnosis of ``settings`` if given, the fault at ``onset_s`` (0: present at first
    start), scored over the ``FAULT_S`` after it (fault-free cases: after the onset)."""
    cells = grid_runs(grid, fault_cases() if cases is None else cases, onset_s)
    end_s = onset_s + FAULT_S
    traces = run_engines([r for _, _, r in cells], end_s, configs, sweep, progress, settings)
    return [
        score(condition, case, config, per_config[config], onset_s, end_s)
        for (condition, case, _), per_config in zip(cells, traces, strict=True)
        for config in configs
    ]


def drive_cells(
    drives: Sequence[Condition],
    duration_s: float,
    sweep: Sweep | None = None,
    progress: Callable[[int], object] | None = None,
) -> list[Cell]:
    """The fault-free drives (counted after the learning phase, ``ONSET_S``)."""
    runs = [_run(d, (), _seed(2, j)) for j, d in enumerate(drives)]
    traces = run_engines(runs, duration_s, CONFIGS, sweep, progress)
    none = fault_cases()[0]
    return [
        score(d, none, config, per_config[config], ONSET_S, duration_s)
        for d, per_config in zip(drives, traces, strict=True)
        for config in CONFIGS
    ]


def slow_leaks(
    slow: Sequence[Condition],
    sweep: Sweep | None = None,
    progress: Callable[[int], object] | None = None,
) -> list[SlowLeak]:
    """A leak growing from 0 to 20 % over 10 minutes from ``ONSET_S``: its size when its
    DTC goes pending and confirmed."""
    fault = Fault(FaultFamily.LEAK, SLOW_SIZE, ONSET_S, SLOW_RAMP_S)
    runs = [_run(c, (fault,), _seed(3, j)) for j, c in enumerate(slow)]
    traces = run_engines(runs, ONSET_S + SLOW_RAMP_S + 60.0, CONFIGS, sweep, progress)
    dtc = str(FAMILY_DTC[FaultFamily.LEAK])
    out = []
    for c, per_config in zip(slow, traces, strict=True):
        for config in CONFIGS:
            trace = per_config[config]

            def size_at(kind: str, trace: Trace = trace) -> float | None:
                times = [
                    t for t, k, code in trace.events if k == kind and code == dtc and t > ONSET_S
                ]
                return None if not times else 100.0 * fault.magnitude_at(times[0])

            out.append(SlowLeak(c.name, config, size_at("pending"), size_at("confirmed")))
    return out


# --- the report --------------------------------------------------------------------------------


def _pct(x: float) -> str:
    return f"{100.0 * x:.1f} %"


def _summary(cells: Sequence[Cell], slow: Sequence[SlowLeak]) -> list[str]:
    lines = [
        "| figure | target | " + " | ".join(CONFIGS) + " |",
        "| --- | --- |" + " --- |" * len(CONFIGS),
    ]

    def row(name: str, target: str, values: list[str]) -> None:
        lines.append(f"| {name} | {target} | " + " | ".join(values) + " |")

    by = {c: [x for x in cells if x.config == c] for c in CONFIGS}
    faulty = {c: [x for x in by[c] if x.family != "none" and x.group != "drive"] for c in CONFIGS}

    def confirmed_within(xs: list[Cell], limit: float) -> str:
        ok = sum(x.confirmed_after_s is not None and x.confirmed_after_s <= limit for x in xs)
        return f"{ok}/{len(xs)}"

    row(
        "large faults confirmed within 10 s",
        "all",
        [confirmed_within([x for x in faulty[c] if x.large], 10.0) for c in CONFIGS],
    )
    row(
        "in-between sizes confirmed within 10 s",
        "all",
        [
            confirmed_within(
                [
                    x
                    for x in faulty[c]
                    if x.case.count("-")
                    and "." in x.case
                    or x.case.endswith("-15")
                    or x.case in ("egr-40-closed", "egr-60-closed")
                ],
                10.0,
            )
            for c in CONFIGS
        ],
    )
    row(
        "leak 5 % and EGR 25 % confirmed",
        ">= 90 %",
        [
            _pct(float(np.mean([x.confirmed_after_s is not None for x in faulty[c] if x.small])))
            for c in CONFIGS
        ],
    )
    row(
        "all faults confirmed (any time)",
        "",
        [
            f"{sum(x.confirmed_after_s is not None for x in faulty[c])}/{len(faulty[c])}"
            for c in CONFIGS
        ],
    )

    def post(c: str, attr: str) -> str:
        values = [getattr(x, attr) for x in faulty[c] if getattr(x, attr) is not None]
        if not values:
            return "-"
        return f"{_pct(float(np.mean(values)))} (min {_pct(float(np.min(values)))})"

    row(
        "right family after confirmation (mean, min over cells)",
        ">= 98 %",
        [post(c, "right_family") for c in CONFIGS],
    )
    row(
        "right Table 1 size class after confirmation",
        ">= 95 %",
        [post(c, "right_class") for c in CONFIGS],
    )

    def size(c: str, q: float) -> str:
        errors = [e for x in faulty[c] for e in x.size_errors]
        return "-" if not errors else f"{np.percentile(errors, q):.2f}"

    row("size error, median (points)", "<= 2.5", [size(c, 50) for c in CONFIGS])
    row("size error, p95 (points)", "<= 5", [size(c, 95) for c in CONFIGS])
    row(
        "wrong DTCs set in faulty cells",
        "",
        [str(sum(bool(x.wrong_dtcs) for x in faulty[c])) for c in CONFIGS],
    )
    free = {c: [x for x in by[c] if x.family == "none"] for c in CONFIGS}
    hours = {c: sum(x.fault_free_s for x in free[c]) / 3600.0 for c in CONFIGS}
    row(
        "fault-free hours (after the learning phase)", ">= 10", [f"{hours[c]:.1f}" for c in CONFIGS]
    )
    row(
        "fault-free pending DTCs per hour",
        "0",
        [f"{sum(x.pending for x in free[c]) / hours[c]:.2f}" for c in CONFIGS],
    )
    row(
        "fault-free confirmed DTCs per hour",
        "0",
        [f"{sum(x.confirmed for x in free[c]) / hours[c]:.2f}" for c in CONFIGS],
    )

    def slow_at(c: str) -> str:
        sizes = [s.confirmed_at_percent for s in slow if s.config == c]
        if any(v is None for v in sizes) or not sizes:
            return f"{sum(v is None for v in sizes)}/{len(sizes)} never"
        return f"{max(v for v in sizes if v is not None):.1f} % (worst)"

    row(
        "growing leak 0 -> 20 % in 10 min: size at confirmation",
        "< 10 %",
        [slow_at(c) for c in CONFIGS],
    )
    return lines


def _by_group(cells: Sequence[Cell]) -> list[str]:
    groups = list(dict.fromkeys(x.group for x in cells if x.group != "drive"))
    lines = [
        "| conditions | " + " | ".join(CONFIGS) + " |",
        "| --- |" + " --- |" * len(CONFIGS),
    ]
    for g in groups:
        values = []
        for c in CONFIGS:
            xs = [x for x in cells if x.group == g and x.config == c and x.family != "none"]
            ok = sum(x.confirmed_after_s is not None and x.confirmed_after_s <= 10.0 for x in xs)
            fam = [x.right_family for x in xs if x.right_family is not None]
            free = [x for x in cells if x.group == g and x.config == c and x.family == "none"]
            false = sum(x.pending for x in free)
            values.append(
                f"{ok}/{len(xs)}, {_pct(float(np.mean(fam))) if fam else '-'}, {false} false"
            )
        lines.append(f"| {g} | " + " | ".join(values) + " |")
    return lines


def _by_case(cells: Sequence[Cell], config: str) -> list[str]:
    lines = [
        "| fault | confirmed within 10 s | median / max time (s) | right family | right class "
        "| size error median (points) |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for case in fault_cases()[1:]:
        xs = [
            x for x in cells if x.case == case.label and x.config == config and x.group != "drive"
        ]
        times = [x.confirmed_after_s for x in xs if x.confirmed_after_s is not None]
        ok = sum(t <= 10.0 for t in times)
        fam = [x.right_family for x in xs if x.right_family is not None]
        cls = [x.right_class for x in xs if x.right_class is not None]
        errs = [e for x in xs for e in x.size_errors]
        lines.append(
            f"| {case.label} | {ok}/{len(xs)} | "
            + (f"{np.median(times):.1f} / {np.max(times):.1f}" if times else "-")
            + f" | {_pct(float(np.mean(fam))) if fam else '-'} | "
            f"{_pct(float(np.mean(cls))) if cls else '-'} | "
            + (f"{np.median(errs):.2f}" if errs else "-")
            + " |"
        )
    return lines


def _misses(cells: Sequence[Cell], config: str) -> list[str]:
    out = []
    for x in cells:
        if x.config != config or x.group == "drive":
            continue
        if x.family != "none" and (x.confirmed_after_s is None or x.confirmed_after_s > 10.0):
            when = "never" if x.confirmed_after_s is None else f"after {x.confirmed_after_s:.1f} s"
            out.append(
                f"- {x.condition}, {x.case}: confirmed {when}"
                + (f"; other DTCs {', '.join(x.wrong_dtcs)}" if x.wrong_dtcs else "")
            )
        elif x.wrong_dtcs:
            out.append(f"- {x.condition}, {x.case}: other DTCs {', '.join(x.wrong_dtcs)}")
        elif x.family == "none" and (x.pending or x.confirmed):
            out.append(f"- {x.condition}, no fault: {x.pending} pending, {x.confirmed} confirmed")
    return out or ["- none"]


def _plot(cells: Sequence[Cell], path: Path) -> bool:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    names = list(dict.fromkeys(x.condition for x in cells if x.group != "drive"))
    fig, axes = plt.subplots(1, len(CONFIGS), figsize=(16, 0.25 * len(names) + 2), sharey=True)
    for ax, config in zip(axes, CONFIGS, strict=True):
        share = []
        for name in names:
            xs = [
                x
                for x in cells
                if x.condition == name and x.config == config and x.family != "none"
            ]
            share.append(
                np.mean([x.confirmed_after_s is not None and x.confirmed_after_s <= 10 for x in xs])
            )
        ax.barh(range(len(names)), share, color="tab:green")
        ax.set_xlim(0, 1)
        ax.set_title(config)
        ax.set_xlabel("faults confirmed within 10 s")
    axes[0].set_yticks(range(len(names)), names, fontsize=7)
    axes[0].invert_yaxis()
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True


def report(
    cells: Sequence[Cell],
    slow: Sequence[SlowLeak],
    args: argparse.Namespace,
    wall_s: float,
    where: str,
    raw_origin: str,
    residual_origin: str,
    ambient: Sequence[str] = (),
) -> str:
    """docs/robustness.md: the sea-level figures, then ``ambient`` (the altitude and
    weather section of bench/ambient_cells.py)."""
    lines = [
        "# Robustness: diagnosis across the operating envelope",
        "",
        "Generated by `python -m bench.robustness"
        + (" --quick" if args.quick else "")
        + f" --seed {args.seed}` "
        f"({wall_s:.0f} s wall, {where}, {platform.python_version()}, "
        f"{platform.machine()}). What it runs: the module docstring of `bench/robustness.py`.",
        "",
        f"- raw model: {raw_origin}",
        f"- residual model: {residual_origin}",
        f"- each cell: {ONSET_S:g} s healthy (the trims' learning phase, then tracking), then the "
        f"fault for {FAULT_S:g} s; "
        f"{NOISE:.0%} noise per frame; default debouncing (pending after 3, confirmed after 10 "
        "samples of 0.5 s)",
        "",
        "## Against the targets",
        "",
        *_summary(cells, slow),
        "",
        "## By operating condition (faults confirmed within 10 s, right family after "
        "confirmation, false pending DTCs in the fault-free cell)",
        "",
        *_by_group(cells),
        "",
        "![share of faults confirmed within 10 s per condition](img/robustness-conditions.png)",
        "",
    ]
    for config in ("residual-adaptive", "raw-adaptive"):
        lines += [f"## By fault, {config}", "", *_by_case(cells, config), ""]
    lines += [
        "## Cells that miss a target, residual-adaptive",
        "",
        *_misses(cells, "residual-adaptive"),
        "",
    ]
    lines += [
        "## Growing leak (0 -> 20 % over 10 min from t = 60 s)",
        "",
        "| condition | config | leak at pending (%) | leak at confirmed (%) |",
        "| --- | --- | --- | --- |",
    ]
    for s in slow:
        p = "never" if s.pending_at_percent is None else f"{s.pending_at_percent:.1f}"
        c = "never" if s.confirmed_at_percent is None else f"{s.confirmed_at_percent:.1f}"
        lines.append(f"| {s.condition} | {s.config} | {p} | {c} |")
    if ambient:
        lines += ["", *ambient]
    return "\n".join(lines) + "\n"


def _forwarded(argv: Sequence[str] | None) -> list[str]:
    """The command line for ``bench.fault_pair_cells`` (its options are a subset of these)."""
    import sys

    args = list(sys.argv[1:] if argv is None else argv)
    return [a for a in args if a != "--only-fault-pairs"]


def _train_models(
    workdir: Path, seed: int, residual_model: Path | None
) -> tuple[Path, Path, str, str]:
    from service.classifier.model_io import default_model_path, save_model
    from service.classifier.training import train_classifier
    from simulator.datasets import build_dataset

    data = build_dataset("envelope", seed=seed, period_mean_s=PERIOD_S)
    raw = train_classifier(data, n_hidden=60, seed=seed)
    raw_path = workdir / "raw-envelope-60.npz"
    save_model(raw, raw_path)
    residual_path = residual_model or default_model_path("residual")
    return (
        raw_path,
        residual_path,
        f"4:60:17 on raw measurements, trained here on `envelope` (seed {seed})",
        f"`{_shown(residual_path)}`",
    )


def _kept_sections(path: Path, parser: argparse.ArgumentParser) -> list[str]:
    """``--only sea-level``: the report file's lines from the altitude and weather section
    on (issues 19 and 21, kept as they are); a parser error naming the file without it."""
    from bench.ambient_cells import SECTION

    try:
        text = path.read_text()
    except OSError as error:
        parser.error(f"--only sea-level: {path}: {error.strerror or error}")
    at = text.find(f"\n{SECTION}\n")
    if at < 0:
        parser.error(
            f"--only sea-level: {path}: no '{SECTION}' section to keep (run without --only)"
        )
    return text[at + 1 :].rstrip("\n").split("\n")


def _shown(path: Path) -> Path:
    return path.relative_to(ROOT) if path.is_relative_to(ROOT) else path


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m bench.robustness", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--quick", action="store_true", help="a reduced grid, printed only")
    parser.add_argument("--seed", type=int, default=0, help="training data seed (0)")
    add_options(parser, os.cpu_count() or 1, "engines' passes through the pipeline")
    parser.add_argument("--residual-model", type=Path, default=None)
    parser.add_argument("--out", type=Path, default=None, help=f"report file (default {OUT})")
    parser.add_argument(
        "--save-results", type=Path, default=None, help="also pickle the scored cells here"
    )
    parser.add_argument(
        "--only-fault-pairs",
        action="store_true",
        help="run only the two-fault / untrained cells of issue 21 (bench/fault_pair_cells.py)"
        " and rewrite their section of the report",
    )
    parser.add_argument(
        "--only",
        choices=("all", "ambient", "sea-level"),
        default="all",
        help="ambient: only the altitude and weather cells, replacing their section of the "
        "report file; sea-level: everything before that section, keeping it and the "
        "sections after it as they are in the report file (all)",
    )
    args = parser.parse_args(argv)
    if args.only_fault_pairs:
        from bench import fault_pair_cells

        return fault_pair_cells.main(_forwarded(argv))
    if args.only == "ambient":
        from bench import ambient_cells

        return ambient_cells.main_only(parser, args)
    kept: list[str] | None = None  # --only sea-level: the report file's later sections
    if args.only == "sea-level":
        kept = _kept_sections(args.out or OUT, parser)
    start = time.perf_counter()
    import tempfile

    from tqdm import tqdm

    grid = conditions(args.quick)
    drives, drive_s = fault_free_drives(args.quick)
    slow = (
        [grid[0], grid[-1]]
        if args.quick
        else [
            c
            for c in grid
            if c.name
            in ("throttle 30 deg", "PID sine 2.0-3.8 krpm, 30 s", "30 deg, load sine 0.8-1.2, 30 s")
        ]
        + [c for c in grid if c.group in ("aged", "batch")][-3:]
    )
    from bench import ambient_cells, fault_pair_cells

    pair_grid = [] if kept is not None else fault_pair_cells.conditions(args.quick)
    ambient_grid = [] if kept is not None else ambient_cells.ambient_grid(args.quick)
    ambient_drives, ambient_drive_s = (
        (0, 0.0) if kept is not None else ambient_cells.drive_plan(args.quick)
    )
    total = len(grid) * len(fault_cases()) + len(drives) + len(slow)
    total += sum(len(c) for _, c in ambient_grid) * len(fault_cases())
    total += 2 * ambient_drives + (ambient_drives + 1) // 2  # sensor, learnt; auto every other
    total += len(pair_grid) * len(fault_pair_cells.cases())
    with tempfile.TemporaryDirectory() as tmp:
        raw_path, residual_path, raw_origin, residual_origin = _train_models(
            Path(tmp), args.seed, args.residual_model
        )
        setup = partial(init_models_from_bytes, raw_path.read_bytes(), residual_path.read_bytes())
        with (
            sweep_from_options(parser, args, setup) as sweep,
            tqdm(total=total, desc="robustness", unit="engine") as bar,
        ):
            where = sweep.where
            cells = grid_cells(grid, sweep=sweep, progress=bar.update)
            cells += drive_cells(drives, drive_s, sweep=sweep, progress=bar.update)
            slow_results = slow_leaks(slow, sweep=sweep, progress=bar.update)
            at_altitude, ambient_free, pairs = [], [], []
            ambient_wall = pairs_wall = 0.0
            if kept is None:
                ambient_start = time.perf_counter()
                at_altitude = ambient_cells.ambient_fault_cells(
                    ambient_grid, sweep=sweep, progress=bar.update
                )
                ambient_free = ambient_cells.ambient_drive_cells(
                    ambient_drives, ambient_drive_s, sweep=sweep, progress=bar.update
                )
                ambient_wall = time.perf_counter() - ambient_start
                pairs_start = time.perf_counter()
                pairs = fault_pair_cells.multi_cells(pair_grid, sweep=sweep, progress=bar.update)
                pairs_wall = time.perf_counter() - pairs_start
    wall = time.perf_counter() - start
    if args.save_results is not None:
        import pickle

        results = (cells, slow_results, at_altitude, ambient_free, wall, ambient_wall, where)
        args.save_results.write_bytes(pickle.dumps(results))
    if kept is not None:
        ambient_lines = kept
    else:
        ambient_lines = ambient_cells.report_lines(at_altitude, ambient_free, ambient_wall)
        ambient_lines += ["", *fault_pair_cells.report_lines(pairs, pairs_wall, args.quick)]
    text = report(
        cells, slow_results, args, wall, where, raw_origin, residual_origin, ambient_lines
    )
    print(text)
    if not args.quick or args.out:
        out = args.out or OUT
        write_text_atomically(out, text)
        _plot(cells, IMG / "robustness-conditions.png")
        print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    # main() of the module as imported, not of __main__: its tasks are then pickled by name
    # for a Dask worker (which imports bench.robustness), not by value with globals of their own
    from bench.robustness import main as imported_main

    raise SystemExit(imported_main())
