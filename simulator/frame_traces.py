"""The batch simulator's frames: per-engine sensor signals at the broadcaster's frame times.

:func:`simulate_frames` is the batch API the benchmarks use: per-engine arrays of the sensor
signals at the broadcaster's frame times (``dbc/engine.dbc``: 0x120 throttle and speed every
10 ms, 0x121 pressure and temperature every 20 ms, 0x122 barometric pressure and ambient
temperature every 100 ms), with one noise draw per 10 ms tick as the broadcaster measures, and
the true fault magnitudes at every tick (:class:`FrameTraces`). The engines are integrated by
:class:`~simulator.batch.BatchSimulation` in chunks, in this process or in worker processes
(:mod:`simulator.processes`) that write their rows into shared memory.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from multiprocessing import shared_memory

import numpy as np

from dbc.states import FaultFamily, UntrainedFamily, UntrainedFault
from simulator import processes
from simulator.batch import (
    ALL_FAMILIES,
    FAMILIES,
    UNTRAINED_FAMILIES,
    BatchSimulation,
    EngineRun,
    order_by_inputs,
)
from simulator.simulation import DEFAULT_STEP_S, Measurement

__all__ = ["FrameTraces", "simulate_frames"]

# Float values a chunk of simulate_frames may hold while it runs (10 per engine and tick).
_CHUNK_VALUES = 2**24


@dataclass
class FrameTraces:
    """Per-engine sensor signals at the broadcaster's frame times, and the true faults.

    ``values[column]`` is (N, len(times_s[column])) for each column of
    :attr:`Measurement.COLUMNS` (throttle_deg, manifold_pressure_bar, manifold_temperature_k,
    engine_speed_krpm), then of :attr:`Measurement.AMBIENT_COLUMNS` (barometric_pressure_bar,
    ambient_temperature_k) when the frame cycles include them (the DBC's do), at the ticks its
    frame is sent (``times_s[column]``, seconds from 0). ``tick_times_s`` (every 10 ms tick)
    is the time base of ``fault_family`` (codes of :data:`FAMILY_CODES`),
    ``fault_size_percent`` and, when asked for, ``magnitudes`` (per family), all (N, ticks);
    ``true_values`` (N, ticks, 4) and ``true_ambient`` (N, ticks, 2: p_a, T_a) when asked for.

    Faults outside Table 1 (issue 21) are truthful too: ``fault_family`` carries their
    ``UntrainedFamily.truth_code`` (32-36, never a ``FaultType`` nor a state index) when one is
    the latest-onset fault, ``fault_mask`` (N, ticks; bit i: ``ALL_FAMILIES[i]`` present) has
    every fault of a combination, and ``untrained_magnitudes`` their magnitudes (with
    ``fault_magnitudes``, when a run has one).
    """

    runs: tuple[EngineRun, ...]
    tick_times_s: np.ndarray
    times_s: dict[str, np.ndarray]
    values: dict[str, np.ndarray]
    fault_family: np.ndarray
    fault_size_percent: np.ndarray
    magnitudes: dict[FaultFamily, np.ndarray]
    cycles_ms: dict[str, int]
    true_values: np.ndarray | None = None
    true_ambient: np.ndarray | None = None
    fault_mask: np.ndarray | None = None
    untrained_magnitudes: dict[UntrainedFamily, np.ndarray] = field(default_factory=dict)

    def engine(self, k: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Engine k's signals: column -> (frame times, values)."""
        return {c: (self.times_s[c], self.values[c][k]) for c in self.values}


def simulate_frames(
    runs: Sequence[EngineRun],
    duration_s: float,
    *,
    cycles_ms: dict[str, int] | None = None,
    true_values: bool = False,
    fault_magnitudes: bool = False,
    chunk: int = 2048,
    workers: int = 1,
    step_s: float = DEFAULT_STEP_S,
) -> FrameTraces:
    """Simulate every run for ``duration_s`` and return its frames (:class:`FrameTraces`).

    At every tick t = 0, 10 ms, ... <= ``duration_s`` each engine is advanced to t and
    measured once (sensor-fault factors, then noise from its own generator seeded by its
    run's ``seed``), as :class:`~simulator.broadcast.SensorBroadcaster` does; each signal is
    kept at the ticks its frame is due (``cycles_ms``: column -> cycle; by default the DBC's
    ``GenMsgCycleTime``; the ambient columns only when it names them). The ambient sensors
    draw their noise from their own generator, once a tick as well. The true fault family and
    size come at every tick; with ``fault_magnitudes`` every family's magnitude too, with
    ``true_values`` the physics and the ambient.

    Runs are integrated ``chunk`` engines at a time (fewer for long runs, so that a chunk's
    working arrays stay near 128 MB), the chunks in this process or, with ``workers`` > 1,
    in that many worker processes that write their rows of the result into shared memory:
    engine k's trace is the same whatever the batch, the chunk or the number of workers. The
    result takes about 37 bytes per engine and 10 ms tick (6 signals, family, size and the
    fault mask), 32 more with ``fault_magnitudes`` (72 when a run has an untrained fault)
    and 48 more with ``true_values``: a thousand engines for 60 s are some 220 MB; split
    longer grids into several calls (the traces do not depend on it).
    """
    if not (math.isfinite(duration_s) and duration_s >= 0.0):
        raise ValueError(f"duration {duration_s!r} s must be a finite time >= 0")
    if chunk < 1 or workers < 1:
        raise ValueError(f"chunk {chunk!r} and workers {workers!r} must be >= 1")
    if cycles_ms is None:
        from simulator.broadcast import frame_cycles_ms

        cycles_ms = frame_cycles_ms()
    tick_ms = math.gcd(*cycles_ms.values())
    ticks_ms = np.arange(0, int(math.floor(duration_s * 1000.0 + 1e-6)) + 1, tick_ms)
    columns = (
        *Measurement.COLUMNS,
        *(c for c in Measurement.AMBIENT_COLUMNS if c in cycles_ms),
    )
    untrained = any(isinstance(f, UntrainedFault) for run in runs for f in run.faults)
    layout = _TraceLayout(
        ticks_ms=ticks_ms,
        due={c: ticks_ms % cycles_ms[c] == 0 for c in columns},
        fault_magnitudes=fault_magnitudes,
        untrained=untrained,
        true_values=true_values,
        step_s=step_s,
    )
    n = len(runs)
    chunk = max(1, min(chunk, _CHUNK_VALUES // (ticks_ms.size * 10)))
    # Engines of one kind of input side by side: their profiles and PIDs are array slices.
    order = order_by_inputs(runs)
    chunks = [np.array(order[first : first + chunk]) for first in range(0, n, chunk)]
    if workers > 1 and len(chunks) > 1:
        arrays = _fill_in_processes(runs, chunks, layout, workers)
    else:
        arrays = layout.allocate(n)
        for members in chunks:
            _fill_chunk([runs[k] for k in members], members, layout, arrays)
    return FrameTraces(
        runs=tuple(runs),
        tick_times_s=ticks_ms / 1000.0,
        times_s={c: ticks_ms[layout.due[c]] / 1000.0 for c in columns},
        values={c: arrays[f"values:{c}"] for c in columns},
        fault_family=arrays["family"],
        fault_size_percent=arrays["size"],
        magnitudes={f: arrays[f"magnitude:{f.value}"] for f in FAMILIES if fault_magnitudes},
        cycles_ms=dict(cycles_ms),
        true_values=arrays.get("truth"),
        true_ambient=arrays.get("truth:ambient"),
        fault_mask=arrays["mask"],
        untrained_magnitudes={
            f: arrays[f"magnitude:{f.value}"]
            for f in UNTRAINED_FAMILIES
            if fault_magnitudes and untrained
        },
    )


@dataclass(frozen=True)
class _TraceLayout:
    """What a chunk of :func:`simulate_frames` needs to fill its engines' rows: the ticks,
    the ticks each frame is due at, which optional arrays are kept, the step."""

    ticks_ms: np.ndarray
    due: dict[str, np.ndarray]
    fault_magnitudes: bool
    true_values: bool
    step_s: float
    untrained: bool = False

    def shapes(self, n: int) -> dict[str, tuple[tuple[int, ...], type]]:
        count = self.ticks_ms.size
        shapes: dict[str, tuple[tuple[int, ...], type]] = {
            f"values:{c}": ((n, int(self.due[c].sum())), np.float64) for c in self.due
        }
        shapes["family"] = ((n, count), np.int8)
        shapes["size"] = ((n, count), np.float64)
        shapes["mask"] = ((n, count), np.int16)
        if self.fault_magnitudes:
            for f in self.families:
                shapes[f"magnitude:{f.value}"] = ((n, count), np.float64)
        if self.true_values:
            shapes["truth"] = ((n, count, 4), np.float64)
            shapes["truth:ambient"] = ((n, count, 2), np.float64)
        return shapes

    @property
    def families(self) -> tuple[FaultFamily | UntrainedFamily, ...]:
        """The families whose magnitudes are kept: Table 1's, and the others when a run has
        one."""
        return ALL_FAMILIES if self.untrained else FAMILIES

    @property
    def ambient(self) -> tuple[str, ...]:
        """The ambient columns kept."""
        return tuple(c for c in Measurement.AMBIENT_COLUMNS if c in self.due)

    def nbytes(self, n: int) -> int:
        return sum(_aligned(_nbytes(shape, dtype)) for shape, dtype in self.shapes(n).values())

    def allocate(self, n: int, buffer: memoryview | None = None) -> dict[str, np.ndarray]:
        """The result arrays by name, fresh or laid out one after another in ``buffer``."""
        if buffer is None:
            return {name: np.empty(shape, dtype) for name, (shape, dtype) in self.shapes(n).items()}
        arrays, offset = {}, 0
        for name, (shape, dtype) in self.shapes(n).items():
            arrays[name] = np.ndarray(shape, dtype, buffer=buffer, offset=offset)
            offset += _aligned(_nbytes(shape, dtype))
        return arrays


def _nbytes(shape: tuple[int, ...], dtype: type) -> int:
    return int(np.prod(shape)) * np.dtype(dtype).itemsize


def _aligned(nbytes: int) -> int:
    return -(-nbytes // 64) * 64


def _fill_chunk(
    runs: Sequence[EngineRun],
    members: np.ndarray,
    layout: _TraceLayout,
    out: dict[str, np.ndarray],
) -> None:
    """Simulate one chunk of engines and write their rows (``members``) of ``out``."""
    sim = BatchSimulation(runs, step_s=layout.step_s)
    count = layout.ticks_ms.size
    # tick-major while running (each tick writes contiguous members), engine-major after
    measured = np.empty((count, sim.size, 4))
    ambient = np.empty((count, sim.size, 2)) if layout.ambient else None
    codes = np.empty((count, sim.size), dtype=np.int8)
    sizes = np.empty((count, sim.size))
    masks = np.empty((count, sim.size), dtype=np.int16)
    by_family = {f: np.empty((count, sim.size)) for f in layout.families if layout.fault_magnitudes}
    physics = np.empty((count, sim.size, 4)) if layout.true_values else None
    physics_ambient = np.empty((count, sim.size, 2)) if layout.true_values else None
    previous: list[np.ndarray] = []
    for i, t_ms in enumerate(layout.ticks_ms):
        sim.advance_to(t_ms / 1000.0)
        sim.measure(measured[i], noise=False)
        if ambient is not None:
            sim.measure_ambient(ambient[i], noise=False)
        now = sim.all_fault_rows()
        if i and all(a is b for a, b in zip(now, previous, strict=True)):
            # piecewise constant between onsets (ramps recompute): as the last tick
            codes[i], sizes[i], masks[i] = codes[i - 1], sizes[i - 1], masks[i - 1]
            for f in by_family:
                by_family[f][i] = by_family[f][i - 1]
        else:
            codes[i], sizes[i] = sim.fault_truth()
            masks[i] = sim.fault_mask()
            for f, m in zip(ALL_FAMILIES, now, strict=True):
                if f in by_family:
                    by_family[f][i] = m
        previous = now
        if physics is not None and physics_ambient is not None:
            physics[i] = sim.true_values()
            physics_ambient[i] = sim.true_ambient()
    # Each engine's noise in one draw afterwards: the stream and the arithmetic (values +
    # draw * std) of measuring with noise, without the tick-by-tick draws and their thread.
    for j, noise in sim.noise_of(count):
        measured[:, j, :] += noise
    for j, c in enumerate(Measurement.COLUMNS):
        out[f"values:{c}"][members] = measured[layout.due[c], :, j].T
    if ambient is not None:
        for j, noise in sim.ambient_noise_of(count):
            ambient[:, j, :] += noise
        for j, c in enumerate(Measurement.AMBIENT_COLUMNS):
            if c in layout.due:
                out[f"values:{c}"][members] = ambient[layout.due[c], :, j].T
    out["family"][members] = codes.T
    out["size"][members] = sizes.T
    out["mask"][members] = masks.T
    for f in by_family:
        out[f"magnitude:{f.value}"][members] = by_family[f].T
    if physics is not None and physics_ambient is not None:
        out["truth"][members] = physics.transpose(1, 0, 2)
        out["truth:ambient"][members] = physics_ambient.transpose(1, 0, 2)


def _fill_in_processes(
    runs: Sequence[EngineRun], chunks: list[np.ndarray], layout: _TraceLayout, workers: int
) -> dict[str, np.ndarray]:
    """:func:`_fill_chunk` for every chunk in worker processes, into one shared block."""
    n = len(runs)
    block = shared_memory.SharedMemory(create=True, size=max(layout.nbytes(n), 1))
    try:
        pool = processes.kept_pool(workers)
        pending = [
            pool.submit(
                _fill_shared_chunk, block.name, n, layout, [runs[k] for k in members], members
            )
            for members in chunks
        ]
        try:
            for future in pending:
                future.result()
        except BrokenProcessPool:
            processes.discard_kept_pool(workers)  # a worker died: the next call starts new ones
            raise
        shared = layout.allocate(n, block.buf)
        arrays = {name: array.copy() for name, array in shared.items()}
        del shared
        return arrays
    finally:
        block.close()
        block.unlink()


def _fill_shared_chunk(
    name: str, n: int, layout: _TraceLayout, runs: list[EngineRun], members: np.ndarray
) -> None:
    block = shared_memory.SharedMemory(name=name)
    try:
        out = layout.allocate(n, block.buf)
        _fill_chunk(runs, members, layout, out)
        del out
    finally:
        block.close()
