"""Benchmark: how soon the service answers OBD-II again once its lost bus is back.

``python -m bench.bus_loss_bench`` runs ``fdi-service run`` as an OS process on a
python-can-remote hub on 127.0.0.1 (the bus of the Docker stack's hub profile), then
``--rounds`` times: stops the hub (the service loses its bus), waits ``--down-s`` seconds,
starts a new hub on the same port, and from the moment that hub accepts connections ("bus
back") sends mode 01 PID 00 to 0x7E0 every 50 ms through the scan tool's
:class:`scantool.client.ObdClient` until the service answers ("first OBD answer"). It prints
each round's time and the worst, against the issue's target of 2 s, and writes them to
``docs/bus-loss-bench.md``. The same measure on real SocketCAN (``ip link delete vcan0``, then
a new vcan0) is taken in the VM by tests/e2e/test_e2e_socketcan.py
(docs/hardware.md).
"""

from __future__ import annotations

import argparse
import os
import platform
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import can

from scantool.client import ObdClient

OUT = Path(__file__).resolve().parents[1] / "docs" / "bus-loss-bench.md"
TARGET_S = 2.0
REQUEST = bytes([0x01, 0x00])  # mode 01 PID 00: supported PIDs, every OBD ECU answers it


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def _listening(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        return probe.connect_ex(("127.0.0.1", port)) == 0


def _start_hub(port: int, log: Path) -> subprocess.Popen[bytes]:
    with log.open("ab") as out:
        hub = subprocess.Popen(
            [sys.executable, "-m", "can_remote", "-i", "virtual", "-c", "hub"]
            + ["-H", "127.0.0.1", "-p", str(port)],
            stdout=out,
            stderr=subprocess.STDOUT,
        )
    deadline = time.monotonic() + 20
    while not _listening(port):
        if hub.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"the hub on port {port} did not start (log {log})")
        time.sleep(0.005)
    return hub


def _stop(process: subprocess.Popen[bytes]) -> None:
    process.send_signal(signal.SIGTERM)
    try:
        process.wait(10)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()


def _first_answer_s(channel: str, since: float, limit_s: float = 30.0) -> float:
    """Seconds from ``since`` to the service's first answer on a newly opened bus."""
    with can.Bus(interface="remote", channel=channel) as bus, ObdClient(bus, timeout=0.05) as obd:
        while time.monotonic() - since < limit_s:
            if obd.request(REQUEST, ecu=0x7E8):
                return time.monotonic() - since
    raise RuntimeError(f"no OBD answer within {limit_s} s of the bus coming back")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=5, help="bus losses (default 5)")
    parser.add_argument("--down-s", type=float, default=2.0, help="hub down for (default 2 s)")
    parser.add_argument("--no-write", action="store_true", help=f"do not write {OUT.name}")
    args = parser.parse_args(argv)
    if args.rounds < 1 or args.down_s < 0:
        parser.error("--rounds must be >= 1 and --down-s >= 0")

    port = _free_port()
    channel = f"ws://127.0.0.1:{port}/"
    times: list[float] = []
    with tempfile.TemporaryDirectory(prefix="bus-loss-bench-") as tmp:
        work = Path(tmp)
        hub = _start_hub(port, work / "hub.log")
        service_log = (work / "service.log").open("wb")
        service = subprocess.Popen(
            [str(Path(sys.executable).parent / "fdi-service"), "run"]
            + ["--interface", "remote", "--channel", channel, "--state-dir", str(work / "state")],
            stdout=service_log,
            stderr=subprocess.STDOUT,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        try:
            _first_answer_s(channel, time.monotonic())  # up and answering
            for round_ in range(1, args.rounds + 1):
                _stop(hub)
                time.sleep(args.down_s)
                hub = _start_hub(port, work / "hub.log")
                back = time.monotonic()
                times.append(_first_answer_s(channel, back))
                print(f"round {round_}: first OBD answer {times[-1]:.3f} s after the bus was back")
        finally:
            _stop(service)
            _stop(hub)
            service_log.close()
        log = (work / "service.log").read_text(errors="replace")
        losses = log.count("bus lost")
        if service.returncode != 0 or losses != args.rounds:
            print(log[-3000:], file=sys.stderr)
            raise RuntimeError(
                f"service exit {service.returncode}, said 'bus lost' {losses} times "
                f"for {args.rounds} losses"
            )

    worst = max(times)
    verdict = "met" if worst <= TARGET_S else "NOT met"
    summary = (
        f"bus back -> first OBD answer over {args.rounds} hub restarts"
        f" (hub down {args.down_s:g} s):"
        f" median {sorted(times)[len(times) // 2]:.3f} s, worst {worst:.3f} s;"
        f" target <= {TARGET_S:g} s {verdict}"
    )
    print(summary)
    if not args.no_write:
        rows = "\n".join(f"| {i} | {t:.3f} |" for i, t in enumerate(times, 1))
        OUT.write_text(
            "# Bus loss: bus back -> first OBD answer (python-can-remote hub)\n\n"
            "Written by `python -m bench.bus_loss_bench` (see its docstring for the method) on "
            f"{platform.machine()} with {os.cpu_count()} CPUs, Python "
            f"{platform.python_version()}. Each round stops the hub, waits {args.down_s:g} s, "
            "starts a new one on the same port and times from the moment it accepts "
            "connections to the service's first answer to mode 01 PID 00 (asked every 50 ms).\n\n"
            "| round | seconds |\n| ---: | ---: |\n"
            f"{rows}\n\n{summary}\n",
            encoding="utf-8",
        )
        print(f"written to {OUT}")
    return 0 if worst <= TARGET_S else 1


if __name__ == "__main__":
    raise SystemExit(main())
