"""Benchmark of ``fdi-service replay``: how fast a recorded drive is diagnosed.

``python -m bench.replay_bench`` records one simulated drive (``--duration`` engine seconds,
2 % noise, an intake leak from a third of the way in) with python-can's ``can.Logger`` in
each format python-can writes without extra packages, then replays each file through
:func:`service.replay.run.replay_log` (the live service's pipeline, no plot) and times it. Reading
the file alone (python-can's reader, nothing else) is timed too, so that the pipeline's share
shows. It prints the figures and writes them to ``docs/replay-bench.md``.

Its fleet section (``--fleet-logs N``, 0: none) writes N drives of a production batch with
the batch simulator (:func:`write_fleet_logs`) and replays them as ``fdi-service replay``
does a fleet (:mod:`service.replay.fleet`), in this process and on two local worker
processes, in the same run (the speed-up, with the machine's load before and after), and
replays one long drive (``--long-duration``) in a child process for its peak RSS beside a
short one's: a log is streamed, not loaded whole.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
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
    decode_s: float
    """python-can reads the file and cantools decodes every frame of a known ID."""
    per_frame_s: float
    replay_s: float
    """The fast path (the default)."""
    same_report: bool
    confirmed: tuple[str, ...]

    @property
    def frames_per_s(self) -> float:
        return self.frames / self.replay_s

    @property
    def over_decode(self) -> float:
        """The fast replay's time over read + decode (the target: within 2x)."""
        return self.replay_s / self.decode_s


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


def read_and_decode_s(path: Path) -> float:
    """Seconds to read the file and decode every frame of an engine.dbc ID with cantools."""
    from dbc import load_engine_database

    database = load_engine_database()
    known = {m.frame_id for m in database.messages}
    start = time.perf_counter()
    for msg in can.LogReader(path):
        if msg.arbitration_id in known:
            database.decode_message(msg.arbitration_id, bytes(msg.data), decode_choices=False)
    return time.perf_counter() - start


def _timed_report(path: Path, fast: bool) -> tuple[float, str, tuple[str, ...]]:
    settings = load_settings(state_dir=Path("."))
    start = time.perf_counter()
    report = replay_log(path, settings, fast=fast)
    seconds = time.perf_counter() - start
    text = json.dumps(report.to_dict(), indent=1, allow_nan=False)
    return seconds, text, tuple(report.dtcs.get("confirmed", []))


def measure(path: Path) -> Result:
    """Read, read + decode, the per-frame and the fast replay of one file, in this order."""
    start = time.perf_counter()
    frames = sum(1 for _ in can.LogReader(path))
    read_s = time.perf_counter() - start
    decode_s = read_and_decode_s(path)
    per_frame_s, reference, _ = _timed_report(path, fast=False)
    replay_s, report, confirmed = _timed_report(path, fast=True)
    return Result(
        path.suffix,
        path.stat().st_size,
        frames,
        read_s,
        decode_s,
        per_frame_s,
        replay_s,
        report == reference,
        confirmed,
    )


@dataclass(frozen=True)
class FrontEndCost:
    """The residual front end per sample, and its static part over many samples at once."""

    samples: int
    plain_ms: float
    """One sample, the nominal engine's ambient (no p_a, T_a given)."""
    ambient_ms: float
    """One sample with p_a and T_a given (as the service's ambient monitor gives them)."""
    static_row_ms: float
    static_batch_ms: float
    """``static_residuals`` of all samples in one call, per sample."""
    batch_max_difference: float
    """Between the two: 0 would be the same bits."""


def front_end_cost(samples: int = 200, seed: int = 1) -> FrontEndCost:
    """:class:`FrontEndCost` on random samples of the engine's range."""
    import numpy as np

    from service.features.residuals import ResidualFrontEnd

    rng = np.random.default_rng(seed)
    x = np.column_stack(
        [
            rng.uniform(5.0, 60.0, samples),
            rng.uniform(0.3, 0.95, samples),
            rng.uniform(290.0, 330.0, samples),
            rng.uniform(0.8, 5.0, samples),
        ]
    )
    p_a, t_a = rng.uniform(0.9, 1.05, samples), rng.uniform(260.0, 310.0, samples)

    def per_sample_ms(step: object) -> float:
        start = time.perf_counter()
        for i in range(samples):
            step(i)  # type: ignore[operator]
        return (time.perf_counter() - start) / samples * 1e3

    front_end = ResidualFrontEnd()
    plain = per_sample_ms(lambda i: front_end(x[i]))
    front_end.reset()
    ambient = per_sample_ms(lambda i: front_end(x[i], p_a[i], t_a[i]))
    rows = []
    row_ms = per_sample_ms(lambda i: rows.append(front_end.static_residuals(x[i], p_a[i], t_a[i])))
    start = time.perf_counter()
    batch = front_end.static_residuals(x, p_a, t_a)
    batch_ms = (time.perf_counter() - start) / samples * 1e3
    difference = float(np.max(np.abs(batch - np.array(rows))))
    return FrontEndCost(samples, plain, ambient, row_ms, batch_ms, difference)


def write_front_end(cost: FrontEndCost) -> str:
    c = cost
    return "\n".join(
        [
            "## The residual front end per sample",
            "",
            f"{c.samples} random samples (2-60 deg, 0.3-0.95 bar, 290-330 K, 0.8-5 krpm; p_a "
            "0.90-1.05 bar, T_a 260-310 K), `ResidualFrontEnd` one sample at a time, in the "
            "same run:",
            "",
            "| front end, per sample | ms |",
            "| --- | --- |",
            f"| nominal ambient (no p_a, T_a) | {c.plain_ms:.2f} |",
            f"| with p_a and T_a (as the service gives them) | {c.ambient_ms:.2f} |",
            f"| `static_residuals` alone, sample by sample | {c.static_row_ms:.2f} |",
            f"| `static_residuals` of all {c.samples} at once, per sample | "
            f"{c.static_batch_ms:.2f} |",
            "",
            f"All at once against sample by sample: largest difference {c.batch_max_difference:.1e}"
            f" ({'the same bits' if c.batch_max_difference == 0 else 'not the same bits'}). "
            "A 0.5 s sample costs the front end this whatever path brought its frames "
            "(docs/fleet.md, 'What was not vectorised').",
            "",
        ]
    )


def write(results: list[Result], duration_s: float) -> str:
    lines = [
        "# Replay benchmark",
        "",
        "Written by `python -m bench.replay_bench` (do not edit by hand). One simulated drive "
        f"of {duration_s:g} s engine time (150 sensor frames per second, 2 % noise, an intake "
        "leak of 10 % from a third of the way in), recorded in each format by python-can's "
        "`can.Logger`, then diagnosed by `service.replay.run.replay_log` (the live service's "
        "pipeline; no plot), frame by frame and by the fast path, in the same run. 'read' is "
        "python-can's reader alone over the same file.",
        "",
        f"Machine: {platform.machine()}, {os.cpu_count()} cores (shared with other work while "
        f"measured), Python {platform.python_version()}, python-can {can.__version__}.",
        "",
        "| format | file size | frames | read s | read + decode s | per-frame replay s | "
        "fast replay s | fast / (read + decode) | frames/s | x real time | same report | "
        "confirmed |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in results:
        lines.append(
            f"| {r.suffix} | {r.size_bytes / 1e6:.2f} MB | {r.frames:,} | {r.read_s:.2f} | "
            f"{r.decode_s:.2f} | {r.per_frame_s:.2f} | {r.replay_s:.2f} | "
            f"{r.over_decode:.1f}x | {r.frames_per_s:,.0f} | {duration_s / r.replay_s:.0f} | "
            f"{'yes' if r.same_report else 'NO'} | {', '.join(r.confirmed) or 'none'} |"
        )
    lines += [
        "",
        "'read + decode': python-can's reader and cantools' `decode_message` of every frame of "
        "an engine.dbc ID, nothing else. 'per-frame replay': `replay_log(fast=False)`, each "
        "frame through the live service's listener and sampler; 'fast replay': the default "
        "(service/replay/fast.py: the frames checked, decoded and sampled a batch at a time, "
        "then the service's recorder per sample); 'same report': the two reports' JSON are "
        "the same bytes. The target is the fast replay within 2x of read + decode; the time "
        "beyond it is the residual front end, the classifier's step with on-line adaptation "
        "and the DTC memory on every 0.5 s sample, and the start (model, nominal engine).",
        "",
    ]
    return "\n".join(lines)


@dataclass(frozen=True)
class FleetResult:
    logs: int
    duration_s: float
    frames: int
    one_worker_s: float
    two_workers_s: float
    load_before: tuple[float, float, float]
    load_after: tuple[float, float, float]
    failed: int
    same_summary: bool
    machine_speedup: float
    """What two workers gave over one, at the same time, on a pure Python loop (no I/O, no
    memory): what the machine's load left for a second worker."""

    @property
    def speedup(self) -> float:
        return self.one_worker_s / self.two_workers_s


def _fleet_run(logs: list[Path], out: Path, workers: int) -> tuple[float, bytes, int]:
    """Seconds for the fleet on ``workers`` (the workers' start included), the summary's
    CSV bytes, logs not replayed."""
    from infra.workers import open_sweep
    from service.replay.fleet import PRELOAD, plan, quiet_worker, run_fleet
    from service.replay.summary import FILES, summarise, write_summary

    settings = load_settings(state_dir=Path("."))
    tasks = plan(logs, settings, report_dir=out / "reports", force=True)
    start = time.perf_counter()
    with open_sweep(workers, setup=quiet_worker, preload=PRELOAD) as sweep:
        outcomes = list(run_fleet(tasks, sweep.map))
    elapsed = time.perf_counter() - start
    write_summary(summarise(outcomes), out / "summary")
    data = (out / "summary" / FILES["logs_csv"]).read_bytes()
    return elapsed, data, sum(1 for o in outcomes if o.report is None)


def _burn(_: int) -> int:
    total = 0
    for k in range(2_000_000):
        total += k
    return total


def machine_speedup(tasks: int = 16) -> float:
    """Two local workers over one on :func:`_burn` (the workers' start left out)."""
    from infra.workers import open_sweep

    seconds = []
    for workers in (1, 2):
        with open_sweep(workers) as sweep:
            list(sweep.map(_burn, range(workers)))  # started
            start = time.perf_counter()
            list(sweep.map(_burn, range(tasks)))
            seconds.append(time.perf_counter() - start)
    return seconds[0] / seconds[1]


def measure_fleet(folder: Path, count: int, duration_s: float) -> FleetResult:
    logs = write_fleet_logs(folder / "logs", count, duration_s, seed=1)
    frames = sum(1 for _ in can.LogReader(logs[0])) * count
    load_before = os.getloadavg()
    # 1, 2, 2, 1 workers: a load that rises or falls steadily while measured weighs on both
    seconds = {1: 0.0, 2: 0.0}
    summaries = set()
    failed = 0
    for k, workers in enumerate((1, 2, 2, 1)):
        elapsed, summary, failed = _fleet_run(logs, folder / f"run-{k}", workers)
        seconds[workers] += elapsed / 2
        summaries.add(summary)
    one_s, two_s = seconds[1], seconds[2]
    load_after = os.getloadavg()
    return FleetResult(
        count,
        duration_s,
        frames,
        one_s,
        two_s,
        load_before,
        load_after,
        failed,
        len(summaries) == 1,
        machine_speedup(),
    )


_RSS_CHILD = """
import resource, sys
from pathlib import Path
from service.replay.run import replay_log
from service.settings import load_settings
report = replay_log(Path(sys.argv[1]), load_settings(state_dir=Path(".")))
try:  # this process's own peak (ru_maxrss keeps the forking parent's across exec)
    status = Path("/proc/self/status").read_text().split("VmHWM:")[1]
    peak_kb = int(status.split()[0])
except (OSError, IndexError, ValueError):
    peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(peak_kb, report.counters["frames"])
"""


def repeat_log(source: Path, target: Path, copies: int) -> Path:
    """``copies`` times the frames of ``source`` one after the other, each copy's stamps
    shifted past the previous one's (a long drive without simulating it: the batch simulator
    takes about 0.15 s per engine second here), as .blf."""
    frames = list(can.LogReader(source))
    span_s = frames[-1].timestamp - frames[0].timestamp + 0.01
    writer = can.BLFWriter(target)
    try:
        for copy in range(copies):
            shift = copy * span_s
            for msg in frames:
                writer.on_message_received(
                    can.Message(
                        timestamp=msg.timestamp + shift,
                        arbitration_id=msg.arbitration_id,
                        is_extended_id=msg.is_extended_id,
                        data=msg.data,
                    )
                )
    finally:
        writer.stop()
    return target


def peak_rss(path: Path) -> tuple[int, int]:
    """Peak RSS (kB) of a fresh process replaying ``path``, and the frames it used."""
    out = subprocess.run(
        [sys.executable, "-c", _RSS_CHILD, str(path)],
        check=True,
        capture_output=True,
        text=True,
        cwd=Path(__file__).resolve().parents[1],
    ).stdout.split()
    return int(out[0]), int(out[1])


def write_fleet(result: FleetResult, rss: list[tuple[float, int, int, int]]) -> str:
    r = result
    lines = [
        "## Fleet",
        "",
        f"{r.logs} drives of {r.duration_s:g} s of a production batch (engines within the "
        "tolerances; sound, an intake leak of 10 or 20 %, a manifold pressure sensor 20 % over "
        "or 15 % under, from a third of the way in; 2 % noise), simulated by the batch "
        "simulator and written as .blf (`write_fleet_logs`), then replayed (the fast path) "
        "as `fdi-service replay DIR` replays a fleet (a report per log, the summary; the "
        "workers' start included), in this process and on two local worker processes, in "
        "the order 1, 2, 2, 1 workers in the same run (the seconds: the mean of the two "
        "runs of each).",
        "",
        "| logs | frames | 1 worker s | 2 workers s | speed-up | a CPU loop's speed-up | "
        "summary the same | load (1, 5, 15 min) before | after |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
        f"| {r.logs} | {r.frames:,} | {r.one_worker_s:.1f} | {r.two_workers_s:.1f} | "
        f"{r.speedup:.2f}x | {r.machine_speedup:.2f}x | {'yes' if r.same_summary else 'NO'} | "
        f"{', '.join(f'{x:.2f}' for x in r.load_before)} | "
        f"{', '.join(f'{x:.2f}' for x in r.load_after)} |",
        "",
        f"On {os.cpu_count()} cores shared with other work: a load above the cores while "
        "measured takes from the second worker's share; 'a CPU loop's speed-up' is what two "
        "workers gave over one on a pure Python loop right after, i.e. what the machine's "
        "load left for the second worker.",
        "",
        "Peak RSS of a fresh process replaying one drive by the fast path (python, the "
        "pipeline, the model; the frames streamed from the file in batches, the report's "
        "samples kept); the long drive is copies of the short one, one after the other "
        "(`repeat_log`):",
        "",
        "| drive | frames | file size | peak RSS |",
        "| --- | --- | --- | --- |",
    ]
    for duration_s, frames, size, rss_kb in rss:
        lines.append(
            f"| {duration_s / 60:g} min | {frames:,} | {size / 1e6:.1f} MB | "
            f"{rss_kb / 1024:.0f} MB |"
        )
    lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=600.0, help="engine seconds (600)")
    parser.add_argument(
        "--fleet-logs", type=int, default=100, help="drives of the fleet section (100; 0: none)"
    )
    parser.add_argument(
        "--fleet-duration", type=float, default=60.0, help="engine seconds of each (60)"
    )
    parser.add_argument(
        "--long-duration",
        type=float,
        default=36000.0,
        help="engine seconds of the long drive whose peak RSS is measured (36000: 10 h), made "
        "of copies of a --long-base drive",
    )
    parser.add_argument(
        "--long-base",
        type=float,
        default=600.0,
        help="engine seconds of the simulated drive the long one repeats (600)",
    )
    parser.add_argument("--no-write", action="store_true", help="print only")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as folder:
        paths = record(Path(folder), args.duration)
        results = [measure(paths[suffix]) for suffix in FORMATS]
    text = write(results, args.duration) + "\n" + write_front_end(front_end_cost())
    if args.fleet_logs > 0:
        with tempfile.TemporaryDirectory() as folder:
            fleet = measure_fleet(Path(folder), args.fleet_logs, args.fleet_duration)
            rss = []
            (short,) = write_fleet_logs(Path(folder) / "short", 1, args.long_base)
            copies = max(1, round(args.long_duration / args.long_base))
            long = repeat_log(short, Path(folder) / "long.blf", copies)
            for duration_s, log in ((args.long_base, short), (args.long_base * copies, long)):
                rss_kb, frames = peak_rss(log)
                rss.append((duration_s, frames, log.stat().st_size, rss_kb))
        text += "\n" + write_fleet(fleet, rss)
    print(text)
    if not args.no_write:
        OUT.write_text(text)
        print(f"written to {OUT}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
