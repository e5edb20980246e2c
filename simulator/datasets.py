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
import os
import tempfile
import zlib
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dbc.states import STATES, EngineState
from simulator.modes import Constant, OperatingMode, Profile, Sawtooth, Sine, Step
from simulator.params import DEFAULT_PARAMETERS, EngineParameters
from simulator.simulation import EngineSimulation, Measurement, reference_measurement

__all__ = [
    "Dataset",
    "DatasetSpec",
    "SetSpec",
    "DATASETS",
    "DEFAULT_NOISE",
    "TABLE2_STEPS",
    "dataset_names",
    "get_spec",
    "build_dataset",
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


@dataclass(frozen=True)
class DatasetSpec:
    name: str
    description: str
    sample_s: float
    sets: tuple[SetSpec, ...]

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
    ]
    return {s.name: s for s in specs}


DATASETS: dict[str, DatasetSpec] = _registry()
"""The named data sets, in the paper's order."""


def dataset_names() -> list[str]:
    return list(DATASETS)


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
        _write_atomically(Path(path), buffer.getvalue())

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
        _write_atomically(Path(path), out.getvalue().encode("utf-8"))


_CSV_META = "# meta: "


def _write_atomically(path: Path, data: bytes) -> None:
    directory = path.parent if str(path.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=directory)
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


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
    from dbc import load_engine_database
    from simulator.broadcast import SIGNAL_SOURCES, cyclic_frames

    database = load_engine_database()
    cycles: dict[str, int] = {}
    for frame in cyclic_frames(database):
        for signal in database.get_message_by_name(frame.name).signals:
            source = SIGNAL_SOURCES.get(signal.name)
            if source is not None:
                cycles[source.attribute] = frame.cycle_ms
    missing = [c for c in Measurement.COLUMNS if c not in cycles]
    if missing:
        raise ValueError(f"no DBC frame carries {missing}")
    return cycles


def period_means(
    sim: EngineSimulation, times_s: Sequence[float], period_s: float = 0.5
) -> np.ndarray:
    """Run ``sim`` and return, per sample time t, the mean of its sensor frames over
    ``[t - period_s, t)`` as the service samples them (module docstring); rows x 4."""
    by_column = frame_cycles_ms()
    cycles = [by_column[c] for c in Measurement.COLUMNS]
    return _period_means(sim, times_s, int(round(period_s * 1000.0)), cycles)


def _period_means(
    sim: EngineSimulation, times_s: Sequence[float], period_ms: int, cycles_ms: Sequence[int]
) -> np.ndarray:
    """Rows of period means of the frames (see the module docstring), one per sample time."""
    tick_ms = int(np.gcd.reduce(np.asarray(cycles_ms)))
    if period_ms % tick_ms:
        raise ValueError(f"period {period_ms} ms is not a multiple of the {tick_ms} ms tick")
    ends = [int(round(t * 1000.0)) for t in times_s]
    first = min(ends) - period_ms
    ticks = np.arange(first - first % tick_ms, max(ends), tick_ms)
    rows = np.empty((len(ticks), 4))
    for k, t_ms in enumerate(ticks):
        sim.advance_to(max(float(t_ms), 0.0) / 1000.0)
        rows[k] = sim.measure().as_array()
    due = np.stack([ticks % c == 0 for c in cycles_ms], axis=1)  # ticks x columns
    out = np.empty((len(ends), 4))
    for i, end in enumerate(ends):
        window = (ticks >= end - period_ms) & (ticks < end)
        for j in range(4):
            out[i, j] = rows[window & due[:, j], j].mean()
    return out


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
) -> Dataset:
    """Simulate the named data set; ``progress(1)`` is called after each run.

    ``set_ids`` and ``states`` restrict the build to some sets / Table 1 states (rows keep
    the full build's order). ``period_mean_s`` gives each row as the service samples it,
    the mean of the frames of that period (module docstring). The same arguments give the
    same data.
    """
    spec = get_spec(name)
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
    sets = spec._pick_sets(set_ids)
    picked_states = _pick_states(states)
    blocks: list[np.ndarray] = []
    labels: list[np.ndarray] = []
    set_col: list[np.ndarray] = []
    times: list[np.ndarray] = []
    for set_spec in sets:
        engine = nominal.aged() if set_spec.aged else nominal
        for state in picked_states:
            faults = [] if state.index == 0 else [state.fault(0.0)]
            sim = EngineSimulation(
                engine,
                mode=set_spec.mode,
                faults=faults,
                noise_fraction=noise,
                seed=_run_seed(seed, name, set_spec.set_id, state.index),
            )
            count = len(set_spec.sample_times_s)
            if period_ms:
                blocks.append(_period_means(sim, set_spec.sample_times_s, period_ms, cycles))
            else:
                blocks.append(sim.sample(set_spec.sample_times_s))
            labels.append(np.full(count, state.index))
            set_col.append(np.full(count, set_spec.set_id))
            times.append(np.array(set_spec.sample_times_s))
            if progress is not None:
                progress(1)
    reference = reference_measurement(nominal)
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
            for column, value in asdict(reference).items()
        },
        "period_mean_s": period_mean_s,
        "frame_cycles_ms": dict(zip(Measurement.COLUMNS, cycles, strict=True)) if cycles else None,
        "reference": asdict(reference),
        "reference_is": "healthy steady state of the nominal engine at 30 deg (Sec. 5.1)",
        "parameters": nominal.model_dump(),
        "aged_displacement_l": nominal.aged().displacement_l,
        "states": [s.slug for s in picked_states],
        "sets": [
            {
                "set_id": s.set_id,
                "description": s.description,
                "aged": s.aged,
                "mode": s.mode.model_dump(),
                "samples_per_state": len(s.sample_times_s),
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
