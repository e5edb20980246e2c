"""End to end on real SocketCAN: the parts as separate processes on vcan0, checked with tools
this project did not write (can-utils' candump/isotpsend/isotprecv, iproute2, cantools).

The kernels of the development and CI machines have no CAN, so this runs inside the
virtme-ng VM of scripts/vm/ (``bash scripts/vm/ci-e2e.sh``), which sets
``AIRPATH_E2E_SOCKETCAN=vcan0``. There a missing interface or tool fails the test; elsewhere
the module is skipped with that reason. Waits are stretched by ``AIRPATH_E2E_TIME_SCALE``
(default 10): in the emulated VM a Python process takes tens of seconds to start.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from scantool.client import ObdClient
from tests.e2e.scenario import CODE, Scenario, only_lost_communication_besides
from tests.support import REPO, BusConfig, ProcessGroup, process_group, run_command, wait_for

CHANNEL = os.environ.get("AIRPATH_E2E_SOCKETCAN", "")
if not CHANNEL:
    pytest.skip(
        "real SocketCAN runs in the VM: bash scripts/vm/ci-e2e.sh (sets AIRPATH_E2E_SOCKETCAN)",
        allow_module_level=True,
    )

# The whole scenario takes 6-11 minutes in the emulated VM (each of its ~12 Python processes
# needs tens of seconds to start there): past the suite's 300 s a test, within ci-e2e.sh's
# VM_TIMEOUT.
pytestmark = pytest.mark.timeout(1500)

BUS = BusConfig("socketcan", CHANNEL)
TIME_SCALE = float(os.environ.get("AIRPATH_E2E_TIME_SCALE", "10"))
# Emulated time is uneven: give the freshness checks room so that a slow guest is not taken
# for lost communication (the defaults are 0.25 s and 1 s).
SERVICE_ARGS = ("--stale-timeout-s", "2", "--watchdog-timeout-s", "4")


def _require_socketcan() -> None:
    # In the VM a missing interface is a failure, never a skip.
    assert hasattr(socket, "AF_CAN"), "this Python has no AF_CAN"
    assert Path(f"/sys/class/net/{CHANNEL}").exists(), f"no interface {CHANNEL}"
    for tool in ("candump", "isotpsend", "isotprecv", "ip"):
        assert shutil.which(tool), f"{tool} not found (can-utils, iproute2)"


@pytest.fixture
def processes(tmp_path) -> Iterator[ProcessGroup]:
    _require_socketcan()
    yield from process_group(tmp_path)


def isotp_exchange(request_hex: str, request_id: int) -> str:
    """One OBD request by can-utils over kernel ISO-TP; the answer as isotprecv prints it.

    isotprecv checks the 0xAA padding of every frame (-P a) and drops a badly padded PDU.
    """
    receiver = subprocess.Popen(
        ["isotprecv", "-s", "7E0", "-d", "7E8", "-p", "AA:AA", "-P", "a", CHANNEL],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        time.sleep(0.5)  # its socket is bound before the request goes out
        subprocess.run(
            ["isotpsend", "-s", f"{request_id:X}", "-d", "7E8", "-p", "AA:AA", CHANNEL],
            input=request_hex,
            text=True,
            check=True,
            timeout=30,
        )
        answer, _ = receiver.communicate(timeout=5 * TIME_SCALE)
    finally:
        if receiver.poll() is None:
            receiver.kill()
            receiver.wait()
    return answer.strip().upper()


def _last_counter(log: str, name: str) -> int:
    """The last value of a counter on the service's status lines (-1 before the first)."""
    counts = re.findall(rf"status .*\b{name}=(\d+)", log)
    return int(counts[-1]) if counts else -1


def test_scenario_on_vcan0_with_can_utils_and_an_interface_fault(processes, tmp_path):
    capture = tmp_path / "fault-frames.log"
    with capture.open("wb") as out:
        candump = subprocess.Popen(["candump", "-L", f"{CHANNEL},3D0:7FF"], stdout=out)
    scenario = Scenario(
        processes, BUS, tmp_path / "state", time_scale=TIME_SCALE, service_args=SERVICE_ARGS
    )
    scenario.start_simulator(fault=True)  # the engine first, as in a car
    scenario.start_service()
    scenario.check_confirmed_dtc_and_size()

    # Mode 01 PID 0x0C (engine speed), functional, as scan tools ask: 41 0C A B, rpm (256A+B)/4.
    speed = isotp_exchange("01 0C", 0x7DF)
    assert re.fullmatch(r"41 0C [0-9A-F]{2} [0-9A-F]{2}", speed), speed
    a, b = (int(x, 16) for x in speed.split()[2:])
    assert 1000 < (256 * a + b) / 4 < 6000
    # Mode 03, physical: count byte, then two bytes per confirmed DTC in SAE J2012 coding:
    # P0106 = 01 06 (and U0100 = C1 00 if emulated time let the sensor frames go stale).
    stored = isotp_exchange("03", 0x7E0).split()
    assert stored[0] == "43" and int(stored[1], 16) == (len(stored) - 2) // 2, stored
    pairs = {" ".join(stored[i : i + 2]) for i in range(2, len(stored), 2)}
    assert "01 06" in pairs and pairs <= {"01 06", "C1 00"}, stored

    # The fault frames candump captured, decoded by cantools with the project's DBC.
    candump.send_signal(signal.SIGINT)
    candump.wait(timeout=10)
    decoded = run_command(
        [
            sys.executable,
            "-m",
            "cantools",
            "decode",
            "--single-line",
            str(REPO / "dbc" / "engine.dbc"),
        ],
        input_text=capture.read_text(),
        timeout_s=60 * TIME_SCALE,
    )
    assert decoded.returncode == 0, decoded
    frames = [line for line in decoded.stdout.splitlines() if "FdiFaultStatus(" in line]
    assert frames and all(f" {CHANNEL} 3D0#" in line for line in frames), decoded.stdout[:500]
    statuses = [re.search(r"DtcStatus: (\w+)", line)[1] for line in frames]  # type: ignore[index]
    assert statuses[0] == "None" and statuses[-1] == "Confirmed", statuses
    assert statuses.index("Pending") < statuses.index("Confirmed"), statuses
    confirmed = frames[statuses.index("Confirmed")]
    assert "MilStatus: On" in confirmed and "ActiveDtc: 262" in confirmed  # 0x0106
    assert "FaultType: ManifoldPressureSensor" in confirmed
    size = float(re.search(r"FaultSize: (-?[\d.]+) %", confirmed)[1])  # type: ignore[index]
    assert size == pytest.approx(20.0, abs=5.0)

    # Interface fault: vcan0 down, then up, while both parts run.
    service, simulator = scenario.service, scenario.simulator
    assert service is not None and simulator is not None
    before_down = len(service.log())
    subprocess.run(["ip", "link", "set", CHANNEL, "down"], check=True)
    time.sleep(10)
    down_log = service.log()
    subprocess.run(["ip", "link", "set", CHANNEL, "up"], check=True)
    service.assert_alive()
    simulator.assert_alive()
    assert "not sent" in down_log and "Network is down" in down_log, down_log[-2000:]
    # The wall-clock watchdog queued lost communication within its 4 s; under emulation the
    # diagnosis thread may still be working through the samples before it (a fault's pair
    # test and the ambient front end cost ~20 ms a sample natively, tens of times that here),
    # so its log line can come after the link is back up.
    wait_for(
        "lost communication to be diagnosed",
        lambda: "lost communication" in service.log()[before_down:] or None,
        60 * TIME_SCALE,
    )

    def since_up() -> str:
        return service.log()[len(down_log) :]

    wait_for(
        "sensor frames back", lambda: "sensor frames back" in since_up() or None, 30 * TIME_SCALE
    )
    resumed = wait_for(
        "a status line after the link came back",
        lambda: n if (n := _last_counter(since_up(), "samples")) >= 0 else None,
        30 * TIME_SCALE,
    )
    wait_for(
        "diagnosis to go on by itself (samples counted after the link came back)",
        lambda: _last_counter(since_up(), "samples") >= resumed + 4 or None,
        30 * TIME_SCALE,
    )
    # Error frames on the bus are counted (bus_errors on the status line), nothing more.
    errors_before = _last_counter(service.log(), "bus_errors")
    with can.Bus(interface="socketcan", channel=CHANNEL) as node:
        for _ in range(3):  # CAN_ERR_PROT: a protocol violation, as a controller reports it
            node.send(can.Message(arbitration_id=0x008, is_error_frame=True, dlc=8))
    wait_for(
        "three more bus errors counted",
        lambda: _last_counter(service.log(), "bus_errors") >= errors_before + 3 or None,
        30 * TIME_SCALE,
    )
    service.assert_alive()

    # Interface gone, as a USB adapter unplugged: vcan0 deleted, then a new vcan0. The service
    # and the simulator reopen their buses by themselves; the time from the new vcan0 being up
    # to the service's first OBD answer is measured (written beside the VM's log), not asserted:
    # timing under emulation says little.
    before_delete = len(service.log())

    def since_delete() -> str:
        return service.log()[before_delete:]

    subprocess.run(["ip", "link", "delete", CHANNEL], check=True)
    wait_for(
        "the service to lose its bus", lambda: "bus lost" in since_delete() or None, 30 * TIME_SCALE
    )
    time.sleep(2)
    subprocess.run(["ip", "link", "add", "dev", CHANNEL, "type", "vcan"], check=True)
    subprocess.run(["ip", "link", "set", "up", CHANNEL], check=True)
    back = time.monotonic()
    with (
        can.Bus(interface="socketcan", channel=CHANNEL) as tester,
        ObdClient(tester, timeout=0.05) as obd,
    ):
        while not obd.request(bytes([0x01, 0x00]), ecu=0x7E8):
            assert time.monotonic() - back < 60 * TIME_SCALE, "no OBD answer after vcan0 came back"
    first_answer_s = time.monotonic() - back
    report = (
        f"{CHANNEL} deleted and created anew: bus back -> first OBD answer {first_answer_s:.2f} s"
        " (emulated VM)"
    )
    print(report)
    (Path(os.environ.get("VM_OUT", str(tmp_path))) / "bus-loss-vcan0.txt").write_text(report + "\n")
    wait_for(
        "the service to say its bus is back",
        lambda: "bus back" in since_delete() or None,
        30 * TIME_SCALE,
    )
    wait_for(
        "sensor frames back after the new interface (the simulator reopened its bus too)",
        lambda: "sensor frames back" in since_delete() or None,
        30 * TIME_SCALE,
    )
    assert since_delete().count("bus lost") == 1, since_delete()[-3000:]
    assert f"DTC memory kept: {CODE}" in since_delete(), since_delete()[-3000:]
    assert "bus lost" in simulator.log() and "bus back" in simulator.log(), simulator.log()[-3000:]
    service.assert_alive()
    simulator.assert_alive()

    # State kept: P0106 still confirmed (U0100 may be there too, from the link fault).
    ecu = scenario.dtcs()
    assert only_lost_communication_besides(CODE, ecu["dtcs"]["confirmed"])

    scenario.restart_service_without_sensor_frames()
    scenario.clear_with_the_engine_off_then_run_healthy()
