"""``obd-scan`` commands on a virtual bus, against recorded vehicles replayed by ReplayEcu and
against the real simulator's frames (sniff)."""

from __future__ import annotations

import io
import json
import threading

import can
import pytest

from dbc import load_engine_database
from dbc.codec import FrameCodec
from scantool.cli import main
from scantool.command import ExitCode
from scantool.commands.live import InPlaceTable
from simulator.broadcast import SensorBroadcaster
from simulator.simulation import EngineSimulation
from tests.scantool.test_scantool_replay import CAR, JAGUAR, VW

# Two ECUs answering 0100 / 0120 / 0140 (an engine ECU on 0x7E8 and a hybrid ECU on 0x7EA),
# from the ELM327-emulator project's "default" scenario.
HYBRID = {
    bytes.fromhex("0100"): ["7EA 06 41 00 98 3A 80 13", "7E8 06 41 00 BE 3F A8 13"],
    bytes.fromhex("0120"): ["7EA 06 41 20 80 01 A0 01", "7E8 06 41 20 90 15 B0 15"],
    bytes.fromhex("0140"): ["7EA 06 41 40 44 CC 00 21", "7E8 06 41 40 7A 1C 80 00"],
}


def scan(channel: str, *argv: str, timeout: str = "0.2") -> int:
    return main([*argv, "-i", "virtual", "-c", channel, "--timeout", timeout])


def test_info_shows_both_ecus_with_their_names(channel, replay, capsys) -> None:
    replay(JAGUAR)
    assert scan(channel, "info") == ExitCode.OK
    out = capsys.readouterr().out
    assert "ECU 0x7E8 (requests on 0x7E0)  ECM-EngineControl" in out
    assert "ECU 0x7E9 (requests on 0x7E1)  TCM-TransmisCtrl" in out


def test_info_json_two_ecus_answer_the_same_functional_request(channel, replay, capsys) -> None:
    replay(HYBRID)
    assert scan(channel, "info", "--json") == ExitCode.OK
    found = {e["ecu_id"]: e["supported_pids"] for e in json.loads(capsys.readouterr().out)["ecus"]}
    assert sorted(found) == ["0x7E8", "0x7EA"]
    # Each ECU's own bitmaps, followed physically: 41 20 then 41 40 of that ECU.
    assert found["0x7EA"][:4] == ["01", "04", "05", "0B"]  # 98 3A ...
    assert "21" in found["0x7EA"] and "42" in found["0x7EA"]
    assert found["0x7E8"][:3] == ["01", "03", "04"] and "21" in found["0x7E8"]


def test_info_vin_and_status_of_recorded_car(channel, replay, capsys) -> None:
    replay(VW)
    assert scan(channel, "info") == ExitCode.OK
    out = capsys.readouterr().out
    assert "VIN             WVWAA7AJ1CW290753" in out
    assert "supported PIDs  01 03 04 05 06 07 0B 0C" in out


def test_dtc_recorded_p0128(channel, replay, capsys) -> None:
    replay(VW)
    assert scan(channel, "dtc", "--json") == ExitCode.OK
    (ecu,) = json.loads(capsys.readouterr().out)["ecus"]
    assert ecu["dtcs"]["confirmed"] == [
        {
            "code": "P0128",
            "description": "Coolant Thermostat (Coolant Temperature Below Thermostat "
            "Regulating Temperature)",
        }
    ]
    assert "pending" not in ecu["dtcs"]  # this car stays silent to 07 and 0A


def test_dtc_text_of_a_car_without_dtcs(channel, replay, capsys) -> None:
    replay(CAR)
    assert scan(channel, "dtc") == ExitCode.OK
    out = capsys.readouterr().out
    assert "status     MIL off, 0 confirmed DTC(s), spark ignition" in out
    assert "confirmed  none" in out and "pending    none" in out
    assert "permanent  (no answer)" in out


def test_monitors_of_recorded_car(channel, replay, capsys) -> None:
    replay(CAR)
    assert scan(channel, "monitors", "--json") == ExitCode.OK
    (ecu,) = json.loads(capsys.readouterr().out)["ecus"]
    tests = {(t["mid"], t["tid"]): t for t in ecu["tests"]}
    egr = tests[(0x31, 0xBD)]
    assert (egr["monitor"], egr["value"], egr["minimum"], egr["maximum"], egr["unit"]) == (
        "EGR Monitor Bank 1",
        18.63,
        0.99,
        655.35,
        "kPa",
    )
    assert (0x21, 0xA9) in tests and (0xA1, 0x0B) in tests and (0xA1, 0x0C) in tests
    assert len(tests) == 6


def test_freeze_refused_is_shown_by_meaning_and_exit_code(channel, replay, capsys) -> None:
    replay(CAR)
    assert scan(channel, "freeze", "--ecu", "7E0") == ExitCode.NEGATIVE_RESPONSE
    out = capsys.readouterr().out
    assert "refused: freeze frame data (02 02 00): sub-function not supported" in out
    assert "7F" not in out


def test_live_lines_when_not_a_terminal(channel, replay, capsys) -> None:
    replay(CAR)
    assert scan(channel, "live", "--count", "2", "--rate", "20") == ExitCode.OK
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 8
    values = [line.split(" ", 2)[1:] for line in lines[:4]]
    assert values == [
        ["7E8", "INTAKE_PRESSURE 38 kPa"],
        ["7E8", "RPM 1303.75 rpm"],
        ["7E8", "INTAKE_TEMP 17 degC"],
        ["7E8", "THROTTLE_POS 16.86 %"],
    ]


def test_live_json_lines_of_named_and_numbered_pids(channel, replay, capsys) -> None:
    replay(CAR)
    assert scan(channel, "live", "rpm", "0B", "--count", "1", "--json") == ExitCode.OK
    (sample,) = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    values = {v["name"]: v["value"] for v in sample["ecus"][0]["values"]}
    assert values == {"RPM": 1303.75, "INTAKE_PRESSURE": 38}


def test_live_unsupported_pid_said_as_such(channel, replay, capsys) -> None:
    replay(CAR)
    # 41 00 BE 3F A8 13: PID 0x0A (fuel pressure) is not supported.
    assert scan(channel, "live", "FUEL_PRESSURE", "--count", "1") == ExitCode.NO_ANSWER
    assert "no ECU supports FUEL_PRESSURE (0x0A)" in capsys.readouterr().err


def test_in_place_table_rewrites_its_lines() -> None:
    stream = io.StringIO()
    table = InPlaceTable(stream)
    table.show(["a", "b"])
    table.show(["c", "d"])
    assert stream.getvalue() == "\x1b[2Ka\n\x1b[2Kb\n\x1b[2F\x1b[2Kc\n\x1b[2Kd\n"


def test_no_answer_names_the_bus(channel, capsys) -> None:
    assert scan(channel, "dtc") == ExitCode.NO_ANSWER
    err = capsys.readouterr().err
    assert f"no answer to modes 03/07/0A from any ECU on Virtual bus channel {channel}" in err


def test_clear_needs_confirmation(channel, replay, capsys, monkeypatch) -> None:
    ecu = replay({b"\x04": ["7E8 01 44"]})
    monkeypatch.setattr("sys.stdin", io.StringIO("y\n"))  # not a terminal
    assert scan(channel, "clear") == ExitCode.ABORTED
    assert "clear needs --yes" in capsys.readouterr().err
    assert not ecu.requests
    assert scan(channel, "clear", "--yes") == ExitCode.OK
    assert "ECU 0x7E8 (requests on 0x7E0): cleared" in capsys.readouterr().out
    assert bytes(ecu.requests[-1].data[:2]) == b"\x01\x04"


def test_bad_options_are_named(channel, capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        scan(channel, "live", "boost")
    assert exc.value.code == ExitCode.USAGE
    assert "unknown PID 'boost'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        scan(channel, "dtc", timeout="-1")
    assert "--timeout" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        scan(channel, "freeze", "--ecu", "123")
    assert "7E8-7EF" in capsys.readouterr().err


def test_unavailable_bus_exit_code(capsys) -> None:
    code = main(["info", "-i", "socketcan", "-c", "nosuchcan0", "--timeout", "0.05"])
    assert code == ExitCode.BUS_ERROR
    assert "cannot open the CAN bus" in capsys.readouterr().err


def test_sniff_decodes_the_simulator_frames_with_the_dbc(channel, capsys) -> None:
    codec = FrameCodec(load_engine_database())
    bus = can.Bus(interface="virtual", channel=channel)
    broadcaster = SensorBroadcaster(bus, EngineSimulation(), codec=codec, speed=5.0)
    fault_frame = codec.encode(
        "FdiFaultStatus",
        {
            "MilStatus": 1,
            "DtcStatus": 2,
            "ActiveDtc": 0x0401,
            "FaultType": 2,
            "ClassifierState": 6,
            "UnknownInput": 0,
            "SensorCommLost": 0,
            "FaultSize": 50.0,
            "FaultCount": 1,
            "FaultIndex": 0,
        },
        counter=3,
    )

    def traffic() -> None:
        bus.send(can.Message(arbitration_id=0x3D0, data=fault_frame, is_extended_id=False))
        bad = bytearray(fault_frame)
        bad[0] ^= 0xFF
        bus.send(can.Message(arbitration_id=0x3D0, data=bad, is_extended_id=False))
        bus.send(
            can.Message(
                arbitration_id=0x7DF, data=b"\x02\x01\x0c" + b"\xaa" * 5, is_extended_id=False
            )
        )
        broadcaster.start(duration_s=1.0)

    timer = threading.Timer(0.3, traffic)
    timer.start()
    try:
        code = main(["sniff", "-i", "virtual", "-c", channel, "--count", "12", "--duration", "5"])
    finally:
        timer.join()
        broadcaster.stop()
        bus.shutdown()
    assert code == ExitCode.OK
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 12
    assert "FdiFaultStatus  MilStatus=On  DtcStatus=Confirmed  ActiveDtc=P0401" in lines[0]
    assert "ClassifierState=EGR stuck 50% closed" in lines[0] and "FaultSize=50 %" in lines[0]
    assert "BAD FRAME: FdiFaultStatus (0x3D0): checksum" in lines[1]
    assert "OBD request (functional)  [single frame, 2 bytes]  02 01 0C AA" in lines[2]
    speed = [line for line in lines if "EngineSpeedThrottle" in line]
    assert speed and all("EngineSpeed=" in line and " rpm" in line for line in speed)
    assert any("IntakeManifold  ManifoldPressure=" in line for line in lines)
    assert not any("BAD FRAME" in line for line in lines[3:])


def test_sniff_json_and_silent_bus(channel, capsys) -> None:
    assert main(["sniff", "-i", "virtual", "-c", channel, "--timeout", "0.2"]) == 3
    assert f"no traffic on Virtual bus channel {channel}" in capsys.readouterr().err
    bus = can.Bus(interface="virtual", channel=channel)
    timer = threading.Timer(
        0.3,
        bus.send,
        [
            can.Message(
                arbitration_id=0x7E8, data=bytes.fromhex("03410B26AAAAAAAA"), is_extended_id=False
            )
        ],
    )
    timer.start()
    try:
        code = main(["sniff", "-i", "virtual", "-c", channel, "--json", "--timeout", "1"])
    finally:
        timer.join()
        bus.shutdown()
    assert code == ExitCode.OK
    (frame,) = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert frame == {
        "t": 0.0,
        "id": "7E8",
        "name": "OBD response from 0x7E8",
        "isotp": "single frame, 3 bytes",
        "data": "03 41 0B 26 AA AA AA AA",
    }


def test_dtc_unknown_code_shown_alone(channel, replay, capsys) -> None:
    # Two DTCs, one outside the description table (P3FFF is manufacturer-controlled).
    replay({b"\x03": ["7E8 06 43 02 01 28 3F FF"]})
    assert scan(channel, "dtc", "--no-details") == ExitCode.OK
    lines = capsys.readouterr().out.splitlines()
    assert "  confirmed  P0128  Coolant Thermostat" in lines[2]
    assert lines[3] == "  confirmed  P3FFF"
