"""``engine-sim run``: integrate the engine model and broadcast its sensor frames on a CAN bus.

The bus is configured the python-can way (``--interface/--channel/--bitrate``, the
``CAN_INTERFACE`` / ``CAN_CHANNEL`` / ``CAN_BITRATE`` variables, or a python-can config file);
the operating mode and the faults come from options or a ``--scenario`` file.
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
from types import FrameType
from typing import Any

import can
import can.cli

from simulator.broadcast import SensorBroadcaster
from simulator.faults import Fault, parse_fault

log = logging.getLogger(__name__)

DEFAULT_NOISE_FRACTION = 0.02
"""Sec. 5.1: zero-mean normal noise of about 2 % of each signal's mean amplitude."""


def _fault(text: str) -> Fault:
    try:
        return parse_fault(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _number(text: str, what: str, *, allow_zero: bool = False) -> float:
    try:
        value = float(text.strip().lower().removesuffix("s"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of {what}") from None
    if math.isnan(value) or value < 0 or (value == 0 and not allow_zero):
        raise argparse.ArgumentTypeError(
            f"{text!r}: {what} must be {'>=' if allow_zero else '>'} 0"
        )
    return value


def _speed(text: str) -> float:
    if text.strip().lower() in ("max", "inf"):
        return math.inf
    return _number(text, "times real time")


def _duration(text: str) -> float:
    value = _number(text, "simulated seconds")
    if math.isinf(value):
        raise argparse.ArgumentTypeError(f"{text!r}: leave --duration out to run until stopped")
    return value


def _noise(text: str) -> float:
    value = _number(text, "fraction of each signal's mean", allow_zero=True)
    if value >= 1:
        raise argparse.ArgumentTypeError(f"{text!r}: the noise is a fraction below 1, e.g. 0.02")
    return value


def add_parser(sub: Any) -> argparse.ArgumentParser:
    parser: argparse.ArgumentParser = sub.add_parser(
        "run",
        help="broadcast the sensor frames of dbc/engine.dbc on a CAN bus",
        description=(
            "Integrate the mean value engine model and send its sensor frames at the DBC's "
            "cycle times on a python-can bus, in real time or --speed N times faster. "
            "SIGINT/SIGTERM stop it cleanly."
        ),
        epilog=(
            "examples: engine-sim run -i socketcan -c vcan0 --fault leak:0.10@20s; "
            "engine-sim run -i remote -c ws://127.0.0.1:54701/ --speed 10 --duration 60"
        ),
    )
    can.cli.add_bus_arguments(parser)
    scenario = parser.add_argument_group("operating mode and faults")
    scenario.add_argument(
        "--fault",
        action="append",
        type=_fault,
        default=[],
        metavar="FAMILY:SIZE@TIME|PRESET@TIME",
        help=(
            "inject a fault at a simulated time, e.g. leak:0.10@20s, egr:0.5@20s, "
            "pressure-sensor:1.2@20s, or a Table 1 preset such as temp-over-10@5s "
            "(repeatable)"
        ),
    )
    scenario.add_argument(
        "--noise",
        nargs="?",
        type=_noise,
        const=DEFAULT_NOISE_FRACTION,
        default=0.0,
        metavar="FRACTION",
        help=(
            "measurement noise as a fraction of each signal's mean amplitude "
            f"(Sec. 5.1; {DEFAULT_NOISE_FRACTION} when given without a value; default none)"
        ),
    )
    scenario.add_argument("--seed", type=int, help="seed of the measurement noise")
    timing = parser.add_argument_group("timing")
    timing.add_argument(
        "--speed",
        type=_speed,
        default=1.0,
        metavar="N",
        help="run N times faster than real time (default 1; 'max' = unpaced)",
    )
    timing.add_argument(
        "--duration",
        type=_duration,
        metavar="S",
        help="stop after S simulated seconds (default: run until SIGINT/SIGTERM)",
    )
    parser.set_defaults(func=run, run_parser=parser)
    return parser


def _open_bus(args: argparse.Namespace, parser: argparse.ArgumentParser) -> can.BusABC:
    try:
        return can.cli.create_bus_from_namespace(args)
    except argparse.ArgumentError as exc:
        cause = exc.__cause__ or exc
        parser.error(f"bus options (--interface/--channel/--bitrate): cannot open the bus: {cause}")


def run(args: argparse.Namespace) -> int:
    parser: argparse.ArgumentParser = args.run_parser
    if args.verbose == 0:
        # What is injected and when is this command's output, shown without -v.
        for name in ("simulator.broadcast", __name__):
            logging.getLogger(name).setLevel(logging.INFO)
    from simulator.simulation import EngineSimulation

    simulation = EngineSimulation(noise_fraction=args.noise, seed=args.seed)
    bus = _open_bus(args, parser)
    broadcaster = SensorBroadcaster(bus, simulation, speed=args.speed)
    broadcaster.inject_faults(args.fault)

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        log.info("%s: stopping", signal.Signals(signum).name)
        broadcaster.stop(timeout_s=0)

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        broadcaster.run(args.duration)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        bus.shutdown()
    return 0
