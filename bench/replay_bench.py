"""Benchmark of ``fdi-service replay``: how fast a recorded drive is diagnosed.

``python -m bench.replay_bench`` records one simulated drive (``--duration`` engine seconds,
2 % noise, an intake leak from a third of the way in) with python-can's ``can.Logger`` in
each format python-can writes without extra packages, then replays each file through
:func:`service.replay.run.replay_log` (the live service's pipeline, no plot) and times it. Reading
the file alone (python-can's reader, nothing else) is timed too, so that the pipeline's share
shows. It prints the figures and writes them to ``docs/replay-bench.md``.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import can

from service.replay.run import replay_log
from service.settings import load_settings
from simulator.broadcast import SensorBroadcaster
from simulator.faults import parse_fault
from simulator.simulation import EngineSimulation

OUT = Path(__file__).resolve().parents[1] / "docs" / "replay-bench.md"
FORMATS = (".log", ".asc", ".blf", ".trc", ".csv")


@dataclass(frozen=True)
class Result:
    suffix: str
    size_bytes: int
    frames: int
    read_s: float
    replay_s: float
    confirmed: tuple[str, ...]

    @property
    def frames_per_s(self) -> float:
        return self.frames / self.replay_s


def record(folder: Path, duration_s: float) -> dict[str, Path]:
    """One drive, written in every format at once; returns the files."""
    paths = {suffix: folder / f"drive{suffix}" for suffix in FORMATS}
    recorders = [can.Logger(path) for path in paths.values()]
    simulation = EngineSimulation(
        faults=[parse_fault(f"leak:0.10@{duration_s / 3:g}")], noise_fraction=0.02, seed=1
    )
    with can.Bus(interface="virtual", channel="replay-bench") as bus:
        SensorBroadcaster(bus, simulation, speed=math.inf, recorders=recorders).run_until(
            duration_s
        )
    for recorder in recorders:
        recorder.stop()
    return paths


FLEET_FAULTS = (
    None,
    "leak:0.10@{onset}",
    "pressure-sensor:1.2@{onset}",
    None,
    "leak:0.20@{onset}",
    "pressure-sensor:0.85@{onset}",
)
"""The faults of a simulated fleet's drives, cycled over the engines (None: a sound one)."""


def write_fleet_logs(
    folder: Path, count: int, duration_s: float, *, seed: int = 0, workers: int = 1
) -> list[Path]:
    """``count`` drives of as many engines of a production batch (their parameters drawn
    within the tolerances), each ``duration_s`` long with 2 % noise and a fault of
    :data:`FLEET_FAULTS` from a third of the way in, integrated together by the batch
    simulator (:func:`simulator.frame_traces.simulate_frames`) and written frame by frame as
    the broadcaster encodes them (the DBC's cycles, alive counters and CRCs) into
    ``folder/vehicle-NNNN.blf`` by python-can's ``BLFWriter``."""
    from dbc import load_engine_database
    from dbc.codec import FrameCodec
    from simulator.batch import EngineRun
    from simulator.broadcast import SIGNAL_SOURCES, FrameSchedule, SensorFrameEncoder
    from simulator.engines import production_batch
    from simulator.frame_traces import simulate_frames

    onset = f"{duration_s / 3:g}"
    runs = [
        EngineRun(
            params=params,
            faults=()
            if FLEET_FAULTS[k % len(FLEET_FAULTS)] is None
            else (parse_fault(str(FLEET_FAULTS[k % len(FLEET_FAULTS)]).format(onset=onset)),),
            noise_fraction=0.02,
            seed=seed * 100_003 + k,
        )
        for k, params in enumerate(production_batch(count, seed))
    ]
    traces = simulate_frames(runs, duration_s, workers=workers)
    codec = FrameCodec(load_engine_database())
    schedule = FrameSchedule.from_database(codec.database)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for k in range(count):
        path = folder / f"vehicle-{k:04d}.blf"
        encoder = SensorFrameEncoder(codec)
        at = {c: 0 for c in traces.values}
        latest = {c: 0.0 for c in traces.values}
        writer = can.BLFWriter(path)
        try:
            for t_s in traces.tick_times_s:
                t_ms = int(round(t_s * 1000.0))
                for column, times in traces.times_s.items():
                    i = at[column]
                    if i < times.size and abs(times[i] - t_s) < 1e-9:
                        latest[column] = float(traces.values[column][k, i])
                        at[column] = i + 1
                signals = {
                    name: latest[source.attribute] * source.scale
                    for name, source in SIGNAL_SOURCES.items()
                    if source.attribute in latest
                }
                for frame in schedule.due_at(t_ms):
                    writer.on_message_received(
                        can.Message(
                            timestamp=float(t_s),
                            arbitration_id=frame.frame_id,
                            is_extended_id=False,
                            data=encoder.encode(frame, signals),
                        )
                    )
        finally:
            writer.stop()
        paths.append(path)
    return paths


def measure(path: Path) -> Result:
    settings = load_settings(state_dir=Path("."))
    start = time.perf_counter()
    frames = sum(1 for _ in can.LogReader(path))
    read_s = time.perf_counter() - start
    start = time.perf_counter()
    report = replay_log(path, settings)
    replay_s = time.perf_counter() - start
    return Result(
        path.suffix,
        path.stat().st_size,
        frames,
        read_s,
        replay_s,
        tuple(report.dtcs.get("confirmed", [])),
    )


def write(results: list[Result], duration_s: float) -> str:
    lines = [
        "# Replay benchmark",
        "",
        "Written by `python -m bench.replay_bench` (do not edit by hand). One simulated drive "
        f"of {duration_s:g} s engine time (150 sensor frames per second, 2 % noise, an intake "
        "leak of 10 % from a third of the way in), recorded in each format by python-can's "
        "`can.Logger`, then diagnosed by `service.replay.run.replay_log` (the live service's "
        "pipeline; no plot). 'read' is python-can's reader alone over the same file.",
        "",
        f"Machine: {platform.machine()}, {os.cpu_count()} cores (shared with other work while "
        f"measured), Python {platform.python_version()}, python-can {can.__version__}.",
        "",
        "| format | file size | frames | read s | replay s | frames/s | x real time | confirmed |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in results:
        lines.append(
            f"| {r.suffix} | {r.size_bytes / 1e6:.2f} MB | {r.frames:,} | {r.read_s:.2f} | "
            f"{r.replay_s:.2f} | {r.frames_per_s:,.0f} | {duration_s / r.replay_s:.0f} | "
            f"{', '.join(r.confirmed) or 'none'} |"
        )
    lines += [
        "",
        "The replay's time beyond 'read' is the pipeline's: checks, decoding, sampling, the "
        "classifier's step with on-line adaptation on every 0.5 s sample, the DTC memory.",
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=600.0, help="engine seconds (600)")
    parser.add_argument("--no-write", action="store_true", help="print only")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as folder:
        paths = record(Path(folder), args.duration)
        results = [measure(paths[suffix]) for suffix in FORMATS]
    text = write(results, args.duration)
    print(text)
    if not args.no_write:
        OUT.write_text(text)
        print(f"written to {OUT}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
