"""Simulator benchmark (``python -m bench.simulator_bench``): writes docs/simulator-bench.md.

Measures, in one run:

- the batch simulator's aggregate speed (engine-seconds per wall-second) against the batch
  size N = 1, 10, 100, 1,000, 10,000, in the broadcaster's pattern (advance 10 ms, measure
  every engine), and the same through ``simulate_frames`` (which also records the true
  faults) at N = 10,000 in one and in two processes; the single-engine ``EngineSimulation``
  beside them, and where the time of a step goes;
- the wall and CPU time to build ``sec5`` and all the paper's data sets together.

Targets (issue 13): >= 50,000 x real time aggregate at N >= 1,000; sec5 <= 2 s; all data
sets <= 10 s.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from dbc.states import Fault, FaultFamily
from infra.atomic_file import write_text_atomically
from simulator.batch import BatchSimulation, EngineRun, order_by_inputs, simulate_frames
from simulator.datasets import DATASETS, build_dataset, build_datasets
from simulator.modes import parse_mode
from simulator.simulation import DEFAULT_STEP_S, EngineSimulation

SIZES = (1, 10, 100, 1_000, 10_000)
SCALAR_SECONDS = 20.0
MODES = ("pid:sine:2.5:3.5:30", "step:24:36@1", "pid:3.0")


def _timed(action: Callable[[], object]) -> tuple[float, float]:
    """(wall, CPU) seconds of ``action``: CPU time is what load from other jobs leaves alone."""
    wall, cpu = time.perf_counter(), time.process_time()
    action()
    return time.perf_counter() - wall, time.process_time() - cpu


def bench_runs(count: int) -> list[EngineRun]:
    """A mixed batch: three modes (PID sine, throttle step, fixed PID reference), a leak of
    a different size starting at 1 s in every other engine, 2 % noise, one seed each;
    ordered by kind of input as simulate_frames orders a batch."""
    load = "sine:0.8:1.2:20"
    runs = [
        EngineRun(
            mode=parse_mode(MODES[k % 3], load=load if k % 2 else None),
            faults=(Fault(FaultFamily.LEAK, 0.05 + 0.01 * (k % 16), 1.0),) if k % 2 else (),
            noise_fraction=0.02,
            seed=k,
        )
        for k in range(count)
    ]
    return [runs[k] for k in order_by_inputs(runs)]


def _sim_seconds(count: int) -> float:
    """Enough engine time for a second or more of wall time at every N."""
    return max(2.0, min(60.0, 20_000.0 / count))


def batch_speeds(sizes: tuple[int, ...]) -> list[tuple[int, float, float, float, float]]:
    """Per N: (N, simulated s, setup wall s, x real time wall, x real time CPU)."""
    rows = []
    for count in sizes:
        runs = bench_runs(count)
        seconds = _sim_seconds(count)
        started = time.perf_counter()
        sim = BatchSimulation(runs)
        setup = time.perf_counter() - started
        ticks = round(seconds / 0.01)

        def run(sim: BatchSimulation = sim, ticks: int = ticks) -> None:
            for k in range(1, ticks + 1):
                sim.advance_to(k * 0.01)
                sim.measure()

        wall, cpu = _timed(run)
        engine_seconds = count * seconds
        rows.append((count, seconds, setup, engine_seconds / wall, engine_seconds / cpu))
        print(
            f"N={count:>6}: {seconds:5.1f} s simulated, setup {setup:5.2f} s, "
            f"{engine_seconds / wall:9.0f} x real time (wall), {engine_seconds / cpu:9.0f} x (CPU)"
        )
    return rows


def step_profile(count: int, repeats: int = 200) -> list[tuple[str, float]]:
    """CPU microseconds per call of the parts of one step and one measurement at N engines
    (timed in place on a running batch: what the aggregate speed is made of)."""
    sim = BatchSimulation(bench_runs(count))
    sim.advance_to(1.0)
    stage = sim._stage
    y = sim._y.copy()
    out = np.empty_like(y)
    fuel = np.full(count, 1e-3)
    t, k = sim.t_s, sim._k
    parts: list[tuple[str, Callable[[], object]]] = [
        ("one RK4 stage (eq. 1-3 for every engine)", lambda: stage.rates(y, out)),
        ("throttle input (profiles and PID)", lambda: sim._throttle_now(t, DEFAULT_STEP_S)),
        ("throttle coefficient beta1", lambda: stage.set_throttle(sim._throttle)),
        ("load profile", lambda: stage.set_load(sim._loads.at(t))),
        ("delayed fuel m_f(t - dtau)", lambda: sim._delayed_fuel(t, k, y[2], fuel)),
        ("whole step (4 stages and the above)", sim._step),
        ("measurement (factors, noise drawn per engine)", sim.measure),
    ]
    rows = []
    for label, action in parts:
        # measurement: two whole 256-tick noise blocks, drawn (on the noise thread) and used
        # back to back, after the short first blocks
        calls = 512 if action == sim.measure else repeats
        if action == sim.measure:
            for _ in range(512):
                action()
        started = time.process_time()
        for _ in range(calls):
            action()
        rows.append((label, (time.process_time() - started) / calls * 1e6))
        print(f"N={count} {label}: {rows[-1][1]:.0f} us")
    return rows


def frames_speed(
    count: int, seconds: float, workers: int
) -> tuple[int, float, int, float, float | None]:
    """simulate_frames in chunks of count / 2 engines, in this process or on ``workers``
    worker processes (their server started beforehand: :func:`start_workers`)."""
    runs = bench_runs(count)
    chunk = count // 2
    wall, cpu = _timed(lambda: simulate_frames(runs, seconds, chunk=chunk, workers=workers))
    print(
        f"simulate_frames N={count}, {workers} process(es): "
        f"{count * seconds / wall:9.0f} x real time (wall)"
    )
    # The workers' CPU time is not this process's: only the one-process row has it.
    return (
        count,
        seconds,
        workers,
        count * seconds / wall,
        count * seconds / cpu if workers == 1 else None,
    )


def start_workers() -> float:
    """Wall seconds for the first simulate_frames on worker processes: it starts the server
    that forks them (numpy and the simulator imported once), which later calls reuse."""
    wall, _ = _timed(lambda: simulate_frames(bench_runs(4), 0.1, chunk=2, workers=2))
    print(f"worker server started in {wall:.2f} s")
    return wall


def scalar_speed(seconds: float) -> tuple[float, float]:
    sim = EngineSimulation(
        mode=parse_mode(MODES[0]),
        faults=[Fault(FaultFamily.LEAK, 0.1, 1.0)],
        noise_fraction=0.02,
        seed=0,
    )
    ticks = round(seconds / 0.01)

    def run() -> None:
        for k in range(1, ticks + 1):
            sim.advance_to(k * 0.01)
            sim.measure()

    wall, cpu = _timed(run)
    print(f"EngineSimulation (one engine): {seconds / wall:7.0f} x real time (wall)")
    return seconds / wall, seconds / cpu


def dataset_times() -> list[tuple[str, int, float, float]]:
    rows = []
    sizes: list[int] = []

    def sec5() -> None:
        sizes.append(len(build_dataset("sec5", seed=0)))

    wall, cpu = _timed(sec5)
    rows.append(("sec5", sizes[-1], wall, cpu))
    print(f"sec5: {wall:.2f} s wall, {cpu:.2f} s CPU")

    def everything() -> None:
        sizes.append(sum(len(d) for d in build_datasets(list(DATASETS), seed=0)))

    wall, cpu = _timed(everything)
    rows.append((f"all {len(DATASETS)} paper data sets together", sizes[-1], wall, cpu))
    print(f"all data sets: {wall:.2f} s wall, {cpu:.2f} s CPU")
    return rows


def write_report(
    path: Path,
    speeds: list[tuple[int, float, float, float, float]],
    frames: list[tuple[int, float, int, float, float | None]],
    worker_start_s: float,
    scalar: tuple[float, float],
    datasets: list[tuple[str, int, float, float]],
    profile: list[tuple[str, float]],
    profile_n: int,
) -> None:
    step_us = dict(profile)["whole step (4 stages and the above)"]
    measure_us = dict(profile)["measurement (factors, noise drawn per engine)"]
    tick_ns = (2 * step_us + measure_us) / profile_n * 1000.0
    one_core = 0.01e9 / tick_ns
    best = max(wall for *_, wall, _cpu in frames)
    load = os.getloadavg()[0]
    lines = [
        "# Simulator benchmark",
        "",
        "Written by `python -m bench.simulator_bench` "
        f"({datetime.now(UTC):%Y-%m-%d %H:%M} UTC; Python {platform.python_version()}, "
        f"{os.cpu_count()} CPUs shared with other jobs, load average {load:.1f} at the end, "
        "so the figures are indicative).",
        "",
        f"**Best aggregate speed: {best:,.0f} x real time** (`simulate_frames`, "
        f"{max(frames, key=lambda r: r[3])[2]} process(es), below); target 50,000 x at "
        "N >= 1,000.",
        "",
        f"Fixed-step RK4, {DEFAULT_STEP_S * 1000:g} ms step. The batch simulator "
        "(simulator/batch.py) integrates N engines as numpy arrays; each engine has its own "
        "mode, load, fault and noise seed (a third PID sine reference, a third 24 -> 36 deg "
        "throttle steps, a third a fixed 3.0 krpm PID reference; every other engine a leak "
        "of 5-20 % from 1 s and a load sine; 2 % noise). Pattern: advance every engine 10 ms, "
        "measure every engine (one noise draw each), as the broadcaster does.",
        "",
        "## Aggregate speed against the batch size (one process)",
        "",
        "| N | simulated [s] | setup [s] | x real time (wall) | x real time (CPU) |",
        "| ---: | ---: | ---: | ---: | ---: |",
        *(
            f"| {n:,} | {sec:g} | {setup:.2f} | {wall:,.0f} | {cpu:,.0f} |"
            for n, sec, setup, wall, cpu in speeds
        ),
        f"| 1 (`EngineSimulation`, floats) | {SCALAR_SECONDS:g} | - | {scalar[0]:,.0f} "
        f"| {scalar[1]:,.0f} |",
        "",
        "Setup is the starting steady states (Brent searches of simulator/model.py, cached "
        "per distinct engine, start input and fault) and the per-engine constants.",
        "",
        "## `simulate_frames` on one and two cores",
        "",
        "`simulate_frames` is the benchmarks' API: it also keeps every frame and the true "
        "faults per tick, and includes the setup. Two chunks of N / 2 engines, in this "
        "process or in worker processes that write their rows into shared memory:",
        "",
        "| N | simulated [s] | processes | x real time (wall) | x real time (CPU) |",
        "| ---: | ---: | ---: | ---: | ---: |",
        *(
            f"| {n:,} | {sec:g} | {workers} | {wall:,.0f} | "
            f"{'-' if cpu is None else f'{cpu:,.0f}'} |"
            for n, sec, workers, wall, cpu in frames
        ),
        "",
        f"The worker processes fork from a server started once per Python process "
        f"({worker_start_s:.2f} s here, before the timed rows: a sweep pays it once). The "
        "workers' CPU time is not the caller's, so their rows show wall time only.",
        "",
        f"## Where the time goes (N = {profile_n:,}, CPU time per call)",
        "",
        "| part | us per call | ns per engine |",
        "| --- | ---: | ---: |",
        *(f"| {label} | {us:,.0f} | {us / profile_n * 1000:.0f} |" for label, us in profile),
        "",
        f"A 10 ms tick (two 5 ms steps and a measurement with its noise) costs {tick_ns:.0f} "
        f"ns of CPU per engine, i.e. {one_core:,.0f} x real time for one core; 50,000 x "
        "needs 200 ns per engine and tick on one core, or 400 ns on each of two. An RK4 stage "
        "is about forty-five numpy operations on N-long arrays: six exp, log or sqrt at "
        "1.6-2.3 ns per element (numpy's SIMD kernels), the rest at 0.3-0.7 ns per element "
        "plus about 0.5 us of dispatch each, some 30 ns per engine and stage, eight stages a "
        "tick. The rest of a step (inputs, PID, delayed fuel, the RK4 sums) adds about half "
        "as much again. The noise, four normal draws per engine and tick from each engine's "
        "own generator (the stream EngineSimulation uses), is drawn ahead in blocks of up to "
        "256 ticks on a helper thread by `BatchSimulation.measure` (the measurement row "
        "times two blocks drawn and used back to back; CPU times count every thread), and "
        "added after the run, one generator call per engine, by `simulate_frames` (the same "
        "stream and arithmetic, no thread to compete with its worker processes). That is "
        "the floor of this formulation on this machine, whose two cores are shared with "
        "other jobs; the two-process row also pays for sending the runs to the workers and "
        "copying their rows out of shared memory. A compiled loop per engine is not faster "
        "by itself: its scalar exp and log cost more than numpy's SIMD kernels. A kernel "
        "vectorised across engines with a vector math library would be, but it is a C "
        "build and a second implementation of eq. 1-4 beside the scalar model: not taken "
        "on.",
        "",
        "## Data set generation (default noise 2 %, seed 0)",
        "",
        "| build | rows | wall time [s] | CPU time [s] |",
        "| --- | ---: | ---: | ---: |",
        *(f"| {n} | {rows} | {wall:.2f} | {cpu:.2f} |" for n, rows, wall, cpu in datasets),
        "",
        "Targets (issue 13): at least 50,000 x real time aggregate at N >= 1,000; `sec5` in "
        "at most 2 s; every paper data set in at most 10 s together.",
        "",
    ]
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomically(path, "\n".join(lines))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, default=Path("docs/simulator-bench.md"))
    parser.add_argument(
        "--sizes", type=int, nargs="*", default=list(SIZES), help="batch sizes N to time"
    )
    args = parser.parse_args(argv)
    if not args.sizes or min(args.sizes) < 1:
        parser.error("--sizes: give batch sizes >= 1")
    speeds = batch_speeds(tuple(args.sizes))
    worker_start_s = start_workers()
    frames = [frames_speed(10_000, 4.0, workers) for workers in (1, 2)]
    scalar = scalar_speed(SCALAR_SECONDS)
    datasets = dataset_times()
    profile_n = 2_000
    profile = step_profile(profile_n)
    write_report(args.out, speeds, frames, worker_start_s, scalar, datasets, profile, profile_n)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
