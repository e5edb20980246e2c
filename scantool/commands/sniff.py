"""``obd-scan sniff``: the bus traffic in plain lines, decoded with dbc/engine.dbc."""

from __future__ import annotations

import argparse
import json
import queue
import sys
import time

import can

from dbc import load_engine_database
from dbc.codec import FrameCodec
from scantool.client import bus_description
from scantool.command import ExitCode, add_bus_options, open_bus
from scantool.traffic import FrameDescriber


def add_parser(subparsers: argparse._SubParsersAction, summary: str) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "sniff",
        help=summary,
        description="Print every frame: DBC frames decoded and checked (checksum, alive "
        "counter), OBD-II frames by ISO-TP type, others as bytes. Ctrl-C stops.",
    )
    add_bus_options(parser)
    parser.add_argument(
        "--duration", type=float, default=0.0, metavar="S", help="stop after S seconds (0: never)"
    )
    parser.add_argument(
        "--count", type=int, default=0, metavar="N", help="stop after N frames (0: never)"
    )
    parser.add_argument(
        "--timeout",
        type=float,
        default=0.0,
        metavar="S",
        help="stop when the bus has been silent for S seconds (0: never)",
    )
    parser.set_defaults(func=run)
    return parser


def _deadline(start: float, seconds: float) -> float:
    return start + seconds if seconds > 0 else float("inf")


def run(args: argparse.Namespace) -> int:
    describer = FrameDescriber(FrameCodec(load_engine_database()))
    inbox: queue.Queue[can.Message] = queue.Queue()
    with open_bus(args) as bus:
        notifier = can.Notifier(bus, [inbox.put], timeout=0.05)
        start = last = time.monotonic()
        first: float | None = None
        try:
            while args.count <= 0 or describer.frames < args.count:
                now = time.monotonic()
                end = min(_deadline(start, args.duration), _deadline(last, args.timeout))
                if now >= end:
                    break
                try:
                    msg = inbox.get(timeout=min(end - now, 0.1))
                except queue.Empty:
                    continue
                last = time.monotonic()
                first = msg.timestamp if first is None else first
                if msg.is_error_frame:
                    print(f"{msg.timestamp - first:.6f}  error frame", flush=True)
                    continue
                described = describer.describe(
                    msg.arbitration_id, bytes(msg.data), msg.timestamp - first
                )
                if args.json:
                    print(json.dumps(described), flush=True)
                else:
                    print(FrameDescriber.line(described), flush=True)
        finally:
            notifier.stop()
    print(f"obd-scan: {describer.frames} frame(s), {describer.bad_frames} bad", file=sys.stderr)
    if not describer.frames:
        print(f"obd-scan: no traffic on {bus_description(bus)}", file=sys.stderr)
        return int(ExitCode.NO_ANSWER)
    return int(ExitCode.OK)
