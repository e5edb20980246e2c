"""Benchmark of the sensor-frame broadcaster on python-can's virtual bus.

``python -m bench.broadcast_bench`` measures, on this machine, with the model advanced at the
schedule's 10 ms tick and a receiver draining the bus in a python-can Notifier thread:

1. unpaced (``--speed max``): simulated seconds per wall second and frames per second, the
   ceiling of any speed-up factor;
2. paced at a ladder of speed factors: the frame rate achieved against the rate the DBC's
   cycle times ask for, and the largest lag of a tick behind its deadline. The largest factor
   sustained is the largest at which every frame arrived on time within one tick's budget.

It prints the figures and writes them to ``docs/broadcast-bench.md``.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from dataclasses import dataclass
from pathlib import Path

import can

from simulator.broadcast import FrameSchedule, SensorBroadcaster
from simulator.simulation import DEFAULT_STEP_S, EngineSimulation

OUT = Path(__file__).resolve().parents[1] / "docs" / "broadcast-bench.md"
CHANNEL = "broadcast-bench"


class _Counter(can.Listener):
    def __init__(self) -> None:
        self.received = 0

    def on_message_received(self, msg: can.Message) -> None:
        self.received += 1


@dataclass(frozen=True)
class Run:
    speed: float
    sim_s: float
    wall_s: float
    frames_sent: int
    frames_received: int
    max_lag_s: float

    @property
    def frame_rate_hz(self) -> float:
        return self.frames_sent / self.wall_s

    @property
    def speed_up(self) -> float:
        return self.sim_s / self.wall_s


def measure(speed: float, sim_s: float, noise_fraction: float, step_s: float) -> Run:
    """One broadcast of ``sim_s`` simulated seconds at ``speed`` on a fresh virtual bus."""
    sender = can.Bus(interface="virtual", channel=CHANNEL, preserve_timestamps=True)
    receiver = can.Bus(interface="virtual", channel=CHANNEL)
    counter = _Counter()
    notifier = can.Notifier(receiver, [counter])
    try:
        simulation = EngineSimulation(noise_fraction=noise_fraction, seed=1, step_s=step_s)
        broadcaster = SensorBroadcaster(sender, simulation, speed=speed)
        start = time.perf_counter()
        broadcaster.run(sim_s)
        wall_s = time.perf_counter() - start
        deadline = time.monotonic() + 5.0
        while counter.received < broadcaster.frames_sent and time.monotonic() < deadline:
            time.sleep(0.01)
        # run() covers [0, sim_s]: the last tick ends the simulated span
        return Run(
            speed,
            broadcaster.t_s,
            wall_s,
            broadcaster.frames_sent,
            counter.received,
            broadcaster.max_lag_s,
        )
    finally:
        notifier.stop()
        receiver.shutdown()
        sender.shutdown()


def _table(runs: list[Run], frames_per_s: float) -> list[str]:
    lines = [
        "| speed factor | simulated s | wall s | frames sent | received | frame rate /s "
        "| asked /s | achieved speed-up | max lag (ms) | on time |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for run in runs:
        asked = "-" if run.speed == float("inf") else f"{frames_per_s * run.speed:,.0f}"
        on_time = "-" if run.speed == float("inf") else ("yes" if _on_time(run) else "no")
        speed = "max" if run.speed == float("inf") else f"{run.speed:g}"
        lines.append(
            f"| {speed} | {run.sim_s:.2f} | {run.wall_s:.3f} | {run.frames_sent:,} "
            f"| {run.frames_received:,} | {run.frame_rate_hz:,.0f} | {asked} "
            f"| {run.speed_up:.1f} | {run.max_lag_s * 1000:.2f} | {on_time} |"
        )
    return lines


def _on_time(run: Run) -> bool:
    # Sustained: nothing lost, and the simulated span took no more than 1 % longer than asked
    # (a factor the machine cannot keep up with falls behind ever more over the run).
    return run.frames_received == run.frames_sent and run.speed_up >= 0.99 * run.speed


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.broadcast_bench")
    parser.add_argument(
        "--wall-s", type=float, default=2.0, help="wall seconds per paced run (default 2)"
    )
    parser.add_argument(
        "--speeds",
        type=float,
        nargs="+",
        default=[1, 5, 10, 15, 20, 25, 30, 40, 50, 75, 100, 200, 500],
        help="speed factors to pace at",
    )
    parser.add_argument("--noise", type=float, default=0.02, help="noise fraction (default 0.02)")
    parser.add_argument(
        "--step-ms",
        type=float,
        default=10.0,
        help="the model's integration step (default 10 ms; engine-sim run uses the model's "
        f"default, {DEFAULT_STEP_S * 1000:g} ms)",
    )
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args(argv)

    from dbc import load_engine_database

    schedule = FrameSchedule.from_database(load_engine_database())
    frames_per_s = sum(1000 / frame.cycle_ms for frame in schedule.frames)

    step_s = args.step_ms / 1000
    default_step = measure(float("inf"), 60.0, args.noise, DEFAULT_STEP_S)
    print(
        f"unpaced, model step {DEFAULT_STEP_S * 1000:g} ms: {default_step.speed_up:.0f}x real "
        f"time, {default_step.frame_rate_hz:,.0f} frames/s"
    )
    unpaced = measure(float("inf"), 60.0, args.noise, step_s)
    print(
        f"unpaced: {unpaced.sim_s:.0f} simulated s in {unpaced.wall_s:.2f} s wall: "
        f"{unpaced.speed_up:.0f}x real time, {unpaced.frame_rate_hz:,.0f} frames/s"
    )
    runs = [unpaced]
    sustained = 0.0
    for speed in args.speeds:
        run = measure(speed, args.wall_s * speed, args.noise, step_s)
        runs.append(run)
        print(
            f"speed {speed:g}: {run.frame_rate_hz:,.0f} frames/s of {frames_per_s * speed:,.0f} "
            f"asked, max lag {run.max_lag_s * 1000:.2f} ms, "
            f"{run.frames_received}/{run.frames_sent} received"
        )
        if not _on_time(run):
            break  # higher factors fall behind too
        sustained = max(sustained, speed)

    lines = [
        "# Broadcaster benchmark",
        "",
        "Written by `python -m bench.broadcast_bench` (do not edit by hand). The engine model",
        f"integrates with a {args.step_ms:g} ms RK4 step, is advanced at the schedule's "
        f"{schedule.tick_ms} ms tick",
        f"and measured once a tick, with noise {args.noise:g}; the sensor frames "
        f"({frames_per_s:g} frames per simulated",
        "second, from the DBC's cycle times) go on python-can's `virtual` bus to a receiver",
        "that drains it in a `can.Notifier` thread.",
        "",
        f"Machine: {platform.machine()}, {os.cpu_count()} cores (shared with other work while",
        f"measured), Python {platform.python_version()}, python-can {can.__version__}.",
        "",
        *_table(runs, frames_per_s),
        "",
        f"- Unpaced ceiling: **{unpaced.speed_up:.0f}x** real time, "
        f"**{unpaced.frame_rate_hz:,.0f}** frames/s. With the model's default "
        f"{DEFAULT_STEP_S * 1000:g} ms step (what `engine-sim run` uses): "
        f"{default_step.speed_up:.0f}x, {default_step.frame_rate_hz:,.0f} frames/s.",
        f"- Largest paced factor sustained (every frame received, the run no more than 1 % "
        f"longer than asked): **{sustained:g}x**; the ladder stops at the first factor "
        "that falls behind.",
        "",
        "'max lag' is the largest delay of a tick behind its wall-clock deadline; a tick that",
        "is late is sent at once, so a slow machine bunches frames but loses none.",
        "",
    ]
    args.out.write_text("\n".join(lines))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
