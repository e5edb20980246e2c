"""A foreign engine ECU in place of the simulator's frames: signal mapping and OBD IDs.

The ECU here is the real engine simulation whose measurements are sent in the frames of a
user's DBC written by the test: other IDs (0x316, 0x329), other units (rpm, percent of the
throttle's travel, kPa, degC with a DBC offset), a 6-byte frame, and no CRC-8 or alive
counter. The real service is configured by a settings file to map them onto the classifier's
inputs and to answer OBD-II as a second ECU (0x7E1 -> 0x7E9), next to a second real service
with the default IDs (0x7E8) on the same python-can ``virtual`` channel; the project's scan
tool (``obd-scan``) asks both.
"""

from __future__ import annotations

import json
import logging
import math
import re
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import cantools
import pytest

from scantool.cli import main as obd_scan
from scantool.command import ExitCode
from service.assembly import configure
from service.bus.signal_map import CLASSIFIER_INPUTS
from service.runtime import SampleReport, Service
from service.settings import SettingsError, load_settings
from simulator.faults import parse_fault
from simulator.simulation import EngineSimulation, Measurement

USER_DBC = """VERSION ""

NS_ :

BS_:

BU_: ECM TESTER

BO_ 790 DME1: 8 ECM
 SG_ RPM : 16|16@1+ (0.25,0) [0|16383.75] "rpm" TESTER
 SG_ TPS : 32|16@1+ (0.01,0) [0|100] "%" TESTER

BO_ 809 DME2: 6 ECM
 SG_ MAP : 0|16@1+ (0.01,0) [0|655.35] "kPa" TESTER
 SG_ IAT : 16|16@1+ (0.01,-40) [-40|615.35] "degC" TESTER
"""

THROTTLE_TRAVEL_DEG = 84.0

CONFIG = f"""[fdi-service]
sensor_dbc = "ecu.dbc"
throttle_full_travel_deg = {THROTTLE_TRAVEL_DEG}
obd_request_id = 0x7E1
ecu_name = "ECM2-SecondFDI"
watchdog_timeout_s = 0

[fdi-service.sensor_signals]
throttle_deg = {{ signal = "DME1.TPS", unit = "percent" }}
manifold_pressure_bar = {{ signal = "DME2.MAP", unit = "kPa" }}
manifold_temperature_k = {{ signal = "DME2.IAT", unit = "degC" }}
engine_speed_krpm = {{ signal = "DME1.RPM", scale = 0.001 }}
"""

FAULT = "pressure-sensor:1.2@2"
RUN_S = 18.0  # the 10 s learning phase of the baseline trims, then the DTC confirmed
PERIOD_S = 0.5
# Stamps off the 10 ms grid by half a millisecond: no frame sits on a period boundary.
STAMP_OFFSET_S = 0.0005
# One DBC resolution step of each input, in the classifier's units.
RESOLUTION = (0.01 * THROTTLE_TRAVEL_DEG / 100, 0.01 / 100, 0.01, 0.25 / 1000)


def ecu_frames(db: cantools.database.can.Database, t_s: float, m: Measurement) -> list[can.Message]:
    """The foreign ECU's frames for one measurement, in its own units: DME1 every 10 ms,
    DME2 every 20 ms."""
    signals = {
        "DME1": {
            "RPM": m.engine_speed_krpm * 1000.0,
            "TPS": m.throttle_deg / THROTTLE_TRAVEL_DEG * 100.0,
        },
        "DME2": {
            "MAP": m.manifold_pressure_bar * 100.0,
            "IAT": m.manifold_temperature_k - 273.15,
        },
    }
    step = round((t_s - STAMP_OFFSET_S) * 100)
    names = ["DME1", "DME2"] if step % 2 == 0 else ["DME1"]
    return [
        can.Message(
            arbitration_id=db.get_message_by_name(name).frame_id,
            data=db.encode_message(name, signals[name]),
            is_extended_id=False,
            timestamp=t_s,
        )
        for name in names
    ]


def decoded_inputs(db: cantools.database.can.Database, frames: list[can.Message]) -> dict:
    """What the frames carry, decoded back and converted by hand (the expected inputs)."""
    out: dict[str, float] = {}
    for frame in frames:
        values: Any = db.decode_message(frame.arbitration_id, bytes(frame.data))
        if "RPM" in values:
            out["engine_speed_krpm"] = values["RPM"] / 1000.0
            out["throttle_deg"] = values["TPS"] * THROTTLE_TRAVEL_DEG / 100.0
        else:
            out["manifold_pressure_bar"] = values["MAP"] / 100.0
            out["manifold_temperature_k"] = values["IAT"] + 273.15
    return out


@dataclass
class Bench:
    channel: str
    mapped: Service
    default: Service
    reports: list[SampleReport]
    expected: dict[int, tuple[float, ...]]
    log: str
    last_sent: dict[str, float]
    """The last frames' values in the ECU's own units (RPM, TPS, MAP, IAT)."""


class _Records(logging.Handler):
    def __init__(self) -> None:
        super().__init__()
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)


@pytest.fixture(scope="module")
def bench(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Bench]:
    directory = tmp_path_factory.mktemp("mapping")
    (directory / "ecu.dbc").write_text(USER_DBC)
    config = directory / "fdi.toml"
    config.write_text(CONFIG.replace('"ecu.dbc"', json.dumps(str(directory / "ecu.dbc"))))
    db = cantools.database.load_file(str(directory / "ecu.dbc"))
    assert isinstance(db, cantools.database.can.Database)

    channel = f"mapping-{uuid.uuid4().hex[:8]}"
    ecu_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    mapped_bus = can.Bus(interface="virtual", channel=channel)
    default_bus = can.Bus(interface="virtual", channel=channel)
    handler = _Records()
    logger = logging.getLogger("service")
    logger.addHandler(handler)
    old_level = logger.level
    logger.setLevel(logging.INFO)
    mapped = Service(mapped_bus, load_settings(config, state_dir=directory / "mapped"))
    default = Service(default_bus, load_settings(state_dir=directory / "default"))
    reports: list[SampleReport] = []
    mapped.add_observer(reports.append)
    sums: dict[int, list[list[float]]] = {}
    last_sent: dict[str, Any] = {}
    mapped.start()
    default.start()
    try:
        simulation = EngineSimulation(faults=[parse_fault(FAULT)], noise_fraction=0.0)
        for step in range(round(RUN_S * 100) + 1):
            t_s = step / 100 + STAMP_OFFSET_S
            simulation.advance_to(t_s)
            frames = ecu_frames(db, t_s, simulation.measure())
            period = math.floor(t_s / PERIOD_S)
            for name, value in decoded_inputs(db, frames).items():
                column = CLASSIFIER_INPUTS.index(name)
                sums.setdefault(period, [[], [], [], []])[column].append(value)
            for frame in frames:
                ecu_bus.send(frame)
        assert len(frames) == 2  # the last step sends both frames
        for frame in frames:
            decoded: Any = db.decode_message(frame.arbitration_id, bytes(frame.data))
            last_sent.update(decoded)
        assert mapped.wait_for_sample(RUN_S - PERIOD_S, timeout_s=20.0)
        expected = {
            period: tuple(sum(v) / len(v) for v in columns) for period, columns in sums.items()
        }
        yield Bench(
            channel,
            mapped,
            default,
            reports,
            expected,
            "\n".join(r.getMessage() for r in handler.records),
            last_sent,
        )
    finally:
        mapped.stop()
        default.stop()
        logger.removeHandler(handler)
        logger.setLevel(old_level)
        for bus in (ecu_bus, mapped_bus, default_bus):
            bus.shutdown()


def test_foreign_frames_become_the_classifier_samples_in_its_units(bench: Bench) -> None:
    samples = [r.sample for r in bench.reports if r.sample is not None]
    assert len(samples) >= RUN_S / PERIOD_S - 2
    for sample in samples:
        period = round(sample.start_s / PERIOD_S)
        expected = bench.expected[period]
        for got, want, step in zip(sample.x_raw, expected, RESOLUTION, strict=True):
            assert got == pytest.approx(want, abs=step / 10)
    # The converted values are the simulated engine's, in the classifier's units.
    first = samples[0]
    assert 10 < first.throttle_deg < 60
    assert 0.2 < first.manifold_pressure_bar < 1.1
    assert 280 < first.manifold_temperature_k < 360
    assert 0.5 < first.engine_speed_krpm < 8
    status = bench.mapped.status()
    dme2_frames = round(RUN_S * 50) + 1  # every 20 ms
    assert status.bad_frames == 0 and status.frames == round(RUN_S * 100) + 1 + dme2_frames
    assert bench.default.status().frames == 0  # its filters and map are engine.dbc's


def test_the_mapped_service_diagnoses_and_says_what_it_checks(bench: Bench) -> None:
    assert [str(d) for d in bench.mapped.memory.confirmed_dtcs()] == ["P0106"]
    assert bench.mapped.communication_lost is False
    assert "0x316, 0x329 carry no CRC-8/alive counter" in bench.log
    assert "manifold_temperature_k=DME2.IAT (0x329, x1+273.15" in bench.log
    assert "answers on 0x7E9" in bench.log


def scan(bench: Bench, capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, dict]:
    capsys.readouterr()
    code = obd_scan([*argv, "--json", "-i", "virtual", "-c", bench.channel, "--timeout", "0.3"])
    return code, json.loads(capsys.readouterr().out)


def test_obd_scan_hears_both_ecus(bench: Bench, capsys) -> None:
    code, out = scan(bench, capsys, "info")
    assert code == ExitCode.OK
    ecus = {ecu["ecu_id"]: ecu for ecu in out["ecus"]}
    assert sorted(ecus) == ["0x7E8", "0x7E9"]
    assert ecus["0x7E9"]["name"] == "ECM2-SecondFDI"
    assert ecus["0x7E9"]["status"]["mil_on"] and ecus["0x7E9"]["status"]["dtc_count"] == 1
    assert ecus["0x7E8"]["name"] == bench.default.identity.ecu_name
    assert not ecus["0x7E8"]["status"]["mil_on"]


def test_obd_scan_reads_dtcs_of_both_and_the_second_ecu_physically(bench: Bench, capsys) -> None:
    code, out = scan(bench, capsys, "dtc", "--no-details")
    assert code == ExitCode.OK
    confirmed = {ecu["ecu_id"]: ecu["dtcs"]["confirmed"] for ecu in out["ecus"]}
    assert confirmed == {"0x7E9": [confirmed["0x7E9"][0]], "0x7E8": []}
    assert confirmed["0x7E9"][0]["code"] == "P0106"
    asked_default = bench.default.status().obd_requests
    # Mode 06 to 0x7E1 only: the pressure sensor test (MID 0xE2) failed, the others passed.
    code, out = scan(bench, capsys, "monitors", "--ecu", "7E9")
    assert code == ExitCode.OK
    (ecu,) = out["ecus"]
    assert ecu["ecu_id"] == "0x7E9"
    assert [t["mid"] for t in ecu["tests"] if not t["passed"]] == [0xE2]
    assert bench.default.status().obd_requests == asked_default  # physical: not asked


def test_obd_scan_reads_live_values_of_the_foreign_frames(bench: Bench, capsys) -> None:
    code, out = scan(bench, capsys, "live", "--count", "1", "--ecu", "7E9")
    assert code == ExitCode.OK
    (ecu,) = out["ecus"]
    values = {v["name"]: v["value"] for v in ecu["values"]}
    sent = bench.last_sent
    # Mode 01 resolution: 1 kPa, 0.25 rpm, 1 degC, 100/255 % (of the service's 90 deg scale).
    assert values["INTAKE_PRESSURE"] == pytest.approx(sent["MAP"], abs=1)
    assert values["RPM"] == pytest.approx(sent["RPM"], abs=1)
    assert values["INTAKE_TEMP"] == pytest.approx(sent["IAT"], abs=1)
    throttle_deg = sent["TPS"] * THROTTLE_TRAVEL_DEG / 100
    assert values["THROTTLE_POS"] == pytest.approx(throttle_deg * 100 / 90, abs=0.5)


def test_a_frame_of_the_wrong_length_is_counted_not_used(bench: Bench) -> None:
    before = bench.mapped.status().frames
    injector = can.Bus(interface="virtual", channel=bench.channel)
    try:
        injector.send(can.Message(arbitration_id=0x329, data=bytes(5), is_extended_id=False))
    finally:
        injector.shutdown()
    deadline = time.monotonic() + 5.0
    while bench.mapped.listener.bad_by_reason["length"] == 0 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert bench.mapped.listener.bad_by_reason == {"length": 1}
    assert bench.mapped.status().frames == before


def write_dbc(tmp_path: Path) -> Path:
    path = tmp_path / "ecu.dbc"
    path.write_text(USER_DBC)
    return path


GOOD = {
    "throttle_deg": {"signal": "DME1.TPS", "unit": "percent"},
    "manifold_pressure_bar": {"signal": "DME2.MAP", "unit": "kPa"},
    "manifold_temperature_k": {"signal": "DME2.IAT", "unit": "degC"},
    "engine_speed_krpm": {"signal": "DME1.RPM", "unit": "rpm"},
}


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"manifold_pressure_bar": {"signal": "DME3.MAP"}}, "no message 'DME3' in the sensor DBC"),
        (
            {"manifold_pressure_bar": {"signal": "DME2.BOOST"}},
            "manifold_pressure_bar: message DME2 has no signal 'BOOST' (it has: MAP, IAT)",
        ),
        (
            {"manifold_temperature_k": {"signal": "DME2.IAT", "unit": "degF"}},
            "manifold_temperature_k: unknown unit 'degF' (known: K, degC",
        ),
        (
            {"engine_speed_krpm": {"signal": "DME1.RPM", "unit": "kPa"}},
            "engine_speed_krpm: unknown unit 'kPa'",
        ),
        (
            {"throttle_deg": {"signal": "DME1.TPS", "unit": "percent", "scale": 2}},
            "throttle_deg: give either unit or scale/offset",
        ),
        (
            {"throttle_deg": {"signal": "DME1.TPS", "protected": True}},
            "DME1 marked protected but has no *_Checksum",
        ),
        ({"engine_speed_krpm": None}, "not mapped: engine_speed_krpm"),
        ({"boost_bar": {"signal": "DME2.MAP"}}, "unknown classifier input(s) boost_bar"),
    ],
)
def test_a_bad_mapping_names_what_is_wrong(tmp_path, change, message) -> None:
    signals = {**GOOD, **change}
    signals = {k: v for k, v in signals.items() if v is not None}
    settings = load_settings(
        sensor_dbc=write_dbc(tmp_path),
        sensor_signals=signals,
        throttle_full_travel_deg=THROTTLE_TRAVEL_DEG,
        state_dir=tmp_path,
    )
    with pytest.raises(SettingsError) as error:
        configure(settings)
    assert message in str(error.value)
    assert "sensor_signals" in str(error.value)


def test_percent_throttle_needs_the_travel_and_a_dbc_needs_a_mapping(tmp_path) -> None:
    dbc = write_dbc(tmp_path)
    with pytest.raises(SettingsError, match="'percent' needs throttle_full_travel_deg"):
        configure(load_settings(sensor_dbc=dbc, sensor_signals=GOOD, state_dir=tmp_path))
    with pytest.raises(SettingsError, match="sensor_dbc: needs sensor_signals"):
        load_settings(sensor_dbc=dbc, state_dir=tmp_path)
    (tmp_path / "broken.dbc").write_text('VERSION ""\nBO_ abc X: 8 Y\n')
    broken = load_settings(
        sensor_dbc=tmp_path / "broken.dbc", sensor_signals=GOOD, state_dir=tmp_path
    )
    with pytest.raises(SettingsError, match=r"sensor DBC .*broken.dbc: not a valid DBC"):
        configure(broken)


@pytest.mark.parametrize(
    ("ids", "message"),
    [
        ({"obd_request_id": "0x7E8"}, "0x7E8 is not an ISO 15765-4 physical request ID"),
        ({"obd_request_id": 0x7DF}, "0x7DF is not an ISO 15765-4 physical request ID"),
        (
            {"obd_request_id": "0x7E1", "obd_response_id": "0x7E8"},
            "0x7E8 must be the request ID 0x7E1 + 8 = 0x7E9",
        ),
        ({"obd_request_id": "7E1"}, "not a CAN ID: '7E1'"),
    ],
)
def test_obd_ids_follow_iso_15765_4(tmp_path, ids, message) -> None:
    with pytest.raises(SettingsError, match=re.escape(message)):
        load_settings(state_dir=tmp_path, **ids)


def test_obd_ids_default_and_second_ecu(tmp_path) -> None:
    default = configure(load_settings(state_dir=tmp_path))
    second = configure(load_settings(state_dir=tmp_path, obd_request_id="0x7E7"))
    assert (default.request_id, default.response_id) == (0x7E0, 0x7E8)
    assert (second.request_id, second.response_id) == (0x7E7, 0x7EF)
