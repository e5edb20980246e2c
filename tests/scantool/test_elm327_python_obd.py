"""python-OBD, unmodified, through ``obd-scan elm327`` to the real diagnostic service.

The engine simulator, the service and the bridge share one python-can ``virtual`` bus in
this process, each with its own bus object; python-OBD opens the bridge's pseudo-terminal
(as a USB adapter) and its TCP port (as a WiFi adapter, through pyserial's ``socket://``
URL), and speaks the ELM327 protocol to it. A manifold pressure sensor reads 20 % over from
t = 2 s: the service's DTC is P0106. The tests run in file order, ``CLEAR_DTC`` last.
"""

from __future__ import annotations

import threading
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import can
import obd
import pytest
from obd import OBDCommand, OBDStatus
from obd.decoders import parse_dtc
from obd.protocols import ECU

from scantool.cli import main
from scantool.elm327.bus_sender import BusSender
from scantool.elm327.interpreter import Elm327
from scantool.elm327.serve import PtyPort, TcpPort
from service.runtime import Service
from tests.scantool.live_system import live_system

# python-OBD's FREEZE_DTC is mode 01 PID 02, which J1979 ECUs on CAN (this service too) do
# not serve; the DTC that stored freeze frame 0 is mode 02 PID 02 frame 0. python-OBD's own
# mode 02 commands omit the frame byte, so it is asked with a python-OBD custom command.
FREEZE_FRAME_0_DTC = OBDCommand(
    "FREEZE_FRAME_0_DTC",
    "DTC that stored freeze frame 0",
    b"020200",
    5,
    lambda messages: parse_dtc(messages[0].data[3:5]),
    ECU.ENGINE,
    True,
)


@dataclass
class System:
    channel: str
    service: Service
    sender: BusSender
    pty: PtyPort
    tcp: TcpPort


@pytest.fixture(scope="module")
def system(tmp_path_factory: pytest.TempPathFactory) -> Iterator[System]:
    with live_system(tmp_path_factory.mktemp("fdi-state"), "elm-e2e") as running:
        bridge_bus = can.Bus(interface="virtual", channel=running.channel)
        sender = BusSender(bridge_bus)
        pty = PtyPort(Elm327(sender)).start()
        tcp = TcpPort(lambda: Elm327(sender), "127.0.0.1", 0).start()
        try:
            yield System(running.channel, running.service, sender, pty, tcp)
        finally:
            tcp.stop()
            pty.stop()
            sender.close()
            bridge_bus.shutdown()


@pytest.fixture(scope="module")
def connection(system: System) -> Iterator[obd.OBD]:
    conn = obd.OBD(portstr=system.pty.path, fast=False)
    try:
        yield conn
    finally:
        conn.close()


def test_connects_with_protocol_6(connection: obd.OBD, system: System) -> None:
    assert connection.status() == OBDStatus.CAR_CONNECTED
    assert connection.port_name() == system.pty.path
    assert connection.protocol_id() == "6"
    assert connection.protocol_name() == "ISO 15765-4 (CAN 11/500)"
    for command in (obd.commands.RPM, obd.commands.INTAKE_PRESSURE, obd.commands.VIN):
        assert connection.supports(command), command


def test_live_values_equal_the_service(connection: obd.OBD, system: System) -> None:
    rpm = connection.query(obd.commands.RPM)
    pressure = connection.query(obd.commands.INTAKE_PRESSURE)
    intake = connection.query(obd.commands.INTAKE_TEMP)
    live = system.service.live_values()
    # Mode 01 resolution: 0.25 rpm, 1 kPa, 1 degC; the engine moves a little between reads.
    assert rpm.value.to("rpm").magnitude == pytest.approx(live.engine_speed_krpm * 1000, abs=20)
    assert pressure.value.to("kPa").magnitude == pytest.approx(
        live.manifold_pressure_bar * 100, abs=1.5
    )
    assert intake.value.to("degC").magnitude == pytest.approx(
        live.manifold_temperature_k - 273.15, abs=1.5
    )


def test_status_mil_and_dtc_count(connection: obd.OBD) -> None:
    status = connection.query(obd.commands.STATUS).value
    assert status.MIL is True
    assert status.DTC_count == 1
    assert status.ignition_type == "spark"


def test_get_dtc_is_the_service_fault(connection: obd.OBD) -> None:
    codes = connection.query(obd.commands.GET_DTC).value
    assert [code for code, _ in codes] == ["P0106"]
    assert "Manifold Absolute Pressure" in codes[0][1]


def test_freeze_frame_dtc(connection: obd.OBD) -> None:
    code, description = connection.query(FREEZE_FRAME_0_DTC, force=True).value
    assert code == "P0106" and "Manifold Absolute Pressure" in description
    # mode 01 PID 02, the same DTC: listed in the PID 00 bitmap, python-OBD's FREEZE_DTC
    # (which it decodes as the raw string of the message)
    assert connection.supports(obd.commands.FREEZE_DTC)
    response = connection.query(obd.commands.FREEZE_DTC)
    assert bytes(response.messages[0].data) == b"\x41\x02\x01\x06", response.value


def _vin_of(response: obd.OBDResponse) -> bytes:
    """The 17 VIN bytes python-OBD reassembled (``49 02 01`` + VIN). Its decoded value
    strips 0, 1, 2, x and backslash from both ends (python-OBD pull request #276), which cuts
    this service's VIN ``...000000001`` short; the bytes show what the bridge delivered."""
    data = bytes(response.messages[0].data)
    assert data[:3] == b"\x49\x02\x01"
    return data[3:20]


def test_vin(connection: obd.OBD, system: System) -> None:
    response = connection.query(obd.commands.VIN)
    vin = system.service.identity.vin.encode()
    assert _vin_of(response) == vin
    assert response.value == vin.strip(b"012x\\")  # python-OBD's own decoding


def test_fast_mode_response_counts(system: System) -> None:
    """python-OBD's default fast mode appends response counts and repeats by a lone CR.

    On a second adapter: a client's close resets the chip (ATZ) under any other client."""
    pty = PtyPort(Elm327(system.sender)).start()
    conn = obd.OBD(portstr=pty.path, protocol="6")
    try:
        assert conn.protocol_id() == "6"
        for _ in range(3):
            assert _vin_of(conn.query(obd.commands.VIN)) == system.service.identity.vin.encode()
            assert conn.query(obd.commands.STATUS).value.DTC_count == 1
    finally:
        conn.close()
        pty.stop()


def test_through_tcp(system: System) -> None:
    conn = obd.OBD(portstr=system.tcp.url)
    try:
        assert conn.status() == OBDStatus.CAR_CONNECTED
        assert conn.protocol_id() == "6"
        assert [code for code, _ in conn.query(obd.commands.GET_DTC).value] == ["P0106"]
        assert conn.query(obd.commands.STATUS).value.MIL is True
        assert _vin_of(conn.query(obd.commands.VIN)) == system.service.identity.vin.encode()
        assert conn.query(obd.commands.RPM).value.magnitude > 500
    finally:
        conn.close()


def test_cli_serves_a_pty_and_tcp(system: System, tmp_path: Path, capsys) -> None:
    link = tmp_path / "elm327"
    argv = ["elm327", "-i", "virtual", "-c", system.channel, "--port", "0", "--link", str(link)]
    result: list[int] = []
    thread = threading.Thread(target=lambda: result.append(main([*argv, "--duration", "8"])))
    thread.start()
    try:
        for _ in range(100):
            if link.is_symlink():
                break
            threading.Event().wait(0.05)
        conn = obd.OBD(portstr=str(link.resolve()))
        try:
            assert [code for code, _ in conn.query(obd.commands.GET_DTC).value] == ["P0106"]
        finally:
            conn.close()
    finally:
        thread.join()
    out = capsys.readouterr().out
    assert "ELM327 on /dev/pts/" in out and "ELM327 on socket://127.0.0.1:" in out
    assert result == [0]


def test_clear_dtc_last(connection: obd.OBD) -> None:
    connection.query(obd.commands.CLEAR_DTC)
    assert connection.query(obd.commands.GET_DTC).value == []
    status = connection.query(obd.commands.STATUS).value
    assert status.MIL is False and status.DTC_count == 0


# The closed bus stops python-can's notifier thread (and can-isotp's) with an exception.
@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")
def test_no_answer_is_no_data_and_a_dead_bus_is_can_error() -> None:
    bus = can.Bus(interface="virtual", channel=f"elm-dead-{uuid.uuid4().hex[:8]}")
    sender = BusSender(bus)
    try:
        elm = Elm327(sender)
        assert elm.receive(b"ATE0\rATTP6\r0100\r").endswith(b"NO DATA\r\r>")  # nobody there
        bus.shutdown()  # the notifier's thread stops on the closed bus
        for _ in range(50):
            if elm.receive(b"0100\r") == b"CAN ERROR\r\r>":
                break
            threading.Event().wait(0.05)
        else:
            pytest.fail("a closed bus did not give CAN ERROR")
    finally:
        sender.close()


def test_cli_refuses_to_replace_a_file_with_its_link(tmp_path: Path, capsys) -> None:
    existing = tmp_path / "notes.txt"
    existing.write_text("keep me")
    code = main(["elm327", "-i", "virtual", "--no-tcp", "--link", str(existing)])
    assert code == 1
    assert existing.read_text() == "keep me"
    assert f"--link {existing}: " in capsys.readouterr().err
