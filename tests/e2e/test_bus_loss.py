"""The bus going away, as separate OS processes on a python-can-remote hub (any machine).

While running, the service and the simulator survive the hub being restarted: the service
keeps its DTC memory, says once that the bus is lost and once that it is back, reopens it by
itself, and then answers OBD-II and diagnoses again. At shutdown with the bus already gone,
the service and the simulator still end cleanly (state saved, exit status 0, no traceback)
and the scan tool says the bus is unavailable (exit status 5). The same loss on real
SocketCAN (``ip link delete vcan0``, a new vcan0) is in tests/e2e/test_e2e_socketcan.py, in the VM.
"""

from __future__ import annotations

import re

from tests.e2e.scenario import CODE, Scenario, only_lost_communication_besides
from tests.support import ProcessGroup, console_script, run_command, start_hub, wait_for

TRACEBACK = re.compile(r"Traceback|was not properly shut down")


def _samples(log: str) -> int:
    counts = re.findall(r"status .*\bsamples=(\d+)", log)
    return int(counts[-1]) if counts else -1


def test_service_and_simulator_survive_a_hub_restart(processes: ProcessGroup, tmp_path):
    bus = start_hub(processes)
    port = int(bus.channel.rsplit(":", 1)[1].strip("/"))
    scenario = Scenario(processes, bus, tmp_path / "state")
    scenario.start_simulator(fault=True)
    scenario.start_service()
    scenario.check_confirmed_dtc_and_size()
    service, simulator = scenario.service, scenario.simulator
    assert service is not None and simulator is not None

    processes.processes[0].stop()  # the hub
    wait_for("the service to lose its bus", lambda: "bus lost" in service.log() or None, 20)
    lost_at = len(service.log())
    start_hub(processes, port)
    wait_for("the service to reopen its bus", lambda: "bus back" in service.log() or None, 20)
    wait_for("the simulator to reopen its bus", lambda: "bus back" in simulator.log() or None, 20)
    service.assert_alive()
    simulator.assert_alive()
    log = service.log()
    assert log.count("bus lost") == 1 and log.count("bus back") == 1, log[-3000:]
    assert f"DTC memory kept: {CODE}" in log, log[-3000:]
    assert not TRACEBACK.search(log), log[-3000:]
    # The hub stamps frames with the wall clock: DTC events name that time as a person reads it.
    assert re.search(rf"\d{{4}}-\d\d-\d\d \d\d:\d\d:\d\d\.\d\d UTC: DTC {CODE}", log), log[-3000:]
    assert not re.search(r"t=\d{9,}", log), log[-3000:]

    # OBD answers from the DTC memory it kept, then diagnosis goes on by itself.
    ecu = scenario.dtcs()
    assert only_lost_communication_besides(CODE, ecu["dtcs"]["confirmed"])
    wait_for(
        "sensor frames back", lambda: "sensor frames back" in service.log()[lost_at:] or None, 30
    )
    resumed = wait_for(
        "a status line after the bus came back",
        lambda: n if (n := _samples(service.log()[lost_at:])) >= 0 else None,
        30,
    )
    wait_for(
        "diagnosis to go on (samples counted after the bus came back)",
        lambda: _samples(service.log()[lost_at:]) >= resumed + 4 or None,
        30,
    )


def test_parts_end_cleanly_when_the_bus_is_already_gone(processes: ProcessGroup, tmp_path):
    bus = start_hub(processes)
    scenario = Scenario(processes, bus, tmp_path / "state")
    scenario.start_simulator(fault=False)
    scenario.start_service()
    service, simulator = scenario.service, scenario.simulator
    assert service is not None and simulator is not None
    processes.processes[0].stop()  # the hub first: the bus is gone before the parts stop
    wait_for("the service to lose its bus", lambda: "bus lost" in service.log() or None, 20)

    assert service.stop() == 0, service.log()[-3000:]
    assert simulator.stop() == 0, simulator.log()[-3000:]
    for part in (service, simulator):
        assert not TRACEBACK.search(part.log()), part.log()[-3000:]
    assert "stopped: " in service.log()
    assert (tmp_path / "state" / "dtc-memory.json").is_file()
    assert (tmp_path / "state" / "adapted-model.npz").is_file()

    done = run_command(
        [console_script("obd-scan"), "dtc", *bus.args(), "--timeout", "0.5"], timeout_s=60
    )
    assert done.returncode == 5, done
    assert "bus" in done.stderr and not TRACEBACK.search(done.stderr + done.stdout), done
