"""A kill -9 of ``fdi-service run`` right after a DTC is confirmed loses nothing.

Real OS processes on a python-can-remote hub (tests/support.py): the engine with a
manifold pressure sensor reading 20 % over, the service, then SIGKILL (no shutdown code
runs) and a new service on the same state directory.
"""

from __future__ import annotations

import re
import signal

from tests.support import console_script, start_hub, wait_for

_STARTING = re.compile(r"starting: model=(?P<origin>\S+) state_dir=\S+ dtcs=(?P<dtcs>\S+)")


def test_kill_9_after_confirmation_keeps_the_confirmed_dtc(processes, tmp_path):
    bus = start_hub(processes)
    state_dir = tmp_path / "state"
    service_argv = [
        console_script("fdi-service"),
        "run",
        *bus.args(),
        "--state-dir",
        str(state_dir),
    ]
    service = processes.start("fdi-service", service_argv)
    wait_for("the service to start", lambda: _STARTING.search(service.log()), timeout_s=30)
    simulator = processes.start(
        "engine-sim",
        [console_script("engine-sim"), "run", *bus.args(), "--noise"]
        + ["--fault", "pressure-sensor:1.2@1s"],
    )

    def confirmed() -> bool | None:
        service.assert_alive()
        return True if "DTC P0106 confirmed" in service.log() else None

    wait_for("P0106 to be confirmed", confirmed, timeout_s=60)
    service.popen.send_signal(signal.SIGKILL)
    assert service.popen.wait(10) == -signal.SIGKILL
    service.log_file.close()
    assert simulator.stop() == 0

    again = processes.start("fdi-service", service_argv)
    match = wait_for("the restarted service", lambda: _STARTING.search(again.log()), timeout_s=30)
    assert "P0106" in match["dtcs"].split(",")
    assert again.stop() == 0
