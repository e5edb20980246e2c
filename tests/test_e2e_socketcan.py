"""End to end on real SocketCAN: the parts as separate processes on vcan0.

The kernels of the development and CI machines have no CAN, so these tests run inside the
virtme-ng VM of scripts/vm/ (``bash scripts/vm/ci-e2e.sh``), which sets
``AIRPATH_E2E_SOCKETCAN=vcan0``. There a missing interface or tool fails the test; elsewhere
the module is skipped with that reason.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from e2e_support import (
    REPO,
    BusConfig,
    ProcessGroup,
    console_script,
    run_command,
    wait_for,
)

CHANNEL = os.environ.get("AIRPATH_E2E_SOCKETCAN", "")
if not CHANNEL:
    pytest.skip(
        "real SocketCAN runs in the VM: bash scripts/vm/ci-e2e.sh (sets AIRPATH_E2E_SOCKETCAN)",
        allow_module_level=True,
    )

BUS = BusConfig("socketcan", CHANNEL)
DBC = REPO / "dbc" / "engine.dbc"


def _require_socketcan() -> None:
    # In the VM a missing interface is a failure, never a skip.
    assert hasattr(socket, "AF_CAN"), "this Python has no AF_CAN"
    assert Path(f"/sys/class/net/{CHANNEL}").exists(), f"no interface {CHANNEL}"
    for tool in ("candump", "isotpsend", "isotprecv", "ip"):
        assert shutil.which(tool), f"{tool} not found (can-utils, iproute2)"


@pytest.fixture
def processes(tmp_path) -> Iterator[ProcessGroup]:
    _require_socketcan()
    group = ProcessGroup(tmp_path)
    try:
        yield group
    finally:
        group.stop_all()
        group.dump_logs()  # shown by pytest for a failed test only


def test_simulator_frames_on_vcan0_seen_by_candump_and_decoded_by_cantools(processes, tmp_path):
    capture = tmp_path / "candump.log"
    with capture.open("wb") as out:
        candump = subprocess.Popen(["candump", "-L", "-n", "20", f"{CHANNEL},120:7FF"], stdout=out)
        simulator = processes.start(
            "engine-sim", [console_script("engine-sim"), "run", *BUS.args()]
        )
        try:
            candump.wait(timeout=60)
        finally:
            if candump.poll() is None:
                candump.kill()
    simulator.assert_alive()
    lines = capture.read_text().splitlines()
    assert len(lines) == 20 and all(f" {CHANNEL} 120#" in line for line in lines), lines[:3]
    decoded = run_command(
        [sys.executable, "-m", "cantools", "decode", "--single-line", str(DBC)],
        input_text=capture.read_text(),
    )
    assert decoded.returncode == 0, decoded.stderr
    assert decoded.stdout.count("EngineSpeedThrottle(") == 20, decoded.stdout[:500]
    healthy = wait_for(
        "the health check to see 0x120",
        lambda: (
            check
            if (
                check := run_command(
                    [
                        sys.executable,
                        str(REPO / "docker" / "healthcheck.py"),
                        "--frame-id",
                        "0x120",
                    ],
                    **BUS.env(),
                )
            ).returncode
            == 0
            else None
        ),
        timeout_s=60,
    )
    assert "0x120 seen" in healthy.stdout
