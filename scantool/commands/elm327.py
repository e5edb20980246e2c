"""``obd-scan elm327``: a virtual ELM327 adapter on a pseudo-terminal and a TCP port."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path
from types import FrameType

import can.cli

from scantool.command import ExitCode, open_bus
from scantool.elm327.bus_sender import BusSender
from scantool.elm327.interpreter import Elm327
from scantool.elm327.serve import DEFAULT_TCP_PORT, PtyPort, TcpPort

__all__ = ["add_parser", "run"]


def _tcp_port(text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a port number: {text!r}") from None
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"must be 0-65535 (0: any free port), got {text}")
    return port


def _voltage(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 0 <= value < 100:
        raise argparse.ArgumentTypeError(f"must be 0-99.9 V, got {text}")
    return value


def add_parser(subparsers: argparse._SubParsersAction, summary: str) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "elm327",
        help=summary,
        description="Serve the ELM327 command set on a pseudo-terminal and a TCP port and "
        "forward each OBD request over ISO-TP to the bus (functional 0x7DF, AT SH 7E0-7E7 "
        "physical); every ECU's answer is printed as the chip prints it. Ctrl-C stops.",
    )
    can.cli.add_bus_arguments(parser)
    parser.add_argument(
        "--host",
        default="127.0.0.1",
        help="TCP address to listen on (default 127.0.0.1; 0.0.0.0 for every interface)",
    )
    parser.add_argument(
        "--port",
        type=_tcp_port,
        default=DEFAULT_TCP_PORT,
        help=f"TCP port (default {DEFAULT_TCP_PORT}, as WiFi adapters; 0: any free port)",
    )
    parser.add_argument("--no-tcp", action="store_true", help="no TCP port")
    parser.add_argument("--no-pty", action="store_true", help="no pseudo-terminal")
    parser.add_argument(
        "--link", type=Path, default=None, metavar="PATH", help="also link the pty to PATH"
    )
    parser.add_argument(
        "--voltage",
        type=_voltage,
        default=12.0,
        metavar="V",
        help="what AT RV reports (there is no OBD pin 16 to measure; default 12.0)",
    )
    parser.add_argument(
        "--duration", type=float, default=0.0, metavar="S", help="stop after S seconds (0: never)"
    )
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    if args.no_tcp and args.no_pty:
        print("obd-scan elm327: --no-tcp and --no-pty leave nothing to serve", file=sys.stderr)
        return int(ExitCode.USAGE)
    stop = threading.Event()
    with open_bus(args) as bus:
        sender = BusSender(bus)

        def new_session() -> Elm327:
            return Elm327(sender, voltage_v=args.voltage)

        ports: list[PtyPort | TcpPort] = []
        try:
            if not args.no_pty:
                try:
                    pty = PtyPort(new_session(), link=args.link).start()
                except OSError as exc:
                    print(f"obd-scan elm327: --link {args.link}: {exc}", file=sys.stderr)
                    return int(ExitCode.ERROR)
                ports.append(pty)
                print(f"ELM327 on {pty.path}" + (f" ({args.link})" if args.link else ""))
            if not args.no_tcp:
                try:
                    tcp = TcpPort(new_session, args.host, args.port).start()
                except OSError as exc:
                    print(
                        f"obd-scan elm327: --host {args.host} --port {args.port}: {exc}",
                        file=sys.stderr,
                    )
                    return int(ExitCode.ERROR)
                ports.append(tcp)
                print(f"ELM327 on {tcp.url}")
            print(f"bus: {sender.bus_name}", flush=True)
            _wait(stop, args.duration)
        finally:
            for port in ports:
                port.stop()
            sender.close()
    return int(ExitCode.OK)


def _wait(stop: threading.Event, duration: float) -> None:
    def on_term(signum: int, frame: FrameType | None) -> None:
        stop.set()

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, on_term)
    stop.wait(duration if duration > 0 else None)
