"""End to end as separate OS processes: simulator, service and scan tool on one bus.

Three processes and a python-can-remote hub on 127.0.0.1 (any machine, no SocketCAN): the
engine gets a manifold pressure sensor fault, ``obd-scan dtc --json`` reads the confirmed DTC
and its size, the service is restarted and must come back with that DTC and its adapted
model, then with the engine off ``obd-scan clear`` clears it (the permanent DTC stays, as
OBD-II wants), and the engine runs healthy again without P0106 coming back.
The same scenario runs on real SocketCAN in tests/e2e/test_e2e_socketcan.py (in the VM).
"""

from __future__ import annotations

import pytest

from tests.e2e.scenario import Scenario
from tests.support import BusConfig, start_hub


@pytest.fixture
def bus(processes) -> BusConfig:
    return start_hub(processes)


def test_fault_dtc_restart_and_clear_across_processes(processes, bus, tmp_path):
    scenario = Scenario(processes, bus, tmp_path / "state", time_scale=1.0)
    scenario.start_simulator(fault=True)  # the engine first, as in a car
    scenario.start_service()
    scenario.check_confirmed_dtc_and_size()
    scenario.check_health_checks()
    scenario.restart_service_without_sensor_frames()
    scenario.clear_with_the_engine_off_then_run_healthy()
