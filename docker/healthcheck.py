#!/usr/bin/env python3
"""Container health check: has a frame with the given CAN ID been seen on the bus lately?

A process that is alive but no longer on the bus (interface gone, hub lost, send loop stuck)
is not healthy, so the check listens on the same bus the container's process uses, configured
the python-can way (``CAN_INTERFACE``, ``CAN_CHANNEL``, ``CAN_BITRATE`` or a config file).
The service's fault frame (0x3D0) comes at least once a second, the simulator's engine-speed
frame (0x120) every 10 ms. Exit status 0 when the frame arrived in time, 1 otherwise.
"""

from __future__ import annotations

import argparse
import sys
import time

import can


def _can_id(text: str) -> int:
    try:
        value = int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a CAN ID (e.g. 0x3D0)") from None
    if not 0 <= value <= 0x7FF:
        raise argparse.ArgumentTypeError(f"{text!r}: an 11-bit CAN ID is 0x000-0x7FF")
    return value


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="fdi-healthcheck", description=__doc__)
    parser.add_argument("--frame-id", type=_can_id, default=0x3D0, help="CAN ID to wait for")
    parser.add_argument("--timeout", type=float, default=5.0, help="seconds to wait")
    args = parser.parse_args(argv)
    wanted = [{"can_id": args.frame_id, "can_mask": 0x7FF, "extended": False}]
    try:
        bus = can.Bus(can_filters=wanted)
    except (can.CanError, OSError, ValueError) as exc:
        print(f"unhealthy: cannot open the bus: {exc}", file=sys.stderr)
        return 1
    try:
        deadline = time.monotonic() + args.timeout
        while (left := deadline - time.monotonic()) > 0:
            message = bus.recv(timeout=left)
            if message is not None and message.arbitration_id == args.frame_id:
                print(f"healthy: 0x{args.frame_id:03X} seen on {bus.channel_info}")
                return 0
    finally:
        bus.shutdown()
    print(f"unhealthy: no 0x{args.frame_id:03X} within {args.timeout} s", file=sys.stderr)
    return 1


if __name__ == "__main__":
    raise SystemExit(main())
