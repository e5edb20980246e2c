"""``obd-scan`` end to end against the real diagnostic service and the real engine simulator,
in one process on a python-can ``virtual`` bus, each part with its own bus object.

The engine runs with a manifold pressure sensor reading 20 % over from t = 2 s (the service's
DTC P0106); it is first run as fast as possible until the DTC is confirmed, then in real
time so that the sensor frames stay fresh while the scan tool asks. Without measurement
noise, so that the values the scan tool reads can be compared with the service's own. The
tests run in file order on that one system, ``clear`` last.
"""

from __future__ import annotations

import json
from collections.abc import Iterator

import pytest

from scantool.cli import main
from scantool.command import ExitCode
from tests.scantool.live_system import LiveSystem, live_system


@pytest.fixture(scope="module")
def system(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveSystem]:
    with live_system(tmp_path_factory.mktemp("fdi-state"), "scan-e2e") as running:
        yield running


def scan(system: LiveSystem, capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str]:
    # 0.3 s: the service answers in about 2 ms, but CI machines are shared and loaded.
    capsys.readouterr()
    code = main([*argv, "-i", "virtual", "-c", system.channel, "--timeout", "0.3"])
    return code, capsys.readouterr().out


def test_info(system: LiveSystem, capsys) -> None:
    code, out = scan(system, capsys, "info", "--json")
    assert code == ExitCode.OK
    (ecu,) = json.loads(out)["ecus"]
    assert ecu["ecu_id"] == "0x7E8", out
    assert "supported_pids" in ecu, out
    assert ecu["name"] == system.service.identity.ecu_name
    assert ecu["vin"] == system.service.identity.vin
    assert {"0B", "0C", "0F", "11"} <= set(ecu["supported_pids"])
    assert ecu["status"]["mil_on"] and ecu["status"]["dtc_count"] == 1
    assert ecu["obd_standard"] == "not OBD compliant"


def test_live_values_match_the_service(system: LiveSystem, capsys) -> None:
    code, out = scan(system, capsys, "live", "--count", "2", "--rate", "10", "--json")
    assert code == ExitCode.OK
    samples = [json.loads(line) for line in out.splitlines()]
    assert len(samples) == 2
    values = {v["name"]: v["value"] for v in samples[-1]["ecus"][0]["values"]}
    live = system.service.live_values()
    # Mode 01 resolution: 1 kPa, 0.25 rpm, 1 degC, 100/255 %.
    assert values["INTAKE_PRESSURE"] == pytest.approx(live.manifold_pressure_bar * 100, abs=1)
    assert values["RPM"] == pytest.approx(live.engine_speed_krpm * 1000, abs=5)
    assert values["INTAKE_TEMP"] == pytest.approx(live.manifold_temperature_k - 273.15, abs=1)
    assert values["THROTTLE_POS"] == pytest.approx(live.throttle_deg * 100 / 90, abs=0.5)


def test_dtc_with_its_size_and_freeze_frame(system: LiveSystem, capsys) -> None:
    code, out = scan(system, capsys, "dtc", "--json")
    assert code == ExitCode.OK
    (ecu,) = json.loads(out)["ecus"]
    (dtc,) = ecu["dtcs"]["confirmed"]
    assert dtc["code"] == "P0106"
    assert dtc["description"].startswith("Manifold Absolute Pressure/Barometric Pressure")
    assert [d["code"] for d in ecu["dtcs"]["permanent"]] == ["P0106"]
    (size,) = dtc["tests"]
    assert size["unit"] == "%" and not size["passed"]
    assert size["value"] == pytest.approx(20.0, abs=5.0)  # injected: 20 % over reading
    assert dtc["freeze_frame"] == 0
    frame = {v["name"]: v["value"] for v in ecu["freeze_frames"]["0"]}
    assert frame["FREEZE_DTC"] == "P0106"
    assert {"INTAKE_PRESSURE", "RPM", "INTAKE_TEMP", "THROTTLE_POS"} <= set(frame)


def test_dtc_text(system: LiveSystem, capsys) -> None:
    code, out = scan(system, capsys, "dtc")
    assert code == ExitCode.OK
    assert "status     MIL ON, 1 confirmed DTC(s), spark ignition" in out
    assert "confirmed  P0106  Manifold Absolute Pressure" in out
    assert "size: Manufacturer Monitor 0xE2 (MID E2) TID 80: " in out
    assert "freeze frame 0: INTAKE_PRESSURE " in out


def test_freeze(system: LiveSystem, capsys) -> None:
    code, out = scan(system, capsys, "freeze")
    assert code == ExitCode.OK
    assert "frame 0" in out and "02 FREEZE_DTC" in out and "P0106" in out


def test_monitors(system: LiveSystem, capsys) -> None:
    code, out = scan(system, capsys, "monitors", "--json")
    assert code == ExitCode.OK
    (ecu,) = json.loads(out)["ecus"]
    assert sorted(t["mid"] for t in ecu["tests"]) == [0x31, 0xE1, 0xE2, 0xE3, 0xE4]
    failed = [t["mid"] for t in ecu["tests"] if not t["passed"]]
    assert failed == [0xE2]


def test_sniff_shows_the_fault_frame(system: LiveSystem, capsys) -> None:
    capsys.readouterr()
    code = main(["sniff", "-i", "virtual", "-c", system.channel, "--duration", "1.2"])
    assert code == ExitCode.OK
    lines = capsys.readouterr().out.splitlines()
    fault = [line for line in lines if "FdiFaultStatus" in line]
    assert fault and "MilStatus=On" in fault[-1] and "ActiveDtc=P0106" in fault[-1]
    assert any("EngineSpeedThrottle  EngineSpeed=" in line for line in lines)
    assert not any("BAD FRAME" in line for line in lines)


def test_clear_then_permanent_stays(system: LiveSystem, capsys) -> None:
    code, out = scan(system, capsys, "clear", "--yes")
    assert code == ExitCode.OK
    assert "ECU 0x7E8 (requests on 0x7E0): cleared" in out
    code, out = scan(system, capsys, "dtc", "--no-details", "--json")
    (ecu,) = json.loads(out)["ecus"]
    assert ecu["dtcs"]["confirmed"] == []
    assert [d["code"] for d in ecu["dtcs"]["permanent"]] == ["P0106"]
    assert not ecu["status"]["mil_on"]
