"""The diagnostic service end to end, in one process on python-can ``virtual`` buses.

The real engine simulation broadcasts its frames with simulated time stamps
(``preserve_timestamps``) as fast as the host goes; the real service samples, classifies with
the shipped model, keeps its DTC memory in a temporary state directory and answers OBD-II
over can-isotp; the scan side is the project's ``ObdClient`` (can-isotp too). Each part has
its own bus object on one channel, as separate nodes would.
"""

from __future__ import annotations

import contextlib
import json
import math
import random
import uuid
from collections.abc import Iterator
from pathlib import Path

import can
import numpy as np
import pytest

from dbc import load_engine_database
from dbc.codec import FrameCodec, frame_checksum
from dbc.states import FaultFamily
from scantool.client import ObdClient
from scantool.monitors import decode_test_results
from service.assembly import ADAPTED_MODEL_FILE
from service.classifier.model_io import default_model_path, load_model, save_model
from service.diagnostics.fault_frame import CLASSIFIER_STATE_NOT_AVAILABLE, FaultType
from service.diagnostics.memory import DtcEventKind
from service.runtime import SampleReport, Service
from service.settings import load_settings
from service.state_store import DTC_MEMORY_FILE
from simulator.broadcast import SensorBroadcaster
from simulator.engines import production_batch
from simulator.faults import parse_fault
from simulator.params import EngineParameters
from simulator.simulation import EngineSimulation

CODEC = FrameCodec(load_engine_database())
ECU = 0x7E8
ONSET_S = 10.0
RUN_S = 30.0
PRESSURE_FAULT = "pressure-sensor:1.2@5"


class Rig:
    """Simulator + service on one virtual channel; ``run_until`` advances simulated time."""

    def __init__(
        self,
        state_dir: Path,
        faults: str = "",
        seed: int = 1,
        params: EngineParameters | None = None,
        **settings: object,
    ):
        self.channel = f"svc-{uuid.uuid4().hex[:10]}"
        self.engine_bus = can.Bus(
            interface="virtual", channel=self.channel, preserve_timestamps=True
        )
        self.service_bus = can.Bus(interface="virtual", channel=self.channel)
        # Simulated time runs in bursts here, so the wall-clock watchdog is off.
        options = {"state_dir": state_dir, "watchdog_timeout_s": 0.0, **settings}
        self.service = Service(self.service_bus, load_settings(**options))
        self.reports: list[SampleReport] = []
        self.service.add_observer(self.reports.append)
        simulation = EngineSimulation(
            params,
            faults=[parse_fault(f) for f in faults.split(",") if f],
            noise_fraction=0.02,
            seed=seed,
        )
        self.broadcaster = SensorBroadcaster(self.engine_bus, simulation, speed=math.inf)
        self.service.start()
        self.closed = False

    def run_until(self, t_s: float) -> None:
        self.broadcaster.run_until(t_s)
        assert self.service.wait_for_sample(math.floor(t_s / 0.5) * 0.5, timeout_s=30.0)

    def events(self, kind: DtcEventKind) -> list[tuple[float, str]]:
        return [(r.end_s, str(e.dtc)) for r in self.reports for e in r.events if e.kind is kind]

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        self.service.stop()
        self.engine_bus.shutdown()
        self.service_bus.shutdown()


@pytest.fixture
def rigs(tmp_path: Path) -> Iterator[list[Rig]]:
    made: list[Rig] = []
    yield made
    for rig in made:
        rig.close()


def make_rig(rigs: list[Rig], state_dir: Path, faults: str = "", **kw: object) -> Rig:
    rig = Rig(state_dir, faults, **kw)
    rigs.append(rig)
    return rig


@contextlib.contextmanager
def scan_client(rig: Rig) -> Iterator[ObdClient]:
    """The project's scan tool on its own bus object."""
    bus = can.Bus(interface="virtual", channel=rig.channel)
    try:
        with ObdClient(bus, timeout=0.5) as client:
            yield client
    finally:
        bus.shutdown()


@contextlib.contextmanager
def fault_frames(rig: Rig) -> Iterator[list[dict[str, float]]]:
    """The service's FdiFaultStatus frames, decoded, as a node of their own receives them."""
    frames: list[dict[str, float]] = []
    reader = can.Bus(interface="virtual", channel=rig.channel)
    notifier = can.Notifier(
        reader,
        [
            lambda m: (
                frames.append(CODEC.decode(m.arbitration_id, bytes(m.data)))
                if m.arbitration_id == 0x3D0
                else None
            )
        ],
    )
    try:
        yield frames
    finally:
        notifier.stop()
        reader.shutdown()


def ask(client: ObdClient, payload: bytes, functional: bool = False) -> bytes | None:
    answers = client.request(payload, ecu=None if functional else ECU)
    return answers[0].payload if answers else None


# Half the step between Table 1 sizes of each family: the estimate must name the right size.
CASES = [
    pytest.param(f"leak:0.20@{ONSET_S}", "P2279", FaultFamily.LEAK, 0xE1, 20.0, 2.5, id="leak"),
    pytest.param(f"leak:0.10@{ONSET_S}", "P2279", FaultFamily.LEAK, 0xE1, 10.0, 2.5, id="leak-10"),
    pytest.param(f"egr:1.0@{ONSET_S}", "P0401", FaultFamily.EGR, 0x31, 100.0, 12.5, id="egr"),
    pytest.param(f"egr:0.5@{ONSET_S}", "P0401", FaultFamily.EGR, 0x31, 50.0, 12.5, id="egr-50"),
    pytest.param(
        f"temp-sensor:0.8@{ONSET_S}", "P0111", FaultFamily.TEMP_SENSOR, 0xE3, -20.0, 5.0, id="temp"
    ),
    pytest.param(
        f"pressure-sensor:1.2@{ONSET_S}",
        "P0106",
        FaultFamily.PRESSURE_SENSOR,
        0xE2,
        20.0,
        5.0,
        id="pressure",
    ),
]


@pytest.mark.parametrize(("fault", "code", "family", "mid", "size", "tolerance"), CASES)
def test_fault_becomes_a_confirmed_dtc_with_its_size(
    rigs, tmp_path, fault, code, family, mid, size, tolerance
):
    rig = make_rig(rigs, tmp_path, fault)
    rig.run_until(ONSET_S)
    assert rig.service.memory.pending_dtcs() == []
    rig.run_until(RUN_S)
    memory = rig.service.memory
    assert [str(d) for d in memory.confirmed_dtcs()] == [code]
    (pending_at, pending_code), *_ = rig.events(DtcEventKind.PENDING)
    (confirmed_at, confirmed_code), *_ = rig.events(DtcEventKind.CONFIRMED)
    assert pending_code == confirmed_code == code
    assert ONSET_S < pending_at < confirmed_at
    assert memory.mil_on and memory.freeze_frame is not None
    assert str(memory.freeze_frame.dtc) == code
    assert memory.monitor_result(family).test_value_percent == pytest.approx(size, abs=tolerance)

    with scan_client(rig) as client:
        assert ask(client, b"\x03") == b"\x43\x01" + bytes.fromhex(code[1:])
        (result,) = decode_test_results(ask(client, bytes([0x06, mid]))[1:])
    assert result.value == pytest.approx(size, abs=tolerance)
    assert not result.passed


def test_no_dtc_in_a_fault_free_run(rigs, tmp_path):
    rig = make_rig(rigs, tmp_path)
    rig.run_until(RUN_S)
    memory = rig.service.memory
    assert memory.confirmed_dtcs() == memory.pending_dtcs() == memory.permanent_dtcs() == []
    assert not memory.mil_on
    counters = rig.service.status()
    assert counters.samples == counters.diagnoses == RUN_S / 0.5
    assert counters.fault_diagnoses == counters.bad_frames == counters.stale_periods == 0


def test_fault_frame_tells_mil_dtc_type_state_and_size(rigs, tmp_path):
    rig = make_rig(rigs, tmp_path, PRESSURE_FAULT)
    with fault_frames(rig) as frames:
        rig.run_until(20.0)
        rig.service.wait_for_sample(20.0)
    last = frames[-1]
    assert (last["MilStatus"], last["DtcStatus"], last["ActiveDtc"]) == (1, 2, 0x0106)
    assert (last["FaultType"], last["ClassifierState"]) == (4, 13)  # pressure, 20 % over
    assert (last["UnknownInput"], last["SensorCommLost"]) == (0, 0)
    assert last["FaultSize"] == pytest.approx(20.0, abs=5.0)
    counters = [int(f["FFS_AliveCounter"]) for f in frames]
    assert all((b - a) % 16 == 1 for a, b in zip(counters, counters[1:], strict=False))
    # on change: no fault -> fault -> pending -> confirmed at least
    assert len({(f["DtcStatus"], f["ClassifierState"]) for f in frames}) >= 3


def test_fault_frame_names_no_family_while_the_monitors_do_not_run(rigs, tmp_path):
    """A healthy engine off nominal within its production tolerances: during the trims'
    learning phase (10 s) the frame says NotReady with no state and no size, never a fault
    family; once the trims are learnt, at a steady operating point, no fault."""
    engine = production_batch(5, seed=2027)[0]
    rig = make_rig(rigs, tmp_path, params=engine)
    statuses = []  # what each period's fault frame carries, by the period's end
    rig.service.add_observer(
        lambda r: statuses.append((r.end_s, rig.service.recorder.fault_status()))
    )
    with fault_frames(rig) as frames:
        rig.run_until(20.0)
    learning = [status for end_s, status in statuses if end_s <= 9.5]
    assert len(learning) == 19
    for status in learning:
        assert status.fault_type is FaultType.NOT_READY, status
        assert status.classifier_state == CLASSIFIER_STATE_NOT_AVAILABLE
        assert (status.fault_size_percent, status.unknown_input) == (0.0, False)
    assert statuses[-1][1].fault_type is FaultType.NONE
    assert statuses[-1][1].classifier_state == 0
    families = (
        FaultType.INTAKE_LEAK,
        FaultType.EGR_STUCK,
        FaultType.MANIFOLD_TEMPERATURE_SENSOR,
        FaultType.MANIFOLD_PRESSURE_SENSOR,
    )
    sent = {FaultType(int(f["FaultType"])) for f in frames}
    assert FaultType.NOT_READY in sent and not sent & set(families), sent
    assert rig.service.memory.pending_dtcs() == []


def test_mode_04_clears_all_but_the_permanent_dtc(rigs, tmp_path):
    rig = make_rig(rigs, tmp_path, PRESSURE_FAULT)
    rig.run_until(15.0)
    memory = rig.service.memory
    assert [str(d) for d in memory.confirmed_dtcs()] == ["P0106"]
    with scan_client(rig) as client:
        assert ask(client, b"\x04") == b"\x44"
        assert ask(client, b"\x03") == b"\x43\x00"
        assert ask(client, b"\x07") == b"\x47\x00"
        assert ask(client, b"\x0a") == b"\x4a\x01\x01\x06"
        assert ask(client, b"\x01\x01")[2] & 0x80 == 0  # MIL off
        assert ask(client, b"\x02\x02\x00") == b"\x42\x02\x00\x00\x00"  # no freeze frame
        (result,) = decode_test_results(ask(client, b"\x06\xe2")[1:])
    assert (result.value, result.minimum, result.maximum) == (0, 0, 0)
    saved = json.loads((tmp_path / DTC_MEMORY_FILE).read_text())
    records = {r["dtc"]: r for r in saved["records"]}
    assert records["P0106"]["permanent"] and not records["P0106"]["confirmed"]


def test_restart_keeps_confirmed_dtcs_and_the_adapted_model(rigs, tmp_path):
    first = make_rig(rigs, tmp_path, PRESSURE_FAULT)
    first.run_until(15.0)
    first.close()
    adapted = first.service.classifier.network
    shipped = load_model(default_model_path()).network
    assert not np.array_equal(adapted.weights_, shipped.weights_)

    second = make_rig(rigs, tmp_path)
    assert second.service.model_origin == "adapted"
    np.testing.assert_array_equal(second.service.classifier.network.weights_, adapted.weights_)
    np.testing.assert_array_equal(second.service.classifier.network.widths_, adapted.widths_)
    assert [str(d) for d in second.service.memory.confirmed_dtcs()] == ["P0106"]
    with scan_client(second) as client:
        assert ask(client, b"\x03") == b"\x43\x01\x01\x06"


def test_adapted_model_of_another_base_model_is_not_used(rigs, tmp_path):
    first = make_rig(rigs, tmp_path)
    first.run_until(2.0)
    first.close()
    saved = load_model(tmp_path / ADAPTED_MODEL_FILE)
    saved.provenance["base_sha256"] = "0" * 64
    save_model(saved, tmp_path / ADAPTED_MODEL_FILE)
    second = make_rig(rigs, tmp_path)
    assert second.service.model_origin == str(default_model_path())


def test_truncated_state_files_are_set_aside_and_the_service_starts_clean(rigs, tmp_path):
    first = make_rig(rigs, tmp_path, PRESSURE_FAULT)
    first.run_until(15.0)
    first.close()
    for name in (DTC_MEMORY_FILE, ADAPTED_MODEL_FILE):
        path = tmp_path / name
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])  # as if cut mid-write by a non-atomic writer

    second = make_rig(rigs, tmp_path)
    aside = sorted(p.name for p in tmp_path.iterdir() if ".corrupt-" in p.name)
    assert [n.split(".corrupt-")[0] for n in aside] == [ADAPTED_MODEL_FILE, DTC_MEMORY_FILE]
    assert second.service.memory.confirmed_dtcs() == []
    assert second.service.model_origin == str(default_model_path())
    second.run_until(5.0)  # and it works
    assert second.service.status().diagnoses == 10


def _garbage(rng: random.Random, frame_id: int, last_valid: bytes | None) -> list[bytes]:
    """Bad frames for one ID: random length, random bytes with a wrong CRC, flipped bits,
    a replay of the last valid frame's counter with other values, broken ISO-TP."""
    out = [bytes(rng.randrange(256) for _ in range(rng.choice([0, 1, 3, 5, 7])))]
    noise = bytearray(rng.randrange(256) for _ in range(8))
    if noise[0] == frame_checksum(frame_id, bytes(noise)):
        noise[0] ^= 0xFF  # random bytes must not pass the CRC by chance
    out.append(bytes(noise))
    if last_valid is not None:
        flipped = bytearray(last_valid)
        flipped[rng.randrange(2, 8)] ^= 1 << rng.randrange(8)
        out.append(bytes(flipped))
        counter = last_valid[1] & 0x0F
        fake = {"EngineSpeed": 8000.0, "ThrottleAngle": 80.0}
        if frame_id == 0x121:
            fake = {"ManifoldPressure": 2.0, "ManifoldTemperature": 500.0}
        out.append(CODEC.encode(frame_id, fake, counter))  # stale counter, valid CRC
    return out


ISOTP_GARBAGE = [
    bytes.fromhex("21 01 02 03 04 05 06 07"),  # consecutive frame without a first frame
    bytes.fromhex("10 14 09 02 00 00 00 00"),  # first frame, then nothing
    bytes.fromhex("23 00 00 00 00 00 00 00"),  # wrong sequence number
    bytes.fromhex("30 00 00 00 00 00 00 00"),  # flow control while idle
    bytes.fromhex("08 01 0c 00 00 00 00 00"),  # single frame longer than the CAN frame
    bytes.fromhex("00 00 00 00 00 00 00 00"),  # empty single frame
    bytes.fromhex("ff ff ff ff ff ff ff ff"),
    bytes.fromhex("1f ff 01 00 00 00 00 00"),  # first frame of 4095 bytes, abandoned
]


def test_garbage_on_every_listened_id_changes_nothing(rigs, tmp_path):
    clean = make_rig(rigs, tmp_path / "clean")
    clean.run_until(20.0)
    dirty = make_rig(rigs, tmp_path / "dirty")
    rng = random.Random(5)
    injector = can.Bus(interface="virtual", channel=dirty.channel)
    try:
        while dirty.broadcaster.next_tick_s <= 20.0:
            sent = dirty.broadcaster.step()
            last = {m.arbitration_id: bytes(m.data) for m in sent}
            for frame_id in (0x120, 0x121):
                for data in _garbage(rng, frame_id, last.get(frame_id)):
                    injector.send(
                        can.Message(
                            arbitration_id=frame_id, data=data, is_extended_id=False, timestamp=0
                        )
                    )
            if rng.random() < 0.2:
                for frame_id in (0x7DF, 0x7E0):
                    data = rng.choice(ISOTP_GARBAGE)
                    injector.send(
                        can.Message(arbitration_id=frame_id, data=data, is_extended_id=False)
                    )
        assert dirty.service.wait_for_sample(20.0)
    finally:
        injector.shutdown()
    status = dirty.service.status()
    assert status.bad_frames > 1000 and status.internal_errors == 0
    assert dirty.service.listener.bad_by_reason["counter"] > 100
    assert status.isotp_errors > 0
    # Exactly the clean run's samples and verdicts: nothing bad was used.
    assert [r.sample.x_raw for r in dirty.reports] == [r.sample.x_raw for r in clean.reports]
    assert [r.diagnosis.state for r in dirty.reports] == [r.diagnosis.state for r in clean.reports]
    assert dirty.service.memory.to_dict() == clean.service.memory.to_dict()
    # ... and the OBD server still answers, single and multi frame.
    with scan_client(dirty) as client:
        assert ask(client, b"\x03") == b"\x43\x00"
        assert ask(client, b"\x09\x02") == b"\x49\x02\x01" + dirty.service.identity.vin.encode()


def test_stale_sensor_frames_set_lost_communication(rigs, tmp_path):
    rig = make_rig(rigs, tmp_path)
    rig.run_until(5.0)
    encoder_bus = rig.engine_bus
    # From now on only EngineSpeedThrottle arrives: the manifold frames are stale.
    periods = rig.service.settings.confirmed_after_samples + 2
    end_s = 5.0 + periods * 0.5
    for tick in range(1, int(periods * 50) + 1):
        payload = CODEC.encode(0x120, {"EngineSpeed": 3300.0, "ThrottleAngle": 30.0}, tick)
        encoder_bus.send(
            can.Message(
                arbitration_id=0x120, data=payload, is_extended_id=False, timestamp=5 + tick / 100
            )
        )
    assert rig.service.wait_for_sample(end_s)
    assert [str(d) for d in rig.service.memory.confirmed_dtcs()] == ["U0100"]
    stale = [r for r in rig.reports if r.communication_lost]
    assert stale and all(r.sample is None and r.diagnosis is None for r in stale)
    assert rig.service.status().diagnoses == 10  # no sample classified after 5 s


def test_wall_clock_watchdog_sets_lost_communication_when_all_frames_stop(rigs, tmp_path):
    rig = make_rig(
        rigs, tmp_path, watchdog_timeout_s=0.2, sample_period_s=0.1, stale_timeout_s=0.05
    )
    rig.run_until(1.0)  # then silence
    deadline = 200
    while not rig.service.memory.confirmed_dtcs() and deadline:
        rig.service.wait_for_sample(math.inf, timeout_s=0.05)
        deadline -= 1
    assert [str(d) for d in rig.service.memory.confirmed_dtcs()] == ["U0100"]
    assert not rig.service.live_values().intake_manifold_valid


def test_obd_transport_over_can_isotp(rigs, tmp_path):
    rig = make_rig(rigs, tmp_path)
    rig.run_until(2.0)
    seen: list[can.Message] = []
    tester = can.Bus(interface="virtual", channel=rig.channel)
    reader = can.BufferedReader()
    notifier = can.Notifier(tester, [reader, seen.append])

    def request(frame_id: int, data: bytes) -> None:
        tester.send(
            can.Message(arbitration_id=frame_id, data=data.ljust(8, b"\xaa"), is_extended_id=False)
        )

    def answer(timeout: float = 0.5) -> bytes | None:
        while (msg := reader.get_message(timeout)) is not None:
            if msg.arbitration_id == ECU:
                return bytes(msg.data)
        return None

    try:
        vin = rig.service.identity.vin.encode()
        for request_id, fc_id in ((0x7DF, 0x7E0), (0x7DF, 0x7DF), (0x7E0, 0x7E0)):
            request(request_id, b"\x02\x09\x02")  # VIN: 20 bytes, multi-frame
            first = answer()
            assert first is not None and first[:5] == b"\x10\x14\x49\x02\x01"
            request(fc_id, b"\x30\x00\x00")  # flow control on either request ID
            body = first[5:] + (answer() or b"")[1:] + (answer() or b"")[1:]
            assert body[:17] == vin
        request(0x7E0, b"\x01\x23")  # unsupported service 0x23: negative on physical
        assert answer() == b"\x03\x7f\x23\x11".ljust(8, b"\xaa")
        request(0x7DF, b"\x01\x22")  # ... and UDS on functional: silence (OBD-only)
        assert answer(0.2) is None
        request(0x7DF, b"\x02\x01\x0c")
        rpm = answer()
        assert rpm is not None and rpm[:3] == b"\x04\x41\x0c"
        assert (rpm[3] * 256 + rpm[4]) / 4 == pytest.approx(3300, rel=0.05)
    finally:
        notifier.stop()
        tester.shutdown()
    assert all(len(m.data) == 8 for m in seen if m.arbitration_id == ECU)


def test_bus_send_errors_are_counted_and_the_service_goes_on(rigs, tmp_path):
    rig = make_rig(rigs, tmp_path, PRESSURE_FAULT, fault_frame_cycle_s=0.05)
    rig.run_until(20.0)
    # A node that never reads, with a one-frame queue: from its second frame on, every send
    # on the channel fails with CanOperationError after the service's send timeout.
    stuck = can.Bus(interface="virtual", channel=rig.channel, rx_queue_size=1)
    try:
        for _ in range(200):
            if rig.service.status().send_errors >= 3:
                break
            rig.service.wait_for_sample(math.inf, timeout_s=0.05)
    finally:
        stuck.shutdown()
    status = rig.service.status()
    assert status.send_errors >= 3 and status.internal_errors == 0
    rig.run_until(25.0)  # still diagnosing, still answering
    assert rig.service.status().diagnoses == 50
    with scan_client(rig) as client:
        assert ask(client, b"\x03") == b"\x43\x01\x01\x06"


def test_a_threshold_override_applies_to_one_run_only(rigs, tmp_path):
    shipped = load_model(default_model_path()).threshold
    first = make_rig(rigs, tmp_path, residual_threshold=0.7)
    assert first.service.classifier.threshold == 0.7
    first.run_until(2.0)
    first.close()
    second = make_rig(rigs, tmp_path)
    assert second.service.model_origin == "adapted"
    assert second.service.classifier.threshold == shipped
