"""Other traffic on the bus for bench.service_bench: ``python -m bench.bus_load -i remote -c URL
--fps 4000`` sends eight-byte frames on IDs 0x300-0x30F (no ID the engine, the service or an
OBD tester uses) at that mean rate, in bursts every 5 ms, until SIGTERM; it prints how many
it sent and at what rate when it stops."""

from __future__ import annotations

import argparse
import signal
import time
import types

import can
import can.cli

BURST_S = 0.005


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    can.cli.add_bus_arguments(parser)
    parser.add_argument("--fps", type=float, default=4000.0, help="frames per second")
    args = parser.parse_args(argv)
    bus = can.cli.create_bus_from_namespace(args)
    running = [True]

    def on_signal(_signum: int, _frame: types.FrameType | None) -> None:
        running[0] = False

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    frames = [
        can.Message(arbitration_id=0x300 + i, data=bytes([i] * 8), is_extended_id=False)
        for i in range(16)
    ]
    sent = 0
    start = time.perf_counter()
    print(f"bus load: {args.fps:.0f} frames/s", flush=True)
    try:
        while running[0]:
            due = int(args.fps * (time.perf_counter() - start + BURST_S)) - sent
            for _ in range(max(due, 0)):
                bus.send(frames[sent % 16])
                sent += 1
            time.sleep(BURST_S)
    finally:
        elapsed = time.perf_counter() - start
        print(f"bus load: sent {sent} frames in {elapsed:.1f} s ({sent / elapsed:.0f}/s)")
        bus.shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
