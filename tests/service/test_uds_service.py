"""UDS end to end: udsoncan, unmodified, as the tester over can-isotp against the real
service (the shipped model, a DTC memory in a temporary state directory) fed by the real
engine simulation, all on one python-can ``virtual`` channel, each part its own bus object.

The engine's manifold pressure sensor reads 20 % over from t = 11 s (after the front end's
learning phase): P0106 is confirmed by t = 18 s. The DID codecs here are written from
docs/uds.md, not taken from dbc/uds.py, so that the layouts are checked, not only round-tripped.
Tests run in file order on one system; the clear and the reset come last.
"""

from __future__ import annotations

import hashlib
import hmac
import math
import struct
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import can
import isotp
import pytest
import udsoncan
from udsoncan.client import Client
from udsoncan.connections import PythonIsoTpConnection
from udsoncan.exceptions import NegativeResponseException
from udsoncan.services import ECUReset, ReadDTCInformation

from service.diagnostics.memory import MONITORED_DTCS
from service.runtime import Service
from service.settings import load_settings
from service.uds.endpoint import SECURITY_STATE_FILE
from simulator.broadcast import SensorBroadcaster
from simulator.faults import parse_fault
from simulator.simulation import EngineSimulation

SECRET = "uds-test-secret-not-for-deployment"
FAULT = "pressure-sensor:1.2@11"
RUN_S = 18.0
P0106 = 0x010664  # J2012 01 06, failure type 0x64 (signal plausibility failure)


class Scaled(udsoncan.DidCodec):
    """A big-endian number (struct format) times ``scale``."""

    def __init__(self, fmt: str, scale: float = 1) -> None:
        self.fmt, self.scale = fmt, scale

    def encode(self, *args: object, **kwargs: object) -> bytes:
        raise NotImplementedError

    def decode(self, data: bytes) -> float:
        return struct.unpack(self.fmt, data)[0] * self.scale

    def __len__(self) -> int:
        return struct.calcsize(self.fmt)


class Raw(udsoncan.DidCodec):
    def __init__(self, length: int) -> None:
        self.length = length

    def encode(self, *args: object, **kwargs: object) -> bytes:
        raise NotImplementedError

    def decode(self, data: bytes) -> bytes:
        return bytes(data)

    def __len__(self) -> int:
        return self.length


DIDS = {
    0xF186: Scaled(">B"),
    0xF190: udsoncan.AsciiCodec(17),
    0xF195: udsoncan.AsciiCodec(16),
    0xF197: udsoncan.AsciiCodec(20),
    0xF1F0: Raw(32),
    0x0100: Scaled(">H", 0.01),  # kPa
    0x0101: Scaled(">H", 0.01),  # K
    0x0102: Scaled(">H", 0.25),  # rpm
    0x0103: Scaled(">H", 0.01),  # deg
    **{0x0110 + i: Scaled(">h", 0.01) for i in range(4)},  # residuals, %
    **{0x0120 + i: Scaled(">h", 0.01) for i in range(4)},  # trims, %
    0x0130: Scaled(">B"),
    0x0131: Scaled(">B"),
    0x0132: Scaled(">h", 0.01),  # %
}


def key_of(seed: bytes) -> bytes:
    return hmac.new(SECRET.encode(), seed, hashlib.sha256).digest()[:8]


@dataclass
class System:
    channel: str
    service: Service
    state_dir: Path


@pytest.fixture(scope="module")
def system(tmp_path_factory: pytest.TempPathFactory) -> Iterator[System]:
    state_dir = tmp_path_factory.mktemp("uds-state")
    channel = f"uds-{uuid.uuid4().hex[:8]}"
    engine_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    service_bus = can.Bus(interface="virtual", channel=channel)
    settings = load_settings(
        state_dir=state_dir,
        watchdog_timeout_s=0.0,  # simulated time in one burst: no wall-clock watchdog
        uds_security_secret=SECRET,
        uds_security_max_attempts=3,
        uds_security_delay_s=1.0,
    )
    service = Service(service_bus, settings)
    simulation = EngineSimulation(faults=[parse_fault(FAULT)], noise_fraction=0.0)
    broadcaster = SensorBroadcaster(engine_bus, simulation, speed=math.inf)
    service.start()
    try:
        broadcaster.run_until(RUN_S)
        assert service.wait_for_sample(RUN_S - 0.5, timeout_s=30.0)
        yield System(channel, service, state_dir)
    finally:
        service.stop()
        engine_bus.shutdown()
        service_bus.shutdown()


@pytest.fixture
def client(system: System) -> Iterator[Client]:
    """udsoncan's Client over a can-isotp stack on the physical pair 0x7E0/0x7E8."""
    bus = can.Bus(interface="virtual", channel=system.channel)
    notifier = can.Notifier(bus, [], timeout=0.05)
    stack = isotp.NotifierBasedCanStack(
        bus,
        notifier,
        address=isotp.Address(isotp.AddressingMode.Normal_11bits, txid=0x7E0, rxid=0x7E8),
        params={"tx_data_min_length": 8, "tx_padding": 0xAA, "blocking_send": True},
    )
    config = dict(udsoncan.configs.default_client_config)
    config.update(
        data_identifiers=DIDS,
        security_algo=lambda level, seed, params: key_of(seed),
        # the service answers in about 2 ms; a loaded CI machine needs more than P2 = 50 ms
        use_server_timing=False,
        p2_timeout=1.0,
        request_timeout=8.0,
        extended_data_size=2,
    )
    try:
        with Client(PythonIsoTpConnection(stack), config=config) as uds:
            yield uds
    finally:
        notifier.stop()
        bus.shutdown()


def test_session_control_gives_p2_and_p2_star(client: Client) -> None:
    response = client.change_session(0x03)
    assert response.service_data.p2_server_max == pytest.approx(0.050)
    assert response.service_data.p2_star_server_max == pytest.approx(5.0)
    assert client.read_data_by_identifier_first(0xF186) == 0x03
    client.tester_present()
    with client.suppress_positive_response:
        client.tester_present()  # no answer, and none expected
    client.change_session(0x01)
    assert client.read_data_by_identifier_first(0xF186) == 0x01


def test_identification_dids(system: System, client: Client) -> None:
    values = client.read_data_by_identifier([0xF190, 0xF197, 0xF195, 0xF1F0]).service_data.values
    assert values[0xF190] == system.service.identity.vin
    assert values[0xF197].rstrip("\0") == system.service.identity.ecu_name
    assert values[0xF195].rstrip("\0") == system.service.uds.view().software_version
    assert values[0xF1F0].hex() == system.service.classifier.provenance["base_sha256"]


def test_live_data_in_one_request(system: System, client: Client) -> None:
    dids = [0x0100, 0x0101, 0x0102, 0x0103, 0x0110, 0x0111, 0x0112, 0x0113]
    dids += [0x0120, 0x0121, 0x0122, 0x0123, 0x0130, 0x0131, 0x0132]
    values = client.read_data_by_identifier(dids).service_data.values
    live = system.service.live_values()
    assert values[0x0100] == pytest.approx(live.manifold_pressure_bar * 100, abs=0.01)
    assert values[0x0101] == pytest.approx(live.manifold_temperature_k, abs=0.01)
    assert values[0x0102] == pytest.approx(live.engine_speed_krpm * 1000, abs=0.25)
    assert values[0x0103] == pytest.approx(live.throttle_deg, abs=0.01)
    step = system.service.recorder.last_step
    for i in range(4):
        assert values[0x0110 + i] == pytest.approx(100 * step.residuals[i], abs=0.01)
        assert values[0x0120 + i] == pytest.approx(
            100 * system.service.diagnosis.trims.trims[i], abs=0.01
        )
    assert values[0x0130] == 13  # Table 1: pressure sensor 20 % over
    assert values[0x0131] == 4  # FaultType: manifold pressure sensor
    assert values[0x0132] == pytest.approx(20.0, abs=5.0)


def _raw(client: Client, hex_request: str) -> bytes:
    client.conn.send(bytes.fromhex(hex_request))
    return client.conn.wait_frame(timeout=2.0, exception=True)


def test_unknown_did_and_bad_length(client: Client) -> None:
    # raw requests: udsoncan refuses to send what its configuration does not define
    assert _raw(client, "22 12 34") == bytes.fromhex("7F 22 31")
    assert _raw(client, "22 F1") == bytes.fromhex("7F 22 13")
    assert _raw(client, "31 01 02 00") == bytes.fromhex("7F 31 7E")


def test_read_dtc_information(system: System, client: Client) -> None:
    count = client.get_number_of_dtc_by_status_mask(0x08).service_data
    assert count.dtc_count == 1 and count.dtc_format == 0x04
    assert count.status_availability.get_byte_as_int() == 0xFF
    (dtc,) = client.get_dtc_by_status_mask(0x08).service_data.dtcs
    assert dtc.id == P0106
    status = dtc.status
    assert status.confirmed and status.pending and status.warning_indicator_requested
    assert status.test_failed and status.test_failed_this_operation_cycle
    assert status.test_failed_since_last_clear
    assert not status.test_not_completed_since_last_clear
    assert not status.test_not_completed_this_operation_cycle
    supported = client.get_supported_dtc().service_data.dtcs
    assert len(supported) == len(MONITORED_DTCS) and P0106 in {d.id for d in supported}
    assert client.get_dtc_fault_counter().service_data.dtcs == []  # P0106 detected: +127
    (ident,) = client.get_dtc_snapshot_identification().service_data.dtcs
    assert ident.id == P0106 and ident.snapshots == [0x01]


def test_freeze_frame_snapshot(system: System, client: Client) -> None:
    (dtc,) = client.get_dtc_snapshot_by_dtc_number(P0106, record_number=0xFF).service_data.dtcs
    frozen = {s.did: s.data for s in dtc.snapshots}
    assert set(frozen) == {0x0100, 0x0101, 0x0102, 0x0103, 0x0132}
    frame = system.service.memory.freeze_frame
    assert frame is not None and str(frame.dtc) == "P0106"
    assert frozen[0x0100] == pytest.approx(frame.live.manifold_pressure_bar * 100, abs=0.01)
    assert frozen[0x0102] == pytest.approx(frame.live.engine_speed_krpm * 1000, abs=0.25)
    assert frozen[0x0132] == pytest.approx(frame.fault_size_percent, abs=0.01)


def test_extended_data(system: System, client: Client) -> None:
    (dtc,) = client.get_dtc_extended_data_by_dtc_number(P0106, 0xFF).service_data.dtcs
    records = {r.record_number: r.raw_data for r in dtc.extended_data}
    assert set(records) == {0x01, 0x02, 0x03}
    assert int.from_bytes(records[0x01], "big") == 1  # occurrences
    assert int.from_bytes(records[0x02], "big") == 0  # aging: no passing run since
    size = int.from_bytes(records[0x03], "big", signed=True) / 100
    assert size == pytest.approx(20.0, abs=5.0)


def test_routine_needs_extended_session_and_security(system: System, client: Client) -> None:
    with pytest.raises(NegativeResponseException) as refused:
        client.start_routine(0x0200)
    assert refused.value.response.code == 0x7E  # default session
    client.change_session(0x03)
    with pytest.raises(NegativeResponseException) as refused:
        client.start_routine(0x0200)
    assert refused.value.response.code == 0x33
    client.unlock_security_access(0x01)
    learnt = system.service.diagnosis.trims.trims.copy()
    assert any(learnt != 0)
    response = client.start_routine(0x0200)
    assert response.service_data.routine_id_echo == 0x0200
    assert bool(system.service.diagnosis.trims.learning)  # a new learning phase
    result = client.get_routine_result(0x0200)
    assert result.service_data.routine_status_record == b"\x01"  # learning
    client.change_session(0x01)


def test_invalid_keys_lock_out_and_persist(system: System, client: Client) -> None:
    client.change_session(0x03)
    codes = []
    for _ in range(3):
        seed = client.request_seed(0x01).service_data.seed
        assert len(seed) == 8
        with pytest.raises(NegativeResponseException) as refused:
            client.send_key(0x02, bytes(8))
        codes.append(refused.value.response.code)
    assert codes == [0x35, 0x35, 0x36]
    with pytest.raises(NegativeResponseException) as refused:
        client.request_seed(0x01)
    assert refused.value.response.code == 0x37
    saved = (system.state_dir / SECURITY_STATE_FILE).read_text()
    assert '"failed_attempts": 3' in saved
    time.sleep(1.1)  # the configured delay
    client.unlock_security_access(0x01)
    assert '"failed_attempts": 0' in (system.state_dir / SECURITY_STATE_FILE).read_text()
    client.change_session(0x01)


# --- the second, independent decoder: scapy's UDS layer on the same answers ---------------


def _scapy(client: Client, hex_request: str):  # noqa: ANN202 (a scapy packet)
    from scapy.contrib.automotive.uds import UDS

    return UDS(_raw(client, hex_request))


def _code(record) -> tuple[str, int, int]:  # noqa: ANN001
    """(J2012 code, failure-type byte, status) of scapy's DTC and status record."""
    dtc = record.dtc
    code = f"{'PCBU'[dtc.system]}{dtc.type}{dtc.numeric_value_code:03X}"
    return code, dtc.additional_information_code, int(record.status)


def test_scapy_decodes_session_and_identification(system: System, client: Client) -> None:
    from scapy.contrib.automotive.uds import UDS_DSCPR, UDS_RDBIPR, UDS_TPPR

    answer = _scapy(client, "10 03")
    assert answer[UDS_DSCPR].diagnosticSessionType == 0x03
    assert answer[UDS_DSCPR].sessionParameterRecord == bytes.fromhex("0032 01F4")
    assert _scapy(client, "3E 00")[UDS_TPPR].zeroSubFunction == 0
    answer = _scapy(client, "22 F1 90")
    assert answer[UDS_RDBIPR].dataIdentifier == 0xF190
    assert bytes(answer[UDS_RDBIPR].payload) == system.service.identity.vin.encode()
    _scapy(client, "10 01")


def test_scapy_decodes_dtc_information(system: System, client: Client) -> None:
    from scapy.contrib.automotive.uds import UDS_NR, UDS_RDTCIPR

    answer = _scapy(client, "19 01 08")[UDS_RDTCIPR]
    assert (answer.DTCFormatIdentifier, answer.DTCCount) == (4, 1)
    assert int(answer.DTCStatusAvailabilityMask) == 0xFF
    (record,) = _scapy(client, "19 02 08")[UDS_RDTCIPR].DTCAndStatusRecord
    assert _code(record) == ("P0106", 0x64, 0xAF)
    records = _scapy(client, "19 0A")[UDS_RDTCIPR].DTCAndStatusRecord
    codes = {_code(r)[0]: _code(r)[1:] for r in records}
    assert codes == {
        "P2279": (0x7A, 0x00),  # ran and passed
        "P0401": (0x92, 0x00),
        "P0106": (0x64, 0xAF),
        "P0111": (0x64, 0x00),
        "U0100": (0x87, 0x00),  # the frames came on every sample: passed
        "P1110": (0x00, codes["P1110"][1]),
        "P1111": (0x00, 0x00),  # the two-fault / unknown test explained the samples: passed
        # the simulator's Ambient frame: its sensors' checks ran and passed, but the
        # cold-soak check (P0071), which needs 6 h off before the cycle
        "P2226": (0x29, 0x00),
        "P2227": (0x64, codes["P2227"][1]),  # needs an engine-off or WOT reference
        "P2228": (0x16, 0x00),
        "P2229": (0x17, 0x00),
        "P2230": (0x2F, 0x00),
        "P0070": (0x29, 0x00),
        "P0071": (0x64, 0x50),
        "P0072": (0x16, 0x00),
        "P0073": (0x17, 0x00),
        "P0074": (0x2F, 0x00),
        "P0068": (0x64, 0x50),  # runs only with engine_load "vehicle": never completed
    }
    snapshot = _scapy(client, "19 04 01 06 64 FF")[UDS_RDTCIPR].snapshotRecord[0]
    assert _code(snapshot.dtcAndStatus) == ("P0106", 0x64, 0xAF)
    (frame,) = snapshot.snapshots
    assert (frame.record_number, frame.record_number_of_identifiers) == (1, 5)
    data = b"".join(bytes(part) for part in frame.snapshotData)
    assert [data[i : i + 2].hex() for i in range(0, 20, 4)] == [
        "0100", "0101", "0102", "0103", "0132"
    ]  # fmt: skip
    refused = _scapy(client, "19 04 12 34 56 01")[UDS_NR]
    assert (refused.requestServiceId, refused.negativeResponseCode) == (0x19, 0x31)


def test_clear_is_mode_04(system: System, client: Client) -> None:
    with pytest.raises(NegativeResponseException) as refused:
        client.clear_dtc(0x123456)
    assert refused.value.response.code == 0x31
    client.clear_dtc(0xFFFFFF)
    memory = system.service.memory
    assert memory.confirmed_dtcs() == [] and memory.freeze_frame is None
    assert [str(d) for d in memory.permanent_dtcs()] == ["P0106"]  # as after mode 04
    dtcs = client.get_supported_dtc().service_data.dtcs
    assert {d.status.get_byte_as_int() for d in dtcs} == {0x50}
    assert client.get_dtc_by_status_mask(0x08).service_data.dtcs == []  # none confirmed
    assert len(client.get_dtc_by_status_mask(0x50).service_data.dtcs) == len(MONITORED_DTCS)


def test_ecu_reset_answers_pending_while_it_saves(system: System, client: Client) -> None:
    service = system.service
    write_json = service.store.write_json

    def slow_write(name: str, data: object) -> Path:
        time.sleep(0.2)  # a slow flash: longer than P2
        return write_json(name, data)

    client.change_session(0x03)
    seen: list[bytes] = []
    reader = can.Bus(interface="virtual", channel=system.channel)
    notifier = can.Notifier(
        reader, [lambda m: seen.append(bytes(m.data)) if m.arbitration_id == 0x7E8 else None]
    )
    service.store.write_json = slow_write  # type: ignore[method-assign]
    try:
        response = client.ecu_reset(ECUReset.ResetType.softReset)
    finally:
        service.store.write_json = write_json  # type: ignore[method-assign]
        notifier.stop()
        reader.shutdown()
    # NRC 0x78 first (udsoncan waited P2* for the answer), then the positive answer
    assert seen[:2] == [
        bytes.fromhex("03 7F 11 78 AA AA AA AA"),
        bytes.fromhex("02 51 03") + b"\xaa" * 5,
    ]
    assert response.service_data.reset_type_echo == 0x03
    deadline = time.monotonic() + 2.0
    while service.uds.session.current != 0x01 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert client.read_data_by_identifier_first(0xF186) == 0x01  # after the reset: default


def test_obd_still_answers_and_functional_uds_is_ignored(system: System) -> None:
    from scantool.client import ObdClient

    bus = can.Bus(interface="virtual", channel=system.channel)
    try:
        with ObdClient(bus, timeout=0.5) as obd:
            (answer,) = obd.request(b"\x01\x0c", ecu=0x7E8)
            assert answer.payload[:2] == b"\x41\x0c"
            assert obd.request(b"\x22\xf1\x90") == []  # functional UDS: OBD-only, silent
            assert obd.request(b"\x19\x0a", ecu=0x7E8)[0].payload[:2] == b"\x59\x0a"
    finally:
        bus.shutdown()


def test_reported_subfunction_classes() -> None:
    # the sub-functions read above are the standard's numbers
    sub = ReadDTCInformation.Subfunction
    assert (sub.reportNumberOfDTCByStatusMask, sub.reportDTCByStatusMask) == (1, 2)
    assert (sub.reportDTCSnapshotIdentification, sub.reportDTCSnapshotRecordByDTCNumber) == (3, 4)
    assert (sub.reportDTCExtendedDataRecordByDTCNumber, sub.reportSupportedDTCs) == (6, 0x0A)
