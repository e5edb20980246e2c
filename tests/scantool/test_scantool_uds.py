"""``obd-scan uds`` end to end against the real service and engine simulator (one process,
python-can ``virtual`` bus): udsoncan reads the service's DTCs, DIDs and routines.

The engine's manifold pressure sensor reads 20 % over (P0106 confirmed); the service has a
test-only security secret, which the scan tool takes from ``$OBD_SCAN_UDS_SECRET``.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from collections.abc import Iterator

import pytest

from scantool.cli import main
from scantool.command import ExitCode
from scantool.uds import SECRET_ENV
from tests.scantool.live_system import LiveSystem, live_system

SECRET = "scan-tool-test-secret"  # test-only, never a deployment secret


@pytest.fixture(scope="module")
def system(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveSystem]:
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("FDI_UDS_SECURITY_SECRET", SECRET)
        with live_system(tmp_path_factory.mktemp("fdi-state"), "scan-uds") as running:
            yield running


def scan(system: LiveSystem, capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str]:
    capsys.readouterr()
    code = main(["uds", *argv, "-i", "virtual", "-c", system.channel])
    return code, capsys.readouterr().out


def test_read_dtc_with_details(system: LiveSystem, capsys) -> None:
    code, out = scan(system, capsys, "read-dtc", "--mask", "08", "--details", "--json")
    assert code == ExitCode.OK, out
    (dtc,) = json.loads(out)["dtcs"]
    assert (dtc["dtc"], dtc["failure_type"], dtc["dtc24"]) == ("P0106", "0x64", "010664")
    assert dtc["description"].startswith("Manifold Absolute Pressure")
    assert {"confirmed_dtc", "pending_dtc", "warning_indicator_requested"} <= set(
        dtc["status_bits"]
    )
    frame = system.service.memory.freeze_frame
    assert dtc["snapshot"]["manifold_pressure"] == pytest.approx(
        frame.live.manifold_pressure_bar * 100, abs=0.01
    )
    assert dtc["extended_data"]["occurrence_counter"] == 1
    assert dtc["extended_data"]["fault_size"] == pytest.approx(20.0, abs=5.0)


def test_read_dtc_text(system: LiveSystem, capsys) -> None:
    code, out = scan(system, capsys, "read-dtc", "--details")
    assert code == ExitCode.OK
    assert "ECU 0x7E8 (requests on 0x7E0), UDS, DTCs with status mask 0xFF:" in out
    assert "  P0106-64  status 0xAF (test_failed " in out
    assert "freeze frame: manifold_pressure " in out
    assert "extended data: occurrence_counter 1" in out


def test_read_did_several_in_one_request(system: LiveSystem, capsys) -> None:
    code, out = scan(system, capsys, "read-did", "vin", "F197", "engine_speed", "0x0132", "--json")
    assert code == ExitCode.OK, out
    rows = {row["name"]: row for row in json.loads(out)["dids"]}
    assert rows["vin"]["value"] == system.service.identity.vin
    assert rows["ecu_name"]["value"] == system.service.identity.ecu_name
    live = system.service.live_values()
    assert rows["engine_speed"]["value"] == pytest.approx(live.engine_speed_krpm * 1000, abs=60)
    assert rows["fault_size"]["unit"] == "%"
    code, out = scan(system, capsys, "read-did", "vin", "active_session", "--session", "extended")
    assert code == ExitCode.OK
    assert "F190  vin" in out and "F186  active_session         3" in out


def test_routine_needs_the_secret(system: LiveSystem, capsys, monkeypatch) -> None:
    monkeypatch.delenv(SECRET_ENV, raising=False)
    code, _ = scan(system, capsys, "routine", "start", "relearn-trims")
    assert code == ExitCode.USAGE
    monkeypatch.setenv(SECRET_ENV, "a-wrong-secret")
    capsys.readouterr()
    code = main(["uds", "routine", "start", "relearn-trims", "-i", "virtual", "-c", system.channel])
    assert code == ExitCode.NEGATIVE_RESPONSE
    assert "refused SecurityAccess: NRC 0x35 InvalidKey" in capsys.readouterr().err


def test_routine_relearn_then_results(system: LiveSystem, capsys, monkeypatch) -> None:
    monkeypatch.setenv(SECRET_ENV, SECRET)
    code, out = scan(system, capsys, "routine", "start", "relearn-trims", "--json")
    assert code == ExitCode.OK, out
    assert json.loads(out)["rid"] == "0x0200"
    code, out = scan(system, capsys, "routine", "results", "relearn-trims")
    assert code == ExitCode.OK
    assert "routine relearn-trims (0x0200) results: learning" in out


def test_a_refusal_is_exit_code_4(system: LiveSystem, capsys) -> None:
    code, _ = scan(system, capsys, "routine", "results", "end-operation-cycle")
    assert code == ExitCode.NEGATIVE_RESPONSE  # 0x24: never started


def test_without_udsoncan_the_extra_is_named() -> None:
    probe = textwrap.dedent(
        """
        import sys
        sys.modules["udsoncan"] = None  # not installed
        from scantool.cli import main
        try:
            main(["uds", "read-dtc"])
        except SystemExit as exit:
            print("status", exit.code)
        """
    )
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
    assert "status 1" in result.stdout
    expected = (
        "obd-scan uds: needs udsoncan, which is not installed: pip install 'airpath-fdi[uds]'"
    )
    assert expected in result.stderr
