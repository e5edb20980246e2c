"""The containers' health check (docker/healthcheck.py) against real processes on a hub."""

from __future__ import annotations

import sys

from tests.support import (
    REPO,
    console_script,
    run_command,
    start_hub,
    wait_for,
)

HEALTHCHECK = str(REPO / "docker" / "healthcheck.py")


def test_healthy_while_the_simulator_broadcasts_unhealthy_for_a_silent_id(processes):
    bus = start_hub(processes)
    simulator = processes.start("engine-sim", [console_script("engine-sim"), "run", *bus.args()])

    def healthy():
        simulator.assert_alive()
        check = run_command([sys.executable, HEALTHCHECK, "--frame-id", "0x120"], **bus.env())
        return check if check.returncode == 0 else None

    check = wait_for("the simulator's 0x120 on the bus", healthy, timeout_s=30)
    assert "0x120 seen" in check.stdout

    # Nothing sends the service's fault frame here: the same check must say unhealthy.
    silent = run_command(
        [sys.executable, HEALTHCHECK, "--frame-id", "0x3D0", "--timeout", "1.5"], **bus.env()
    )
    assert silent.returncode == 1
    assert "no 0x3D0 within 1.5 s" in silent.stderr


def test_unhealthy_when_the_bus_cannot_be_opened(processes):
    check = run_command(
        [sys.executable, HEALTHCHECK, "--timeout", "1"],
        CAN_INTERFACE="remote",
        CAN_CHANNEL="ws://127.0.0.1:9/",  # the discard port: nothing listens there
    )
    assert check.returncode == 1
    assert "unhealthy" in check.stderr


def test_a_bad_frame_id_is_named():
    check = run_command([sys.executable, HEALTHCHECK, "--frame-id", "0x800"])
    assert check.returncode == 2
    assert "0x800" in check.stderr
