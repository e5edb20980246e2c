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
from scantool.command import ExitCode, add_bus_options, open_bus
from scantool.traffic import FrameDescriber


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "sniff",
        help="show the bus traffic decoded with the DBC (sensor and fault frames)",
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
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    describer = FrameDescriber(FrameCodec(load_engine_database()))
    inbox: queue.Queue[can.Message] = queue.Queue()
    with open_bus(args) as bus:
        notifier = can.Notifier(bus, [inbox.put], timeout=0.05)
        start = time.monotonic()
        first: float | None = None
        try:
            while args.count <= 0 or describer.frames < args.count:
                left = None if args.duration <= 0 else start + args.duration - time.monotonic()
                if left is not None and left <= 0:
                    break
                try:
                    msg = inbox.get(timeout=0.1 if left is None else min(left, 0.1))
                except queue.Empty:
                    continue
                if msg.is_error_frame:
                    print(f"{msg.timestamp:.6f}  error frame", flush=True)
                    continue
                first = msg.timestamp if first is None else first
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
    return int(ExitCode.OK if describer.frames else ExitCode.NO_ANSWER)
