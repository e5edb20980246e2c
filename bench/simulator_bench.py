"""Simulator benchmark (``python -m bench.simulator_bench``): writes docs/simulator-bench.md.

Measures the wall time to build ``sec5`` and each Sec. 6 data set (default noise, seed 0),
and the model's speed as a multiple of real time: open and closed loop integrated in long
strides, and the broadcaster's pattern (advance 10 ms, measure) tick by tick.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path

from dbc.states import state_by_slug
from simulator.datasets import DATASETS, build_dataset
from simulator.modes import parse_mode
from simulator.simulation import DEFAULT_STEP_S, EngineSimulation


def _timed(action: Callable[[], object]) -> tuple[float, float]:
    """(wall, CPU) seconds of ``action``: CPU time is what load from other jobs leaves alone."""
    wall, cpu = time.perf_counter(), time.process_time()
    action()
    return time.perf_counter() - wall, time.process_time() - cpu


def dataset_times(names: list[str]) -> list[tuple[str, int, float, float]]:
    rows = []
    for name in names:
        size = 0

        def build(name: str = name) -> None:
            nonlocal size
            size = len(build_dataset(name, seed=0))

        wall, cpu = _timed(build)
        rows.append((name, size, wall, cpu))
        print(f"{name:<14} {size:>5} rows  {wall:6.2f} s wall  {cpu:6.2f} s CPU")
    return rows


def realtime_factors(sim_seconds: float) -> list[tuple[str, float, float]]:
    cases: list[tuple[str, str, float]] = [
        ("open loop, constant 30 deg, strides of 1 s", "constant:30", 1.0),
        ("closed loop, PID sine reference, strides of 1 s", "pid:sine:2.5:3.5:30", 1.0),
        ("broadcaster pattern: advance 10 ms + measure", "pid:sine:2.5:3.5:30", 0.01),
    ]
    rows = []
    for label, mode_text, stride in cases:
        sim = EngineSimulation(
            mode=parse_mode(mode_text),
            faults=[state_by_slug("leak-10").fault(sim_seconds / 2)],
            noise_fraction=0.02,
            seed=0,
        )
        ticks = round(sim_seconds / stride)

        def run(sim: EngineSimulation = sim, stride: float = stride, ticks: int = ticks) -> None:
            for k in range(1, ticks + 1):
                sim.advance_to(k * stride)
                sim.measure()

        wall, cpu = _timed(run)
        rows.append((label, sim_seconds / wall, sim_seconds / cpu))
        print(f"{label:<50} {sim_seconds / wall:7.1f} x (wall) {sim_seconds / cpu:7.1f} x (CPU)")
    return rows


def write_report(
    path: Path,
    datasets: list[tuple[str, int, float, float]],
    factors: list[tuple[str, float, float]],
    sim_seconds: float,
) -> None:
    lines = [
        "# Simulator benchmark",
        "",
        "Written by `python -m bench.simulator_bench` "
        f"({datetime.now(UTC):%Y-%m-%d %H:%M} UTC; Python {platform.python_version()}, "
        f"{os.cpu_count()} CPUs shared with other jobs, so the figures are indicative).",
        "",
        f"Fixed-step RK4, {DEFAULT_STEP_S * 1000:g} ms step, pure-Python scalar model "
        "(simulator/model.py).",
        "",
        "## Data set generation (default noise 2 %, seed 0, one process)",
        "",
        "| data set | rows | wall time [s] | CPU time [s] |",
        "| --- | ---: | ---: | ---: |",
        *(f"| `{n}` | {rows} | {wall:.2f} | {cpu:.2f} |" for n, rows, wall, cpu in datasets),
        f"| all | {sum(d[1] for d in datasets)} | {sum(d[2] for d in datasets):.2f} "
        f"| {sum(d[3] for d in datasets):.2f} |",
        "",
        f"## Model speed ({sim_seconds:g} s simulated, 10 % leak half-way, noise on)",
        "",
        "| case | x real time (wall) | x real time (CPU) |",
        "| --- | ---: | ---: |",
        *(f"| {label} | {wall:.0f} x | {cpu:.0f} x |" for label, wall, cpu in factors),
        "",
        "The broadcaster needs 1 x (or `--speed N` times that); a 10 ms tick costs "
        f"about {1000 * 0.01 / factors[-1][2]:.2f} ms of CPU.",
        "",
    ]
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text("\n".join(lines), encoding="utf-8")
    os.replace(tmp, path)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, default=Path("docs/simulator-bench.md"))
    parser.add_argument("--sets", nargs="*", default=list(DATASETS), help="data set names")
    parser.add_argument("--sim-seconds", type=float, default=60.0, help="simulated time")
    args = parser.parse_args(argv)
    unknown = [n for n in args.sets if n not in DATASETS]
    if unknown:
        parser.error(f"--sets: unknown data sets {unknown}; known: {', '.join(DATASETS)}")
    datasets = dataset_times(args.sets)
    factors = realtime_factors(args.sim_seconds)
    write_report(args.out, datasets, factors, args.sim_seconds)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
