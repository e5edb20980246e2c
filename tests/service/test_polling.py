"""A live car as the data source: the real simulator plays the engine ECU (``--obd-ecu``), the
real service polls it (``--poll``) over can-isotp on a python-can ``virtual`` bus.

The simulator runs paced at a few times real time and sends no broadcast frames; the service
stamps each polled answer with the simulated engine's time (``poll_clock``: on a real car the
receiver's clock), so that the classifier sees engine time, as with frames that keep their
stamps. python-OBD decodes the ECU's answers independently; ELM327-emulator (PyPI, unmodified)
is the adapter of the ELM327 path.
"""

from __future__ import annotations

import math
import shutil
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import isotp
import obd
import pytest
from obd.protocols import ISO_15765_4_11bit_500k

from dbc.obd_pids import (
    PID_AMBIENT_AIR_TEMPERATURE,
    PID_BAROMETRIC_PRESSURE,
    PID_ENGINE_SPEED,
    PID_INTAKE_AIR_TEMPERATURE,
    PID_MANIFOLD_PRESSURE,
    PID_THROTTLE_POSITION,
)
from service.cli import build_parser
from service.runtime import SampleReport, Service
from service.settings import SettingsError, load_settings
from simulator.broadcast import SensorBroadcaster
from simulator.faults import parse_fault
from simulator.obd_ecu import ECU_PIDS, EngineEcu, mode01_answer
from simulator.simulation import EngineSimulation, Measurement

SPEED = 5.0  # simulated seconds per wall-clock second
INPUT_PIDS = (PID_THROTTLE_POSITION, PID_MANIFOLD_PRESSURE, PID_INTAKE_AIR_TEMPERATURE, 0x0C)


class PollRig:
    """Simulated car (engine ECU only, no frames) + the service polling it, on one channel."""

    def __init__(
        self,
        state_dir: Path,
        faults: str = "",
        pids: tuple[int, ...] = tuple(ECU_PIDS),
        **settings: object,
    ) -> None:
        self.channel = f"poll-{uuid.uuid4().hex[:10]}"
        self.engine_bus = can.Bus(interface="virtual", channel=self.channel)
        self.service_bus = can.Bus(interface="virtual", channel=self.channel)
        simulation = EngineSimulation(
            faults=[parse_fault(f) for f in faults.split(",") if f], noise_fraction=0.02, seed=3
        )
        self.broadcaster = SensorBroadcaster(
            self.engine_bus, simulation, speed=SPEED, send_frames=False
        )
        self.ecu = EngineEcu(
            self.engine_bus, lambda: self.broadcaster.latest, answer_time_s=0.005, pids=pids
        )
        options = {"state_dir": state_dir, "poll": "can", "watchdog_timeout_s": 0.5, **settings}
        self.service = Service(
            self.service_bus, load_settings(**options), poll_clock=lambda: self.broadcaster.t_s
        )
        self.reports: list[SampleReport] = []
        self.service.add_observer(self.reports.append)
        self.ecu.start()
        self.broadcaster.start()
        self.service.start()

    def wait_for(self, condition: Callable[[], bool], timeout_s: float = 60.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while not condition():
            if time.monotonic() > deadline:
                return False
            self.service.wait_for_sample(math.inf, timeout_s=0.05)
        return True

    def confirmed(self) -> list[str]:
        return [str(d) for d in self.service.memory.confirmed_dtcs()]

    def close(self) -> None:
        self.service.stop()
        self.broadcaster.stop()
        self.ecu.stop()
        self.engine_bus.shutdown()
        self.service_bus.shutdown()


@pytest.fixture
def rigs() -> Iterator[list[PollRig]]:
    made: list[PollRig] = []
    yield made
    for rig in made:
        rig.close()


def ask(channel: str, request_id: int, request: bytes) -> bytes | None:
    """One request from a tester node of its own (can-isotp), its answer or None."""
    bus = can.Bus(interface="virtual", channel=channel)
    notifier = can.Notifier(bus, [])
    stack = isotp.NotifierBasedCanStack(
        bus,
        notifier,
        address=isotp.Address(
            isotp.AddressingMode.Normal_11bits, txid=request_id, rxid=request_id + 8
        ),
        params={"tx_data_min_length": 8, "tx_padding": 0x55},
    )
    stack.start()
    try:
        stack.send(request)
        answer = stack.recv(block=True, timeout=1.0)
        return None if answer is None else bytes(answer)
    finally:
        stack.stop()
        notifier.stop()
        bus.shutdown()


# --- the engine ECU's answers, decoded by python-OBD ------------------------------------------


def python_obd(command: obd.OBDCommand, payload: bytes | None) -> object:
    """python-OBD's value of a single-frame answer, as it would come from an adapter."""
    assert payload is not None and len(payload) <= 7
    frame = bytes((len(payload),)) + payload
    lines = [f"7E8 {frame.hex(' ').upper()}"]
    return command(ISO_15765_4_11bit_500k([])(lines)).value


def python_obd_value(command: obd.OBDCommand, payload: bytes | None) -> float:
    return float(python_obd(command, payload).magnitude)  # type: ignore[attr-defined]


MEASUREMENT = Measurement(
    throttle_deg=31.7,
    manifold_pressure_bar=0.612,
    manifold_temperature_k=312.4,
    engine_speed_krpm=3.2137,
    barometric_pressure_bar=0.954,
    ambient_temperature_k=281.9,
)


@pytest.mark.parametrize(
    ("pid", "command", "expected", "resolution"),
    [
        (PID_ENGINE_SPEED, obd.commands.RPM, 3213.7, 0.25),
        (PID_MANIFOLD_PRESSURE, obd.commands.INTAKE_PRESSURE, 61.2, 1.0),
        (PID_INTAKE_AIR_TEMPERATURE, obd.commands.INTAKE_TEMP, 312.4 - 273.15, 1.0),
        (PID_THROTTLE_POSITION, obd.commands.THROTTLE_POS, 31.7 / 90 * 100, 100 / 255),
        (PID_BAROMETRIC_PRESSURE, obd.commands.BAROMETRIC_PRESSURE, 95.4, 1.0),
        (PID_AMBIENT_AIR_TEMPERATURE, obd.commands.AMBIANT_AIR_TEMP, 281.9 - 273.15, 1.0),
    ],
)
def test_python_obd_reads_the_engine_ecus_answer(pid, command, expected, resolution):
    answer = mode01_answer(bytes((0x01, pid)), MEASUREMENT, frozenset(ECU_PIDS), False)
    assert answer is not None and answer[:2] == bytes((0x41, pid))
    assert abs(python_obd_value(command, answer) - expected) <= resolution / 2 + 1e-9


def test_the_engine_ecu_answers_six_pids_and_its_bitmaps():
    supported = frozenset(ECU_PIDS)
    answer = mode01_answer(b"\x01\x11\x0b\x0f\x0c\x33\x46", MEASUREMENT, supported, False)
    assert answer == bytes.fromhex("41 11 5a 0b 3d 0f 4f 0c 32 37 33 5f 46 31")
    bits = python_obd(obd.commands.PIDS_A, mode01_answer(b"\x01\x00", None, supported, False))
    assert [i + 1 for i, bit in enumerate(bits) if bit] == [0x0B, 0x0C, 0x0F, 0x11, 0x20]
    bits = python_obd(obd.commands.PIDS_C, mode01_answer(b"\x01\x40", None, supported, False))
    assert [0x41 + i for i, bit in enumerate(bits) if bit] == [0x46]
    # a seventh PID is an invalid format; another service is not supported; functional: silence
    assert mode01_answer(b"\x01" + bytes(7), MEASUREMENT, supported, False) == b"\x7f\x01\x12"
    assert mode01_answer(b"\x03", MEASUREMENT, supported, False) == b"\x7f\x03\x11"
    assert mode01_answer(b"\x03", MEASUREMENT, supported, True) is None
    without_ambient = frozenset(INPUT_PIDS)
    assert mode01_answer(b"\x01\x33", MEASUREMENT, without_ambient, False) == b"\x7f\x01\x12"
    assert mode01_answer(b"\x01\x40", None, without_ambient, False) == b"\x7f\x01\x12"


# --- the service polling the simulated car ---------------------------------------------------


def test_a_leak_seen_in_polled_pids_is_p2279_and_the_service_keeps_off_the_ecus_address(
    rigs, tmp_path
):
    rig = PollRig(tmp_path, "leak:0.20@12", pending_after_samples=2, confirmed_after_samples=4)
    rigs.append(rig)
    assert rig.wait_for(lambda: "P2279" in rig.confirmed())
    assert rig.confirmed() == ["P2279"]
    poller = rig.service.poller
    assert poller is not None and poller.plan is not None
    assert set(poller.plan.pids) == set(ECU_PIDS)  # the bitmaps list 0x33 and 0x46
    assert rig.service.status().polls > 0 and rig.service.status().frames == 0
    # The service answers on 0x7E1 -> 0x7E9, the engine ECU alone on 0x7E0 -> 0x7E8 (a
    # tester there would share 0x7E8 with the poller: not asked here).
    assert rig.service.obd is not None and 0x7E0 not in rig.service.obd.request_ids
    assert ask(rig.channel, 0x7E1, b"\x03") == b"\x43\x01\x22\x79"
    # the polled values are the service's live data (mode 01 on its own address)
    answer = ask(rig.channel, 0x7E1, b"\x01\x0c")
    assert answer is not None and answer[:2] == b"\x41\x0c"
    speed_rpm = int.from_bytes(answer[2:4], "big") / 4
    assert speed_rpm == pytest.approx(rig.broadcaster.latest.engine_speed_krpm * 1000, rel=0.1)


def test_an_ecu_without_ambient_pids_is_polled_for_the_four_inputs(rigs, tmp_path):
    rig = PollRig(tmp_path, pids=INPUT_PIDS)
    rigs.append(rig)
    assert rig.wait_for(lambda: any(r.sample is not None for r in rig.reports))
    assert rig.service.poller is not None and rig.service.poller.plan is not None
    assert rig.service.poller.plan.pids == INPUT_PIDS
    sample = next(r.sample for r in rig.reports if r.sample is not None)
    assert math.isnan(sample.ambient_temperature_k)


def test_a_car_that_stops_answering_is_u0100_and_comes_back_with_its_state(rigs, tmp_path):
    rig = PollRig(tmp_path, confirmed_after_samples=3, trim_learning_s=5.0)
    rigs.append(rig)
    trims = rig.service.diagnosis.trims
    assert trims is not None
    assert rig.wait_for(lambda: not trims.learning)
    learnt = trims.trims.copy()
    rig.ecu.stop()  # the car falls silent
    assert rig.wait_for(lambda: "U0100" in rig.confirmed(), timeout_s=30.0)
    assert not rig.service.live_values().intake_manifold_valid
    seen = len(rig.reports)
    rig.ecu.start()  # and answers again
    assert rig.wait_for(
        lambda: any(r.diagnosis is not None and not r.diagnosis.unknown for r in rig.reports[seen:])
    )
    assert rig.service.live_values().intake_manifold_valid
    # state kept: the trims as learnt (no new learning phase), U0100 still in the memory
    after = rig.service.diagnosis.trims
    assert after is not None and not after.learning
    assert abs(after.trims - learnt).max() < 0.05
    assert "U0100" in rig.confirmed()
    assert rig.service.status().poll_timeouts > 0


# --- settings and command line ---------------------------------------------------------------


def test_poll_settings_move_the_service_to_the_second_ecu_address(tmp_path):
    settings = load_settings(state_dir=tmp_path, poll="can")
    assert settings.obd_request_id == 0x7E1
    assert load_settings(state_dir=tmp_path, poll="elm327:/dev/rfcomm0").obd_request_id == 0x7E1
    assert load_settings(state_dir=tmp_path).obd_request_id == 0x7E0
    with pytest.raises(SettingsError, match="poll"):
        load_settings(state_dir=tmp_path, poll="usb")
    with pytest.raises(SettingsError, match="obd_response_id"):
        load_settings(state_dir=tmp_path, poll="can", obd_response_id=0x7E8)
    args = build_parser(["run", "--poll", "-i", "virtual"]).parse_args(
        ["run", "--poll", "-i", "virtual"]
    )
    assert args.poll == "can"


# --- through an ELM327 adapter: ELM327-emulator, unmodified ------------------------------------


@pytest.fixture
def elm327_emulator(tmp_path: Path) -> Iterator[str]:
    """ELM327-emulator in batch mode on a pseudo-terminal; its device path."""
    elm = shutil.which("elm", path=str(Path(sys.executable).parent))
    assert elm is not None, "ELM327-emulator is in the test extra"
    out = tmp_path / "elm-batch.txt"
    process = subprocess.Popen(
        [elm, "-b", str(out)],
        stdin=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        cwd=tmp_path,  # it writes its elm.log into the working directory
    )
    try:
        deadline = time.monotonic() + 20.0
        while not (out.exists() and out.read_text().strip()):
            assert process.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        yield out.read_text().splitlines()[0].strip()
    finally:
        assert process.stdin is not None
        process.stdin.close()
        process.terminate()
        process.wait(10)


def test_the_service_polls_through_elm327_emulator(tmp_path, elm327_emulator):
    bus = can.Bus(interface="virtual", channel=f"elm-{uuid.uuid4().hex[:8]}")
    service = Service(
        bus,
        load_settings(
            state_dir=tmp_path, poll=f"elm327:{elm327_emulator}", poll_answer_timeout_s=1.0
        ),
    )
    reports: list[SampleReport] = []
    service.add_observer(reports.append)
    try:
        service.start()  # (periods before python-OBD has connected have no sample)
        deadline = time.monotonic() + 60.0
        while service.status().diagnoses < 4:
            assert time.monotonic() < deadline, service.status().line()
            service.wait_for_sample(math.inf, timeout_s=0.2)
        first = next(i for i, r in enumerate(reports) if r.sample is not None)
        assert all(r.sample is not None for r in reports[first:])  # it keeps running
        assert service.status().internal_errors == 0
        live = service.live_values()
        assert live.intake_manifold_valid and live.engine_speed_throttle_valid
        assert 0.0 < live.engine_speed_krpm < 10.0 and 0.1 < live.manifold_pressure_bar < 2.6
        assert not any(str(d) == "U0100" for d in service.memory.confirmed_dtcs())
    finally:
        service.stop()
        bus.shutdown()
