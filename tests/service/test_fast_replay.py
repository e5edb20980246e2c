"""The fast replay path gives the per-frame path's report, byte for byte.

A simulated drive with a manifold pressure sensor reading 20 % over (the broadcaster's
frames: CRC-8, alive counters, the ambient frame) is recorded as a candump log, and dirtied:
foreign and OBD IDs, error, remote and 29-bit frames on a sensor ID, flipped bytes (bad CRC),
repeated frames (a frozen counter), short and long payloads, a 3 s gap (lost communication),
one frame's IDs missing for 1 s (stale signals while the others arrive), the stamps going
back (a restarted clock). Each log is replayed both ways, in batches of the default size and
of a few hundred frames (a period, a counter and a gap across batches), under every
protection case: engine.dbc protected, one of its messages unprotected, the ambient frame
mapped or not, and a foreign ECU's DBC without protection.
"""

from __future__ import annotations

import json
import math
import random
from collections.abc import Iterator
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

import service.replay.run as replay_run
from dbc.bulk_decode import BulkMessageDecoder, UnsupportedMessage, bulk_checksums
from dbc.codec import frame_checksum
from service.bus.sampling import SampleAssembler, SampleMode
from service.cli import main as service_main
from service.replay.run import replay_log
from service.settings import ServiceSettings, load_settings
from simulator.broadcast import SensorBroadcaster
from simulator.faults import parse_fault
from simulator.simulation import EngineSimulation
from tests.service.test_service_mapping import USER_DBC

DURATION_S = 40.0
ESP, INTAKE = 0x120, 0x121  # EngineSpeedThrottle, IntakeManifold (engine.dbc)

FOREIGN_DBC = USER_DBC.replace(" SG_ TPS : 32|16@1+", " SG_ TPS : 39|16@0+").replace(
    " SG_ IAT : 16|16@1+ (0.01,-40) [-40|615.35]", " SG_ IAT : 16|16@1- (0.01,0) [-40|300]"
)
"""test_service_mapping.py's foreign ECU, with a big-endian and a signed signal."""

FOREIGN_SIGNALS = {
    "throttle_deg": {"signal": "DME1.TPS", "unit": "percent"},
    "manifold_pressure_bar": {"signal": "DME2.MAP", "unit": "kPa"},
    "manifold_temperature_k": {"signal": "DME2.IAT", "unit": "degC"},
    "engine_speed_krpm": {"signal": "DME1.RPM", "scale": 0.001},
}


def _frame(msg: can.Message, **change: object) -> can.Message:
    fields = {
        "timestamp": msg.timestamp,
        "arbitration_id": msg.arbitration_id,
        "data": bytes(msg.data),
        "is_extended_id": False,
    }
    fields.update(change)
    return can.Message(**fields)  # type: ignore[arg-type]


def _dirty(messages: list[can.Message], rng: random.Random) -> Iterator[can.Message]:
    """Every kind of bad input the checks know, and gaps, among the drive's frames."""
    for index, msg in enumerate(messages):
        t = msg.timestamp
        if 20.0 <= t < 23.0:
            continue  # a gap: lost communication
        if 30.0 <= t < 31.0 and msg.arbitration_id in (INTAKE, 809):
            continue  # one frame's signals stale while the others come
        if 33.0 <= t < 36.0:
            msg = _frame(msg, timestamp=t - 4.0)  # the clock goes back and on again
        roll = rng.random()
        if roll < 0.02:
            data = bytearray(msg.data)
            data[min(2, len(data) - 1)] ^= 0x5A
            yield _frame(msg, data=bytes(data))  # bad CRC (or a changed value, unprotected)
            continue
        if roll < 0.03:
            yield msg
            yield _frame(msg)  # the same frame again: a repeated alive counter
            continue
        if roll < 0.035:
            yield _frame(msg, data=bytes(msg.data)[:3])  # short
            continue
        if roll < 0.04:  # one byte more (the 6-byte message) or less
            data = bytes(msg.data)
            yield _frame(msg, data=data + b"\x00" if len(data) < 8 else data[:7])  # wrong length
            continue
        if index % 41 == 0:
            yield _frame(msg, arbitration_id=0x3A0, data=b"\x02\x41\x00")  # unknown ID
            yield _frame(msg, arbitration_id=0x7E8, data=b"\x04\x41\x0c\x1a\xf8")  # OBD
        if index % 97 == 5:
            yield _frame(msg, is_extended_id=True)  # a 29-bit ID
            yield _frame(msg, is_remote_frame=True, data=b"")
            yield _frame(msg, is_error_frame=True, data=b"")
        yield msg


def _write(path: Path, messages: Iterator[can.Message] | list[can.Message]) -> Path:
    with can.Logger(path) as logger:
        for msg in messages:
            logger.on_message_received(msg)
    return path


def _simulated_frames() -> list[can.Message]:
    """The broadcaster's frames of a drive (engine.dbc: CRC-8, counters, ambient)."""
    recorded: list[can.Message] = []

    class Keep(can.Listener):
        def on_message_received(self, msg: can.Message) -> None:
            recorded.append(msg)

    simulation = EngineSimulation(
        faults=[parse_fault("pressure-sensor:1.2@5")], noise_fraction=0.02, seed=5
    )
    with can.Bus(interface="virtual", channel="fast-replay-test") as bus:
        SensorBroadcaster(bus, simulation, speed=math.inf, recorders=[Keep()]).run_until(DURATION_S)
    return recorded


def _foreign_frames(db: cantools.database.can.Database, engine: list[can.Message]) -> list:
    """The same drive as a foreign ECU sends it: DME1 for each speed frame, DME2 for each
    manifold frame, in its own units, no protection."""
    engine_db = cantools.database.load_file(
        str(Path(replay_run.__file__).parents[2] / "dbc" / "engine.dbc")
    )
    out = []
    for msg in engine:
        if msg.arbitration_id == ESP:
            v = engine_db.decode_message(ESP, bytes(msg.data))
            signals = {"RPM": v["EngineSpeed"], "TPS": v["ThrottleAngle"] / 84.0 * 100.0}
            name = "DME1"
        elif msg.arbitration_id == INTAKE:
            v = engine_db.decode_message(INTAKE, bytes(msg.data))
            signals = {
                "MAP": v["ManifoldPressure"] * 100.0,
                "IAT": v["ManifoldTemperature"] - 273.15,
            }
            name = "DME2"
        else:
            continue
        message = db.get_message_by_name(name)
        data = message.encode(signals, strict=False)
        out.append(_frame(msg, arbitration_id=message.frame_id, data=data))
    return out


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("fast")
    engine = _simulated_frames()
    (folder / "ecu.dbc").write_text(FOREIGN_DBC)
    foreign = _foreign_frames(cantools.database.load_file(str(folder / "ecu.dbc")), engine)
    return {
        "clean": _write(folder / "clean.blf", engine),
        "dirty": _write(folder / "dirty.log", list(_dirty(engine, random.Random(7)))),
        "foreign": _write(folder / "foreign.log", list(_dirty(foreign, random.Random(8)))),
        "dbc": folder / "ecu.dbc",
    }


def _protected(dbc: Path) -> ServiceSettings:
    """engine.dbc, every frame protected, the ambient frame mapped (the defaults)."""
    return load_settings(state_dir=Path("."))


def _no_ambient(dbc: Path) -> ServiceSettings:
    """engine.dbc's two air-path frames only: the ambient frame is foreign traffic."""
    signals = {
        "throttle_deg": ("EngineSpeedThrottle.ThrottleAngle", "deg"),
        "manifold_pressure_bar": ("IntakeManifold.ManifoldPressure", "bar"),
        "manifold_temperature_k": ("IntakeManifold.ManifoldTemperature", "K"),
        "engine_speed_krpm": ("EngineSpeedThrottle.EngineSpeed", "rpm"),
    }
    return load_settings(
        state_dir=Path("."),
        sensor_signals={
            name: {"signal": ref, "unit": unit, "protected": True}
            for name, (ref, unit) in signals.items()
        },
    )


def _mixed(dbc: Path) -> ServiceSettings:
    """engine.dbc with the speed frame taken as unprotected (length and decode only)."""
    signals = {
        "throttle_deg": {"signal": "EngineSpeedThrottle.ThrottleAngle", "unit": "deg"},
        "manifold_pressure_bar": {
            "signal": "IntakeManifold.ManifoldPressure",
            "unit": "bar",
            "protected": True,
        },
        "manifold_temperature_k": {
            "signal": "IntakeManifold.ManifoldTemperature",
            "unit": "K",
            "protected": True,
        },
        "engine_speed_krpm": {"signal": "EngineSpeedThrottle.EngineSpeed", "unit": "rpm"},
        "ambient_pressure_bar": {"signal": "Ambient.BaroPressure", "unit": "bar"},
    }
    return load_settings(state_dir=Path("."), sensor_signals=signals)


def _foreign(dbc: Path) -> ServiceSettings:
    return load_settings(
        state_dir=Path("."),
        sensor_dbc=dbc,
        sensor_signals=FOREIGN_SIGNALS,
        throttle_full_travel_deg=84.0,
    )


CASES = {"protected": _protected, "no-ambient": _no_ambient, "mixed": _mixed}


def _report_text(path: Path, settings: ServiceSettings, fast: bool) -> str:
    report = replay_log(path, settings, fast=fast)
    return json.dumps(report.to_dict(), indent=1, allow_nan=False)


@pytest.mark.parametrize("batch", [replay_run.BATCH_FRAMES, 257])
@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("log", ["clean", "dirty"])
def test_the_fast_path_gives_the_same_report(
    logs: dict[str, Path], log: str, case: str, batch: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    settings = CASES[case](logs["dbc"])
    expected = _report_text(logs[log], settings, fast=False)
    monkeypatch.setattr(replay_run, "BATCH_FRAMES", batch)
    assert _report_text(logs[log], settings, fast=True) == expected
    report = json.loads(expected)
    assert report["counters"]["samples"] > 0
    if log == "dirty":
        counters = report["counters"]
        reasons = counters["bad_frames_by_reason"]
        assert reasons["length"] > 0 and reasons["counter"] > 0
        assert ("checksum" in reasons) == (case != "mixed" or reasons["checksum"] > 0)
        assert counters["ignored_frames"] > 0 and counters["gaps"] >= 2
        assert any(e["code"] == "U0100" for e in report["events"])


@pytest.mark.parametrize("batch", [replay_run.BATCH_FRAMES, 300])
def test_a_foreign_ecus_unprotected_frames_give_the_same_report(
    logs: dict[str, Path], batch: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    settings = _foreign(logs["dbc"])
    expected = _report_text(logs["foreign"], settings, fast=False)
    monkeypatch.setattr(replay_run, "BATCH_FRAMES", batch)
    assert _report_text(logs["foreign"], settings, fast=True) == expected
    counters = json.loads(expected)["counters"]
    assert counters["samples"] > 0 and counters["bad_frames_by_reason"]["length"] > 0
    assert "checksum" not in counters["bad_frames_by_reason"]


# --- the parts ---------------------------------------------------------------------------------

LAYOUTS = """VERSION ""

NS_ :

BS_:

BU_: A B

BO_ 512 Layouts: 8 A
 SG_ LittleU : 0|12@1+ (0.5,-10) [0|0] "" B
 SG_ LittleS : 12|9@1- (1,0) [0|0] "" B
 SG_ BigU : 23|10@0+ (0.1,3) [0|0] "" B
 SG_ BigS : 45|13@0- (0.25,0) [0|0] "" B
 SG_ Raw : 53|3@1+ (1,0) [0|0] "" B
 SG_ Flag : 56|1@1+ (1,0) [0|0] "" B
 SG_ Top : 57|7@1- (2,1) [0|0] "" B

BO_ 513 Floats: 8 A
 SG_ F32 : 0|32@1- (1,0) [0|0] "" B
 SG_ F32B : 39|32@0- (0.5,1) [0|0] "" B

SIG_VALTYPE_ 513 F32 : 1;
SIG_VALTYPE_ 513 F32B : 1;

BO_ 514 Short: 3 A
 SG_ Word : 7|16@0+ (1,0) [0|0] "" B
 SG_ Byte : 16|8@1- (1,0) [0|0] "" B
"""


def test_bulk_decode_is_cantools_decode_bit_for_bit() -> None:
    db = cantools.database.load_string(LAYOUTS, strict=False)
    rng = np.random.default_rng(3)
    for message in db.messages:
        decoder = BulkMessageDecoder(message)
        payloads = rng.integers(0, 256, size=(500, 8), dtype=np.uint8)
        payloads[:, message.length :] = 0
        got = decoder.decode(payloads)
        for row in range(len(payloads)):
            expected = message.decode(
                bytes(payloads[row, : message.length]), decode_choices=False, scaling=True
            )
            for name, value in expected.items():
                assert np.array_equal(np.float64(float(value)), got[name][row], equal_nan=True), (
                    message.name,
                    name,
                    row,
                )


def test_bulk_checksums_are_the_frame_checksum() -> None:
    rng = np.random.default_rng(4)
    payloads = rng.integers(0, 256, size=(200, 8), dtype=np.uint8)
    got = bulk_checksums(INTAKE, payloads, 8)
    assert [int(c) for c in got] == [frame_checksum(INTAKE, bytes(p)) for p in payloads]


def test_messages_not_decoded_in_bulk_say_why() -> None:
    db = cantools.database.load_string(
        'VERSION ""\nBU_: A\nBO_ 1 Mux: 8 A\n SG_ M M : 0|8@1+ (1,0) [0|0] "" A\n'
        ' SG_ X m1 : 8|8@1+ (1,0) [0|0] "" A\n',
        strict=False,
    )
    with pytest.raises(UnsupportedMessage, match="Mux.*multiplexed"):
        BulkMessageDecoder(db.messages[0])


def _stream(rng: random.Random, count: int) -> list[tuple[float, dict[str, float]]]:
    """Frames at jittered stamps: gaps, a clock going back, NaN stamps and values."""
    t, out = 3.21, []
    for index in range(count):
        t += rng.choice((0.01, 0.01, 0.02, 0.003, 0.4, 1.7)) if index % 37 else 0.01
        if index == count // 2:
            t -= 9.0
        stamp = math.nan if index % 211 == 7 else t
        names = rng.sample(["a", "b", "c", "d", "baro"], rng.randint(1, 3))
        values = {n: (math.nan if rng.random() < 0.02 else rng.gauss(1.0, 0.3)) for n in names}
        out.append((stamp, values))
    return out


@pytest.mark.parametrize("mode", list(SampleMode))
def test_add_many_is_add_frame_by_frame(mode: SampleMode) -> None:
    rng = random.Random(11)
    stream = _stream(rng, 3000)

    def assembler() -> SampleAssembler:
        return SampleAssembler(
            period_s=0.1 if mode is SampleMode.MEAN else 0.5,
            mode=mode,
            signals=tuple((n, 1.0) for n in "abcd"),
            optional_signals=(("baro", 2.0),),
        )

    one = assembler()
    expected = [(i, o) for i, (t, v) in enumerate(stream) for o in one.add(t, v)]
    bulk, got, first = assembler(), [], 0
    for size in (1, 5, 700, 1, 400, 2000):
        part = stream[first : first + size]
        times = np.array([t for t, _ in part])
        columns = {n: np.array([v.get(n, math.nan) for _, v in part]) for n in "abcd"}
        columns["baro"] = np.array([v.get("baro", math.nan) for _, v in part])
        got.extend((first + i, o) for i, o in bulk.add_many(times, columns))
        first += len(part)
    assert len(expected) > 100 and repr(got) == repr(expected)  # NaN as NaN


def test_replay_command_per_frame_writes_the_same_report(
    logs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    written = {}
    for option in ([], ["--per-frame"]):
        report = tmp_path / f"report{len(option)}.json"
        argv = ["replay", str(logs["dirty"]), "--no-plot", "--report", str(report), *option]
        assert service_main(argv) == 0, capsys.readouterr().err
        written[len(option)] = report.read_bytes()
    assert written[0] == written[1] and b'"U0100"' in written[0]
