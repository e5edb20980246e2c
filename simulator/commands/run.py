"""``engine-sim run``: integrate the engine model and broadcast its sensor frames on a CAN bus.

The bus is configured the python-can way (``--interface/--channel/--bitrate``, the
``CAN_INTERFACE`` / ``CAN_CHANNEL`` / ``CAN_BITRATE`` variables, or a python-can config file);
the operating mode and the faults come from options or a ``--scenario`` file.
"""

from __future__ import annotations

import argparse
import logging
import signal
import threading
from pathlib import Path
from types import FrameType
from typing import Any

import can
import can.cli
import can.util

from infra.reopening_bus import ReopeningBus
from simulator import options
from simulator.broadcast import SensorBroadcaster, describe_fault
from simulator.datasets import DEFAULT_NOISE
from simulator.engines import deviations, load_engine_file
from simulator.faults import check_faults
from simulator.modes import (
    Ambient,
    AnyProfile,
    Scenario,
    load_scenario,
    parse_load,
)
from simulator.obd_ecu import DEFAULT_ANSWER_TIME_S, ECU_PIDS, EngineEcu
from simulator.params import AGED_DEFAULT, DEFAULT_PARAMETERS
from simulator.simulation import EngineSimulation

log = logging.getLogger(__name__)


def add_parser(sub: Any, summary: str) -> argparse.ArgumentParser:
    parser: argparse.ArgumentParser = sub.add_parser(
        "run",
        help=summary,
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
    scenario = parser.add_argument_group(
        "operating mode and faults",
        "Options given here override the --scenario file's; --fault adds to its faults.",
    )
    scenario.add_argument(
        "--scenario",
        metavar="FILE",
        help="a JSON scenario (mode, ambient_pressure, ambient_temperature, faults, "
        "noise_fraction, engine, aged, seed; see simulator/modes.py)",
    )
    scenario.add_argument(
        "--mode",
        type=options.mode,
        metavar="PROFILE|pid:PROFILE",
        help=(
            "open-loop throttle profile in deg (30, step:22:38@5, sine:25:35:20, saw:25:35:20, "
            "random:20:40:6) or a PID speed reference in krpm (pid:3.0, pid:sine:2.5:3.5:30); "
            "default: constant 30 deg"
        ),
    )
    scenario.add_argument(
        "--load",
        type=options.argument_type(parse_load),
        metavar="PROFILE",
        help="load-power factor profile on k_b n^3 (1.0, sine:0.8:1.2:30, saw:0.8:1.2:30)",
    )
    scenario.add_argument(
        "--ambient-pressure",
        type=options.ambient_pressure,
        metavar="PROFILE",
        help="ambient (barometric) pressure profile in bar, within 0.5-1.1: 0.80 (about "
        "2,000 m), ramp:1.013:0.75:0:1200 (a climb of 20 min from t = 0), "
        "roundtrip:1.013:0.75:60:1200:300 (up, 5 min at the top, down); default: the "
        "engine's ambient_pressure_bar (1.013)",
    )
    scenario.add_argument(
        "--ambient-temperature",
        type=options.ambient_temperature,
        metavar="PROFILE",
        help="ambient air temperature profile in K, within 230-330: 268 (-5 degC), "
        "ramp:298:283:0:1200, sine:288:298:3600; default: the engine's "
        "ambient_temperature_k (298)",
    )
    scenario.add_argument(
        "--engine",
        type=options.argument_type(load_engine_file),
        metavar="FILE",
        help="the engine: a JSON (.json) or TOML table of EngineParameters fields, the rest "
        "nominal (e.g. a file of 'engine-sim engines'); replaces the scenario's engine",
    )
    scenario.add_argument(
        "--aged",
        nargs="?",
        type=options.aged,
        const=AGED_DEFAULT,
        metavar="FRACTION",
        help="age the engine: displacement + FRACTION (0.03 = +3 %%; without a value +1 %%, "
        "the ageing of Sec. 6.3)",
    )
    scenario.add_argument(
        "--fault",
        action="append",
        type=options.fault,
        default=[],
        metavar="FAMILY:SIZE@TIME|PRESET@TIME",
        help=(
            "inject a fault at a simulated time, e.g. leak:0.10@20s, egr:0.5@20s, "
            "pressure-sensor:1.2@20s, or a Table 1 preset such as temp-over-10@5s; "
            "outside Table 1 (untrained): egr-open:1.5@30s (EGR flow x1.5, stuck open), "
            "tps:+2.0 (throttle reading +2 deg), tps-gain:1.05, speed-sensor:0.95, "
            "air-filter:0.05 (throttle upstream pressure p_a (1 - 0.05)); "
            "@TIME/RAMP grows it from nothing to SIZE over RAMP s (leak:0.20@60s/600s). "
            "Repeatable: faults of different families compose (docs/engine-model.md); a later "
            "fault of a family replaces an earlier one; two of one family at one onset, or "
            "egr with egr-open, are refused"
        ),
    )
    scenario.add_argument(
        "--noise",
        nargs="?",
        type=options.noise,
        const=DEFAULT_NOISE,
        metavar="FRACTION",
        help=(
            "measurement noise as a fraction of each signal's mean amplitude "
            f"(Sec. 5.1; {DEFAULT_NOISE} when given without a value; default none)"
        ),
    )
    scenario.add_argument("--seed", type=int, help="seed of the measurement noise")
    timing = parser.add_argument_group("timing")
    timing.add_argument(
        "--speed",
        type=options.speed,
        default=1.0,
        metavar="N",
        help="run N times faster than real time (default 1; 'max' = unpaced)",
    )
    timing.add_argument(
        "--duration",
        type=options.duration,
        metavar="S",
        help="stop after S simulated seconds (default: run until SIGINT/SIGTERM)",
    )
    ecu = parser.add_argument_group(
        "the car's engine ECU on OBD-II (simulator/obd_ecu.py)",
        "A real car's engine ECU gives its values only when asked (mode 01 PIDs), as "
        "'fdi-service run --poll' asks them.",
    )
    ecu.add_argument(
        "--obd-ecu",
        action="store_true",
        help="also answer OBD-II mode 01 requests (PIDs 0x00/0x20/0x40, 0x0B, 0x0C, 0x0F, "
        "0x11, 0x33, 0x46, up to 6 per request) on 0x7E0/0x7DF -> 0x7E8 over ISO-TP, from "
        "the engine's state",
    )
    ecu.add_argument(
        "--obd-answer-ms",
        type=options.answer_time_ms,
        default=DEFAULT_ANSWER_TIME_S * 1000.0,
        metavar="MS",
        help="the ECU's answer time (production ECUs: 5-50 ms; default %(default)g)",
    )
    ecu.add_argument(
        "--obd-pids",
        type=options.pid_list,
        metavar="PID,PID",
        help="the live PIDs served, hex (default all: 0B,0C,0F,11,33,46; leave out 33,46 "
        "for a car without ambient sensors)",
    )
    ecu.add_argument(
        "--no-frames",
        action="store_true",
        help="with --obd-ecu: send no broadcast sensor frames (the values only when polled)",
    )
    parser.add_argument(
        "--log",
        type=Path,
        action="append",
        default=[],
        metavar="FILE",
        help="also record the frames sent to FILE, in the format of its suffix (python-can's "
        "can.Logger: .log candump, .asc, .blf, .trc, .csv, .mf4 ...; time stamps = engine "
        "time); may be given more than once",
    )
    parser.set_defaults(func=run, run_parser=parser)
    return parser


def _open_recorders(paths: list[Path], parser: argparse.ArgumentParser) -> list[can.Listener]:
    recorders: list[can.Listener] = []
    for path in paths:
        try:
            recorders.append(can.Logger(path))
        except (ValueError, OSError, ImportError) as exc:
            for recorder in recorders:
                recorder.stop()
            parser.error(f"argument --log {path}: {exc}")
    return recorders


def _open_bus(args: argparse.Namespace, parser: argparse.ArgumentParser) -> ReopeningBus:
    """The bus of the options; lost while running (hub restarted, interface deleted), it is
    opened anew with the same options (infra/reopening_bus.py) and the engine runs on."""
    try:
        can.util.load_config(
            config={k: getattr(args, k) for k in ("interface", "channel") if k in args}
        )
    except can.CanInterfaceNotImplementedError:
        parser.error(
            "no CAN interface: give --interface (e.g. -i virtual, -i socketcan -c vcan0), "
            "set CAN_INTERFACE, or write a python-can config file"
        )
    try:
        return ReopeningBus(
            lambda: can.cli.create_bus_from_namespace(args),
            on_lost=lambda reason: log.warning("bus lost (%s): reopening with back-off", reason),
            on_back=lambda downtime_s, attempts: log.info(
                "bus back after %.1f s (%d attempts to reopen it)", downtime_s, attempts
            ),
        )
    except argparse.ArgumentError as exc:
        cause = exc.__cause__ or exc
        parser.error(f"bus options (--interface/--channel/--bitrate): cannot open the bus: {cause}")
    except (can.CanError, OSError, ValueError) as exc:
        parser.error(f"cannot open the CAN bus: {exc}")


def simulation_from_args(
    args: argparse.Namespace, parser: argparse.ArgumentParser
) -> EngineSimulation:
    """The simulation the options describe: the scenario file, then the options over it.

    The faults go into the simulation from the start, so that one with onset 0 is present in
    the initial steady state (the engine has been running with it) rather than a step at 0.
    """
    scenario = Scenario()
    if args.scenario is not None:
        try:
            scenario = load_scenario(args.scenario)
        except ValueError as exc:
            parser.error(f"argument --scenario: {exc}")
    mode = args.mode or scenario.mode
    if args.load is not None:
        mode = mode.model_copy(update={"load": args.load})
    noise = scenario.noise_fraction if args.noise is None else args.noise
    seed = scenario.seed if args.seed is None else args.seed
    engine = args.engine if args.engine is not None else scenario.engine or DEFAULT_PARAMETERS
    ageing = scenario.aged_fraction if args.aged is None else args.aged
    params = engine.aged(ageing) if ageing else engine
    faults = [*scenario.fault_list(), *args.fault]
    try:
        check_faults(faults)
    except ValueError as error:
        args.run_parser.error(f"--fault: {error}")
    ambient = Ambient(
        pressure=_option_or(args.ambient_pressure, scenario.ambient_pressure),
        temperature=_option_or(args.ambient_temperature, scenario.ambient_temperature),
    )
    simulation = EngineSimulation(
        params, mode=mode, faults=faults, noise_fraction=noise, seed=seed, ambient=ambient
    )
    log.info(
        "mode: %s; load: %s; noise %g; seed %s%s",
        _describe(mode.speed_reference, "speed reference [krpm]")
        if mode.closed_loop
        else _describe(mode.throttle, "throttle [deg]"),
        _describe(mode.load, "factor"),
        noise,
        seed,
        f"; aged engine (V_d {ageing:+.1%})" if ageing else "",
    )
    if ambient.given:
        log.info(
            "ambient: pressure %s; temperature %s",
            _describe(ambient.pressure_profile(params), "bar"),
            _describe(ambient.temperature_profile(params), "K"),
        )
    changed = deviations(params)
    if changed:
        log.info(
            "engine differs from the nominal one: %s",
            ", ".join(f"{name} {dev:+.2%}" for name, dev in changed.items()),
        )
    for fault in faults:
        log.info("scheduled fault %s", describe_fault(fault))
    return simulation


def _option_or(option: AnyProfile | None, scenario: AnyProfile | None) -> AnyProfile | None:
    """The option's profile when given, else the scenario's."""
    return scenario if option is None else option


def _describe(profile: AnyProfile | None, unit: str) -> str:
    if profile is None:
        return "-"
    fields = ", ".join(f"{k}={v}" for k, v in profile.model_dump().items() if k != "kind")
    return f"{profile.kind} {unit} ({fields})"


def run(args: argparse.Namespace) -> int:
    parser: argparse.ArgumentParser = args.run_parser
    # What is injected and when is this command's output: shown without -v (and the loggers
    # put back afterwards, for callers in the same process).
    loggers = [logging.getLogger(name) for name in ("simulator.broadcast", __name__)]
    levels = [logger.level for logger in loggers]
    if args.verbose == 0:
        for logger in loggers:
            logger.setLevel(logging.INFO)
    try:
        return _broadcast(args, parser)
    finally:
        for logger, level in zip(loggers, levels, strict=True):
            logger.setLevel(level)


def _broadcast(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    simulation = simulation_from_args(args, parser)
    recorders = _open_recorders(args.log, parser)
    if args.no_frames and not args.obd_ecu:
        parser.error("argument --no-frames: only with --obd-ecu (else nothing is on the bus)")
    bus = _open_bus(args, parser)
    broadcaster = SensorBroadcaster(
        bus, simulation, speed=args.speed, recorders=recorders, send_frames=not args.no_frames
    )
    ecu = (
        EngineEcu(
            bus,
            lambda: broadcaster.latest,
            answer_time_s=args.obd_answer_ms / 1000.0,
            pids=tuple(ECU_PIDS) if args.obd_pids is None else args.obd_pids,
        )
        if args.obd_ecu
        else None
    )

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        log.info("%s: stopping", signal.Signals(signum).name)
        broadcaster.stop(timeout_s=0)

    # Signal handlers can only be set from the main thread (a caller may run us in another).
    in_main = threading.current_thread() is threading.main_thread()
    signals = (signal.SIGINT, signal.SIGTERM) if in_main else ()
    previous = {sig: signal.signal(sig, on_signal) for sig in signals}
    try:
        if ecu is not None:
            ecu.start()
        broadcaster.run(args.duration)
    finally:
        if ecu is not None:
            ecu.stop()
            log.info(
                "engine ECU: %d requests, %d answered",
                ecu.counters.requests,
                ecu.counters.answers,
            )
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        bus.shutdown()
        if bus.shutdown_problem is not None:
            log.info("bus already gone at shutdown (%s)", bus.shutdown_problem)
        for recorder in recorders:
            recorder.stop()
        for path in args.log:
            log.info("recorded %d frames to %s", broadcaster.frames_sent, path)
    return 0
