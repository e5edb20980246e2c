"""The paper's data sets (Sec. 5.1, Table 2, and Sec. 6), built from the engine simulation.

Every set holds the 17 states of Table 1 in order, a block of rows per state, as the target
matrix X_o of Fig. 5 expects. Each state's block is its own run of the engine:

- ``sec5`` (Table 2, 20 sets, 0.3 s): the engine runs at the steady state of the start angle
  *with the fault already present*; at t = 0 the throttle steps to the end angle, and the
  20 samples are taken at 0.3, 0.6, ... 6.0 s, i.e. across the ~6 s transient to the new
  steady state (Sec. 5.1: "covers almost all transient states").
- the Sec. 6 sets (0.5 s): the PID holds the speed reference; each state's run starts at the
  faulty steady state of the reference's (and load's) starting value and is sampled every
  0.5 s for 30 s (60 samples, 1020 rows a set). Fixed references therefore give constant
  signals plus noise; the sinusoidal and saw-tooth profiles have a 30 s period.

X is as measured: sensor-fault factors, then zero-mean normal noise with a standard
deviation of ``noise`` times each sensor signal's value at the 30 deg reference (the throttle,
the known input, is noise-free). Noise is seeded per (data set, set, state) from ``seed``.

``period_mean_s`` (None by default: the paper's sampled rows) makes each row what the
diagnostic service's sample is instead (``service.bus.sampling``, mode ``mean``): the mean of the
sensor frames of the period ``[t - period_mean_s, t)`` as the broadcaster sends them, one
measurement (one noise draw) per 10 ms tick, each column averaged over the ticks at which its
frame is due (``GenMsgCycleTime`` of ``dbc/engine.dbc``: throttle and speed every 10 ms,
pressure and temperature every 20 ms). A period that starts before t = 0 measures the run's
starting steady state for its ticks before 0 (the engine ran like that before the run).
"""

from __future__ import annotations

import csv
import io
import json
import zlib
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dbc.states import STATES, EngineState, Fault
from infra.atomic_file import write_bytes_atomically, write_text_atomically
from simulator.batch import BatchSimulation, EngineRun
from simulator.modes import (
    Ambient,
    Constant,
    OperatingMode,
    Profile,
    RandomSteps,
    Sawtooth,
    Sine,
    Step,
)
from simulator.params import DEFAULT_PARAMETERS, EngineParameters
from simulator.simulation import EngineSimulation, Measurement, reference_measurement
from simulator.sweep import Sweep, split

__all__ = [
    "Dataset",
    "DatasetSpec",
    "SetSpec",
    "DATASETS",
    "DEFAULT_NOISE",
    "TABLE2_STEPS",
    "get_spec",
    "build_dataset",
    "build_datasets",
    "load_dataset",
    "frame_cycles_ms",
    "period_means",
]

DEFAULT_NOISE = 0.02
"""Sec. 5.1: noise of about 2 % of each signal's mean amplitude."""

FORMAT_VERSION = 1

TABLE2_STEPS: tuple[tuple[float, float], ...] = (
    (22, 26), (22, 30), (22, 34), (22, 38),
    (26, 30), (26, 34), (26, 38), (26, 22),
    (30, 34), (30, 38), (30, 26), (30, 22),
    (34, 38), (34, 30), (34, 26), (34, 22),
    (38, 34), (38, 30), (38, 26), (38, 22),
)  # fmt: skip
"""Table 2 row by row (accelerating, then decelerating): set_id k is TABLE2_STEPS[k]."""

SEC6_PERIOD_S = 30.0
SEC6_SAMPLES = 60
LOAD_RANGE = (0.8, 1.2)
SPEED_RANGE_KRPM = (2.5, 3.5)


@dataclass(frozen=True)
class SetSpec:
    """One set: an operating mode, the engine (nominal or aged) and the sample times."""

    set_id: int
    description: str
    mode: OperatingMode
    sample_times_s: tuple[float, ...]
    aged: bool = False
    ambient_pressure_bar: float | None = None
    """The ambient pressure the set runs at (None: the engine's own, sea level)."""
    ambient_temperature_k: float | None = None
    """The ambient temperature the set runs at (None: the engine's own, 298 K)."""

    def ambient(self) -> Ambient:
        """The set's ambient for its runs (none given: the engine's constants, as before
        ambient could change)."""
        p, t = self.ambient_pressure_bar, self.ambient_temperature_k
        return Ambient(
            pressure=None if p is None else Constant(value=p),
            temperature=None if t is None else Constant(value=t),
        )

    def ambient_meta(self) -> dict[str, float]:
        """The set's ambient for the data set's metadata (nothing where it is the engine's:
        the sea-level sets' metadata is what it was)."""
        out = {}
        if self.ambient_pressure_bar is not None:
            out["ambient_pressure_bar"] = self.ambient_pressure_bar
        if self.ambient_temperature_k is not None:
            out["ambient_temperature_k"] = self.ambient_temperature_k
        return out


@dataclass(frozen=True)
class DatasetSpec:
    name: str
    description: str
    sample_s: float
    sets: tuple[SetSpec, ...]
    size_classes: bool = False
    """Each faulty run's magnitude drawn within its state's size class (:func:`size_class`),
    not the Table 1 magnitude itself; the label stays the state."""

    def runs(
        self, set_ids: Iterable[int] | None = None, states: Iterable[int] | None = None
    ) -> int:
        """How many engine runs a build makes (one per set and state)."""
        return len(self._pick_sets(set_ids)) * len(_pick_states(states))

    def _pick_sets(self, set_ids: Iterable[int] | None) -> list[SetSpec]:
        if set_ids is None:
            return list(self.sets)
        wanted = list(set_ids)
        known = {s.set_id: s for s in self.sets}
        unknown = [i for i in wanted if i not in known]
        if unknown:
            raise ValueError(f"data set {self.name} has no set {unknown}; sets: {sorted(known)}")
        return [known[i] for i in wanted]


def _pick_states(states: Iterable[int] | None) -> list[EngineState]:
    if states is None:
        return list(STATES)
    picked = []
    for index in states:
        if not 0 <= index < len(STATES):
            raise ValueError(f"state {index} is not a Table 1 state (0-{len(STATES) - 1})")
        picked.append(STATES[index])
    return picked


def _times(sample_s: float, count: int) -> tuple[float, ...]:
    return tuple(round(sample_s * k, 9) for k in range(1, count + 1))


def _sec5() -> DatasetSpec:
    times = _times(0.3, 20)
    sets = tuple(
        SetSpec(
            k,
            f"throttle step {a:g} -> {b:g} deg",
            OperatingMode.open_loop(Step(initial=a, final=b, at_s=0.0)),
            times,
        )
        for k, (a, b) in enumerate(TABLE2_STEPS)
    )
    return DatasetSpec(
        "sec5", "Table 2: 20 throttle-step sets, 17 states x 20 samples at 0.3 s", 0.3, sets
    )


def _sec6(
    name: str, description: str, reference: Profile, load: Profile | None = None, aged: bool = False
) -> DatasetSpec:
    mode = OperatingMode.speed_controlled(reference, load)
    times = _times(0.5, SEC6_SAMPLES)
    return DatasetSpec(name, description, 0.5, (SetSpec(0, description, mode, times, aged),))


ENVELOPE_SETTLE_S = 8.0
"""The first seconds of each ``envelope`` run, which a trainer drops: the service's speed
model (started at the first sample's measured speed) has not yet settled there."""


def _envelope_modes() -> list[tuple[str, OperatingMode]]:
    """The ``envelope`` data set's 22 operating modes, in its set order."""
    modes: list[tuple[str, OperatingMode]] = [
        (f"throttle {a:g} deg", OperatingMode.open_loop(Constant(value=a)))
        for a in (20.0, 22.5, 25.0, 27.5, 30.0, 32.5, 35.0, 37.5, 40.0)
    ]
    modes += [
        (
            "throttle sine 20-40 deg, 20 s",
            OperatingMode.open_loop(Sine(low=20, high=40, period_s=20)),
        ),
        (
            "throttle saw 20-40 deg, 15 s",
            OperatingMode.open_loop(Sawtooth(low=20, high=40, period_s=15)),
        ),
        (
            "throttle step 22 -> 38 deg at 20 s",
            OperatingMode.open_loop(Step(initial=22, final=38, at_s=20)),
        ),
        (
            "throttle step 38 -> 22 deg at 20 s",
            OperatingMode.open_loop(Step(initial=38, final=22, at_s=20)),
        ),
        (
            "throttle random 20-40 deg, 5 s",
            OperatingMode.open_loop(RandomSteps(low=20, high=40, hold_s=5, seed=3)),
        ),
        *(
            (f"PID {v:.1f} krpm", OperatingMode.speed_controlled(Constant(value=v)))
            for v in (2.0, 2.9, 3.8)
        ),
        (
            "PID sine 2.0-3.8 krpm, 30 s",
            OperatingMode.speed_controlled(Sine(low=2.0, high=3.8, period_s=30)),
        ),
        (
            "PID saw 2.0-3.8 krpm, 30 s",
            OperatingMode.speed_controlled(Sawtooth(low=2.0, high=3.8, period_s=30)),
        ),
        (
            "throttle 30 deg, load sine 0.8-1.2, 30 s",
            OperatingMode.open_loop(Constant(value=30), Sine(low=0.8, high=1.2, period_s=30)),
        ),
        (
            "PID 3.0 krpm, load saw 0.8-1.2, 30 s",
            OperatingMode.speed_controlled(
                Constant(value=3.0), Sawtooth(low=0.8, high=1.2, period_s=30)
            ),
        ),
        (
            "throttle sine 22-38 deg, 25 s, load sine 0.8-1.2, 17 s",
            OperatingMode.open_loop(
                Sine(low=22, high=38, period_s=25), Sine(low=0.8, high=1.2, period_s=17)
            ),
        ),
    ]
    return modes


def _envelope() -> DatasetSpec:
    """The operating envelope (issue: diagnosis that holds wherever the engine runs): throttle
    20-40 deg held, stepped, swept and random, PID driving 2.0-3.8 krpm, load changes; each
    state's run 40 s from its faulty steady state, sampled every 0.5 s. Each faulty run's size
    is drawn within its state's size class (:func:`size_class`), so that the network learns
    the sizes between Table 1's as well as Table 1's own."""
    times = _times(0.5, 80)
    modes = _envelope_modes()
    sets = tuple(SetSpec(k, text, mode, times) for k, (text, mode) in enumerate(modes))
    return DatasetSpec(
        "envelope",
        f"operating envelope: {len(sets)} sets (throttle 20-40 deg, PID 2.0-3.8 krpm, loads), "
        "17 states x 40 s at 0.5 s, each fault's size drawn within its Table 1 size class",
        0.5,
        sets,
        size_classes=True,
    )


ENVELOPE_AMBIENTS: tuple[tuple[str, float | None, float | None], ...] = (
    ("0.85 bar (1,400 m)", 0.85, None),
    ("0.73 bar (2,700 m)", 0.73, None),
    ("248 K (-25 degC)", None, 248.15),
    ("321 K (+48 degC)", None, 321.15),
)
"""The ambients of ``envelope-ambient``'s added sets (name, pressure bar, temperature K;
None: the engine's own): beyond the issue's 0-2,500 m and -20..+45 degC on every side, and
none of bench/ambient_cells.py's ambients, so that those cells stay independent checks."""

ENVELOPE_AMBIENT_MODES = (
    "throttle 25 deg",
    "throttle 32.5 deg",
    "throttle 40 deg",
    "throttle sine 20-40 deg, 20 s",
    "PID 2.0 krpm",
    "PID 3.8 krpm",
    "PID sine 2.0-3.8 krpm, 30 s",
    "PID saw 2.0-3.8 krpm, 30 s",
    "PID 3.0 krpm, load saw 0.8-1.2, 30 s",
)
"""The ``envelope`` modes that ``envelope-ambient`` runs again at each of its ambients."""


def _envelope_ambient() -> DatasetSpec:
    """``envelope`` (its 22 sets at sea level and 298 K, set ids 0-21) and nine of its modes
    again at each of :data:`ENVELOPE_AMBIENTS` (issue 19): at altitude the same speed takes
    more throttle (up to 45 deg at 2,000 m on the PID sine), where a leak moves the manifold
    pressure less (r_p -0.03 against -0.057 at sea level for a 10 % leak at 3.5 krpm), a
    pattern the sea-level envelope never shows; the residual front end is given each set's
    ambient (``residual_rows``)."""
    times = _times(0.5, 80)
    modes = _envelope_modes()
    sets = [SetSpec(k, text, mode, times) for k, (text, mode) in enumerate(modes)]
    by_name = dict(modes)
    for where, pressure, temperature in ENVELOPE_AMBIENTS:
        for text in ENVELOPE_AMBIENT_MODES:
            sets.append(
                SetSpec(
                    len(sets),
                    f"{text}, {where}",
                    by_name[text],
                    times,
                    False,
                    pressure,
                    temperature,
                )
            )
    return DatasetSpec(
        "envelope-ambient",
        f"operating envelope at sea level and at {len(ENVELOPE_AMBIENTS)} other ambients: "
        f"{len(sets)} sets, 17 states x 40 s at 0.5 s, each fault's size drawn within its "
        "Table 1 size class",
        0.5,
        tuple(sets),
        size_classes=True,
    )


def _registry() -> dict[str, DatasetSpec]:
    low, high = SPEED_RANGE_KRPM
    saw_ref = Sawtooth(low=low, high=high, period_s=SEC6_PERIOD_S)
    sine_ref = Sine(low=low, high=high, period_s=SEC6_PERIOD_S)
    nominal = Constant(value=3.0)
    sine_load = Sine(low=LOAD_RANGE[0], high=LOAD_RANGE[1], period_s=SEC6_PERIOD_S)
    saw_load = Sawtooth(low=LOAD_RANGE[0], high=LOAD_RANGE[1], period_s=SEC6_PERIOD_S)
    specs = [
        _sec5(),
        *(
            _sec6(
                f"ref-{v:.1f}", f"Sec. 6.1: fixed speed reference {v:.1f} krpm", Constant(value=v)
            )
            for v in (2.5, 3.0, 3.5)
        ),
        _sec6("ref-sine", "Sec. 6.1: sinusoidal speed reference 2.5-3.5 krpm, 30 s", sine_ref),
        _sec6("ref-sawtooth", "Sec. 6.1: saw-tooth speed reference 2.5-3.5 krpm, 30 s", saw_ref),
        _sec6("load-sawtooth", "Sec. 6.2: saw-tooth load 0.8-1.2 x, 3.0 krpm", nominal, saw_load),
        _sec6("load-sine", "Sec. 6.2: sinusoidal load 0.8-1.2 x, 3.0 krpm", nominal, sine_load),
        _sec6("aged", "Sec. 6.3: displacement +1 %, 3.0 krpm, constant load", nominal, aged=True),
        _sec6(
            "combined",
            "Sec. 6.4: saw-tooth reference, sinusoidal load and displacement +1 %",
            saw_ref,
            sine_load,
            aged=True,
        ),
        _envelope(),
        _envelope_ambient(),
    ]
    return {s.name: s for s in specs}


DATASETS: dict[str, DatasetSpec] = _registry()
"""The named data sets, in the paper's order."""


def get_spec(name: str) -> DatasetSpec:
    try:
        return DATASETS[name]
    except KeyError:
        raise ValueError(f"unknown data set {name!r}; known: {', '.join(DATASETS)}") from None


@dataclass
class Dataset:
    """Rows of measurements with their Table 1 state, set and time (see module docstring)."""

    X: np.ndarray
    state: np.ndarray
    set_id: np.ndarray
    t_s: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)

    COLUMNS = Measurement.COLUMNS

    def __post_init__(self) -> None:
        self.X = np.asarray(self.X, dtype=np.float64).reshape(-1, 4)
        self.state = np.asarray(self.state, dtype=np.int64).reshape(-1)
        self.set_id = np.asarray(self.set_id, dtype=np.int64).reshape(-1)
        self.t_s = np.asarray(self.t_s, dtype=np.float64).reshape(-1)
        n = self.X.shape[0]
        if not (self.state.shape[0] == self.set_id.shape[0] == self.t_s.shape[0] == n):
            raise ValueError("data set arrays X, state, set_id and t_s differ in length")

    @property
    def name(self) -> str:
        return str(self.meta.get("name", ""))

    def __len__(self) -> int:
        return int(self.X.shape[0])

    @property
    def reference(self) -> np.ndarray:
        """The Sec. 5.1 normalisation reference (30 deg steady state), in column order."""
        ref = self.meta["reference"]
        return np.array([ref[c] for c in self.COLUMNS])

    def normalised(self) -> np.ndarray:
        """(x - x_ss) / x_ss of Sec. 5.1, with x_ss the 30 deg steady state."""
        ref = self.reference
        return (self.X - ref) / ref

    def subset(self, set_ids: Sequence[int]) -> Dataset:
        """The rows of the given sets, in their stored order."""
        mask = np.isin(self.set_id, list(set_ids))
        return Dataset(self.X[mask], self.state[mask], self.set_id[mask], self.t_s[mask], self.meta)

    # --- files -------------------------------------------------------------------------------
    def save_npz(self, path: str | Path) -> None:
        """Write ``X``, ``state``, ``set_id``, ``t_s`` and ``meta`` (JSON) atomically."""
        buffer = io.BytesIO()
        np.savez_compressed(
            buffer,
            X=self.X,
            state=self.state,
            set_id=self.set_id,
            t_s=self.t_s,
            meta=np.array(json.dumps(self.meta)),
        )
        write_bytes_atomically(path, buffer.getvalue())

    def save_csv(self, path: str | Path) -> None:
        """The same as CSV: a ``# meta: {json}`` line, a header, one row per sample."""
        out = io.StringIO()
        out.write(_CSV_META + json.dumps(self.meta) + "\n")
        writer = csv.writer(out, lineterminator="\n")
        writer.writerow(["set_id", "state", "t_s", *self.COLUMNS])
        for k in range(len(self)):
            writer.writerow(
                [int(self.set_id[k]), int(self.state[k]), repr(float(self.t_s[k]))]
                + [repr(float(v)) for v in self.X[k]]
            )
        write_text_atomically(path, out.getvalue())


_CSV_META = "# meta: "


def load_dataset(path: str | Path) -> Dataset:
    """Read a data set written by :meth:`Dataset.save_npz` or :meth:`Dataset.save_csv`.

    Raises ValueError naming the file and what is wrong with it.
    """
    p = Path(path)
    try:
        if p.suffix.lower() == ".csv":
            return _load_csv(p)
        return _load_npz(p)
    except OSError as exc:
        raise ValueError(f"cannot read data set file {p}: {exc.strerror or exc}") from None
    except (ValueError, KeyError, TypeError, zlib.error) as exc:
        raise ValueError(f"bad data set file {p}: {exc}") from None


def _load_npz(p: Path) -> Dataset:
    with np.load(p, allow_pickle=False) as npz:
        missing = {"X", "state", "set_id", "t_s", "meta"} - set(npz.files)
        if missing:
            raise ValueError(f"missing arrays {sorted(missing)}")
        meta = json.loads(str(npz["meta"]))
        return Dataset(npz["X"], npz["state"], npz["set_id"], npz["t_s"], meta)


def _load_csv(p: Path) -> Dataset:
    with p.open(encoding="utf-8", newline="") as handle:
        first = handle.readline()
        if not first.startswith(_CSV_META):
            raise ValueError(f"first line must start with {_CSV_META!r}")
        meta = json.loads(first[len(_CSV_META) :])
        reader = csv.reader(handle)
        header = next(reader, None)
        expected = ["set_id", "state", "t_s", *Measurement.COLUMNS]
        if header != expected:
            raise ValueError(f"header {header} is not {expected}")
        rows = [[float(v) for v in row] for row in reader if row]
    table = np.array(rows, dtype=np.float64).reshape(-1, len(expected))
    return Dataset(table[:, 3:], table[:, 1], table[:, 0], table[:, 2], meta)


def frame_cycles_ms() -> dict[str, int]:
    """Per measurement column, the cycle time of the DBC frame that carries it (ms)."""
    from simulator.broadcast import frame_cycles_ms as cycles  # python-can only when needed

    return cycles()


def period_means(
    sim: EngineSimulation, times_s: Sequence[float], period_s: float = 0.5
) -> np.ndarray:
    """Run ``sim`` and return, per sample time t, the mean of its sensor frames over
    ``[t - period_s, t)`` as the service samples them (module docstring); rows x 4."""
    by_column = frame_cycles_ms()
    cycles = [by_column[c] for c in Measurement.COLUMNS]
    ticks, ends = _period_ticks(times_s, int(round(period_s * 1000.0)), cycles)
    rows = np.empty((len(ticks), 4))
    for k, t_ms in enumerate(ticks):
        sim.advance_to(max(float(t_ms), 0.0) / 1000.0)
        rows[k] = sim.measure().as_array()
    return _window_means(rows, ticks, ends, int(round(period_s * 1000.0)), cycles)


def _period_ticks(
    times_s: Sequence[float], period_ms: int, cycles_ms: Sequence[int]
) -> tuple[np.ndarray, list[int]]:
    """The frame ticks [ms] that the periods ending at ``times_s`` cover, and those ends."""
    tick_ms = int(np.gcd.reduce(np.asarray(cycles_ms)))
    if period_ms % tick_ms:
        raise ValueError(f"period {period_ms} ms is not a multiple of the {tick_ms} ms tick")
    ends = [int(round(t * 1000.0)) for t in times_s]
    first = min(ends) - period_ms
    return np.arange(first - first % tick_ms, max(ends), tick_ms), ends


def _window_means(
    rows: np.ndarray,
    ticks: np.ndarray,
    ends: Sequence[int],
    period_ms: int,
    cycles_ms: Sequence[int],
) -> np.ndarray:
    """Per end, each column's mean over the ticks of ``[end - period, end)`` at which its
    frame is due; ``rows`` is (..., ticks, 4), the result (..., ends, 4)."""
    due = np.stack([ticks % c == 0 for c in cycles_ms], axis=1)  # ticks x columns
    out = np.empty((*rows.shape[:-2], len(ends), 4))
    for i, end in enumerate(ends):
        window = (ticks >= end - period_ms) & (ticks < end)
        for j in range(4):
            out[..., i, j] = rows[..., window & due[:, j], j].mean(axis=-1)
    return out


MIN_RUNS_PER_TASK = 32
"""A task's fewest engines: at a few dozen engines the batch simulator's cost per step is
almost all fixed (docs/simulator-bench.md), which smaller tasks would only repeat."""


@dataclass(frozen=True)
class _Chunk:
    """A task of a build: some runs of one sample-time grid, measured as one batch."""

    runs: tuple[EngineRun, ...]
    sample_times: tuple[float, ...]
    period_ms: int
    cycles: tuple[int, ...]


def _measure_chunk(chunk: _Chunk) -> np.ndarray:
    return _measure_batch(chunk.runs, chunk.sample_times, chunk.period_ms, chunk.cycles)


def _measure_batch(
    runs: Sequence[EngineRun], times_s: Sequence[float], period_ms: int, cycles: Sequence[int]
) -> np.ndarray:
    """(runs, samples, 4): each run measured at the sample times (one noise draw each), or
    with ``period_ms`` the period means of its frames, all runs integrated as one batch."""
    sim = BatchSimulation(runs)
    if period_ms:
        ticks, ends = _period_ticks(times_s, period_ms, cycles)
        grid = [max(float(t), 0.0) / 1000.0 for t in ticks]
    else:
        grid = list(times_s)
    rows = np.empty((len(runs), len(grid), 4))
    for k, t in enumerate(grid):
        sim.advance_to(t)
        rows[:, k, :] = sim.measure()
    if period_ms:
        return _window_means(rows, ticks, ends, period_ms, cycles)
    return rows


def size_class(state: EngineState) -> tuple[float, float]:
    """The magnitudes that a Table 1 state stands for: halfway to its neighbours of the same
    family (and, for sensors, the same direction), and 30 % of a step beyond the smallest
    and the largest size (leak 5 %: 3.5-7.5 %, EGR 100 %: 87.5-100 %, sensor x 0.9:
    0.85-0.93)."""
    healthy = state.family.healthy_magnitude
    family = sorted(
        (
            s.magnitude
            for s in STATES
            if s.family is state.family and (s.magnitude > healthy) == (state.magnitude > healthy)
        ),
        key=lambda m: abs(m - healthy),
    )
    k = family.index(state.magnitude)
    step = abs(family[1] - family[0]) if len(family) > 1 else abs(state.magnitude - healthy)
    sign = 1.0 if state.magnitude > healthy else -1.0
    inner = (family[k - 1] + state.magnitude) / 2 if k > 0 else state.magnitude - sign * 0.3 * step
    outer = (
        (family[k + 1] + state.magnitude) / 2
        if k + 1 < len(family)
        else state.magnitude + sign * 0.3 * step
    )
    low, high = sorted((inner, outer))
    lo_valid, hi_valid = state.family.valid_range
    return max(low, lo_valid), min(high, hi_valid)


def _run_fault(state: EngineState, spread: bool, run_seed: int) -> tuple[Fault, ...]:
    if state.index == 0:
        return ()
    if not spread:
        return (state.fault(0.0),)
    low, high = size_class(state)
    u = float(np.random.default_rng([run_seed, 7]).random())
    return (Fault(state.family, low + (high - low) * u, 0.0),)


def _run_seed(seed: int, name: str, set_id: int, state: int) -> int:
    sequence = np.random.SeedSequence([seed, zlib.crc32(name.encode()), set_id, state])
    return int(sequence.generate_state(1)[0])


def build_dataset(
    name: str,
    seed: int = 0,
    noise: float = DEFAULT_NOISE,
    progress: Callable[[int], object] | None = None,
    *,
    set_ids: Iterable[int] | None = None,
    states: Iterable[int] | None = None,
    params: EngineParameters | None = None,
    period_mean_s: float | None = None,
    sweep: Sweep | None = None,
) -> Dataset:
    """Simulate the named data set; ``progress(k)`` is called as each batch of k runs ends.

    ``set_ids`` and ``states`` restrict the build to some sets / Table 1 states (rows keep
    the full build's order). ``params`` is the nominal engine (the aged sets age it).
    ``period_mean_s`` gives each row as the service samples it, the mean of the frames of
    that period (module docstring). ``sweep`` runs the batches on its workers
    (:mod:`simulator.sweep`; default here). The same arguments give the same data, whatever
    runs it.
    """
    selection = {name: (set_ids, states)}
    return build_datasets(
        [name],
        seed,
        noise,
        progress,
        params=params,
        period_mean_s=period_mean_s,
        selection=selection,
        sweep=sweep,
    )[0]


def build_datasets(
    names: Sequence[str | DatasetSpec],
    seed: int = 0,
    noise: float = DEFAULT_NOISE,
    progress: Callable[[int], object] | None = None,
    *,
    params: EngineParameters | None = None,
    period_mean_s: float | None = None,
    selection: dict[str, tuple[Iterable[int] | None, Iterable[int] | None]] | None = None,
    sweep: Sweep | None = None,
) -> list[Dataset]:
    """Several data sets at once: every run of every set that shares a sample-time grid is
    one engine of one batch (simulator.batch), so the Sec. 6 sets cost little more together
    than one of them. Each data set is the one :func:`build_dataset` builds with the same
    arguments; ``selection`` maps a name to its (set_ids, states) restriction. With a
    ``sweep``, each grid's runs are split into up to ``sweep.workers`` tasks of at least
    ``MIN_RUNS_PER_TASK`` runs. A name may be a :class:`DatasetSpec` of its own (the
    training sets ``fdi-service calibrate`` builds for a calibrated engine)."""
    specs = [n if isinstance(n, DatasetSpec) else get_spec(n) for n in names]
    if not (np.isfinite(noise) and 0.0 <= noise <= 0.5):
        raise ValueError(f"noise {noise!r} must be a fraction in [0, 0.5]")
    period_ms = 0
    cycles: list[int] = []
    if period_mean_s is not None:
        if not (np.isfinite(period_mean_s) and 0.0 < period_mean_s <= 60.0):
            raise ValueError(f"period {period_mean_s!r} s must be in (0, 60]")
        period_ms = int(round(period_mean_s * 1000.0))
        by_column = frame_cycles_ms()
        cycles = [by_column[c] for c in Measurement.COLUMNS]
    nominal = params or DEFAULT_PARAMETERS
    picked: list[tuple[DatasetSpec, list[SetSpec], list[EngineState]]] = []
    for spec in specs:
        set_ids, states = (selection or {}).get(spec.name, (None, None))
        picked.append((spec, spec._pick_sets(set_ids), _pick_states(states)))
    spread = {spec.name: spec.size_classes for spec in specs}
    # One batch per distinct sample-time grid (every registered data set has one of two).
    groups: dict[tuple[float, ...], list[tuple[str, SetSpec, EngineState]]] = {}
    for spec, sets, picked_states in picked:
        for set_spec in sets:
            for state in picked_states:
                groups.setdefault(set_spec.sample_times_s, []).append((spec.name, set_spec, state))
    # Engine k's rows do not depend on the batch around it (simulator.batch), so the chunks
    # (one per grid in this process, a few per grid for workers) give the same data.
    keys: list[tuple[str, int, int]] = []
    chunks: list[_Chunk] = []
    for sample_times, members in groups.items():
        parts = 1 if sweep is None else sweep.workers
        for part in split(members, parts, at_least=MIN_RUNS_PER_TASK):
            keys += [(name, set_spec.set_id, state.index) for name, set_spec, state in part]
            runs = tuple(
                EngineRun(
                    params=nominal.aged() if set_spec.aged else nominal,
                    mode=set_spec.mode,
                    faults=_run_fault(
                        state,
                        spread[name],
                        _run_seed(seed, name, set_spec.set_id, state.index),
                    ),
                    noise_fraction=noise,
                    seed=_run_seed(seed, name, set_spec.set_id, state.index),
                    ambient=set_spec.ambient(),
                )
                for name, set_spec, state in part
            )
            chunks.append(_Chunk(runs, sample_times, period_ms, tuple(cycles)))
    results = map(_measure_chunk, chunks) if sweep is None else sweep.map(_measure_chunk, chunks)
    blocks: list[np.ndarray] = []
    for chunk, rows in zip(chunks, results, strict=True):
        blocks += list(rows)
        if progress is not None:
            progress(len(chunk.runs))
    measured = dict(zip(keys, blocks, strict=True))
    return [
        _assemble(spec, sets, picked_states, measured, seed, noise, nominal, period_mean_s, cycles)
        for spec, sets, picked_states in picked
    ]


def _assemble(
    spec: DatasetSpec,
    sets: list[SetSpec],
    picked_states: list[EngineState],
    measured: dict[tuple[str, int, int], np.ndarray],
    seed: int,
    noise: float,
    nominal: EngineParameters,
    period_mean_s: float | None,
    cycles: list[int],
) -> Dataset:
    blocks: list[np.ndarray] = []
    labels: list[np.ndarray] = []
    set_col: list[np.ndarray] = []
    times: list[np.ndarray] = []
    for set_spec in sets:
        for state in picked_states:
            count = len(set_spec.sample_times_s)
            blocks.append(measured[(spec.name, set_spec.set_id, state.index)])
            labels.append(np.full(count, state.index))
            set_col.append(np.full(count, set_spec.set_id))
            times.append(np.array(set_spec.sample_times_s))
    # the classifier's four columns (the ambient sensors are not in the data sets)
    reference = {c: getattr(reference_measurement(nominal), c) for c in Measurement.COLUMNS}
    meta: dict[str, Any] = {
        "format_version": FORMAT_VERSION,
        "name": spec.name,
        "description": spec.description,
        "columns": list(Measurement.COLUMNS),
        "seed": seed,
        "sample_s": spec.sample_s,
        "noise_fraction": noise,
        "noise_std": {
            column: 0.0 if column == "throttle_deg" else noise * abs(value)
            for column, value in reference.items()
        },
        "period_mean_s": period_mean_s,
        "frame_cycles_ms": dict(zip(Measurement.COLUMNS, cycles, strict=True)) if cycles else None,
        "reference": reference,
        "reference_is": "healthy steady state of the nominal engine at 30 deg (Sec. 5.1)",
        "parameters": nominal.model_dump(exclude_none=True),
        "aged_displacement_l": nominal.aged().displacement_l,
        "states": [s.slug for s in picked_states],
        "sets": [
            {
                "set_id": s.set_id,
                "description": s.description,
                "aged": s.aged,
                "mode": s.mode.model_dump(),
                "samples_per_state": len(s.sample_times_s),
                **s.ambient_meta(),
            }
            for s in sets
        ],
    }
    if not blocks:
        empty = np.zeros((0,))
        return Dataset(np.zeros((0, 4)), empty, empty, empty, meta)
    return Dataset(
        np.concatenate(blocks),
        np.concatenate(labels),
        np.concatenate(set_col),
        np.concatenate(times),
        meta,
    )
