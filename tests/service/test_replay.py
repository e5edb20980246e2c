"""``fdi-service replay``: a recorded drive gives the DTCs the live service gave on it.

One simulator run with a manifold pressure sensor reading 20 % over from t = 5 s (2 % noise)
goes on a python-can ``virtual`` bus to the real service, and is recorded at the same time,
frame for frame, by python-can's own ``can.Logger`` in five formats (the broadcaster's
recorders, as ``engine-sim run --log`` does). Each log is replayed and must give the live
run's DTC events at the same engine time, within one sample period. A dirtied copy of the
candump log (foreign traffic, a gap, broken frames, garbled lines) is diagnosed and counted.
"""

from __future__ import annotations

import json
import math
import re
import tempfile
import uuid
from dataclasses import dataclass
from pathlib import Path

import can
import pytest

from service.cli import main as service_main
from service.replay.log_source import LogReadError
from service.replay.run import replay_log
from service.runtime import SampleReport, Service
from service.settings import load_settings
from simulator.broadcast import SensorBroadcaster
from simulator.cli import main as sim_main
from simulator.faults import parse_fault
from simulator.simulation import EngineSimulation

FAULT = "pressure-sensor:1.2@5"
DURATION_S = 30.0
FORMATS = (".log", ".asc", ".blf", ".trc", ".csv")


@dataclass
class Drive:
    logs: dict[str, Path]
    live_events: list[tuple[float, str, str | None]]  # (engine time, kind, code)
    period_s: float


@pytest.fixture(scope="module")
def drive(tmp_path_factory: pytest.TempPathFactory) -> Drive:
    folder = tmp_path_factory.mktemp("drive")
    logs = {suffix: folder / f"drive{suffix}" for suffix in FORMATS}
    recorders = [can.Logger(path) for path in logs.values()]
    channel = f"replay-{uuid.uuid4().hex[:8]}"
    engine_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    service_bus = can.Bus(interface="virtual", channel=channel)
    settings = load_settings(state_dir=folder / "state")
    service = Service(service_bus, settings)
    live: list[tuple[float, str, str | None]] = []

    def observe(report: SampleReport) -> None:
        live.extend(
            (report.end_s, e.kind.value, e.dtc.code if e.dtc else None) for e in report.events
        )

    service.add_observer(observe)
    simulation = EngineSimulation(faults=[parse_fault(FAULT)], noise_fraction=0.02, seed=3)
    broadcaster = SensorBroadcaster(engine_bus, simulation, speed=math.inf, recorders=recorders)
    service.start()
    try:
        broadcaster.run_until(DURATION_S)
        assert service.wait_for_sample(DURATION_S, timeout_s=30.0)
    finally:
        service.stop()
        engine_bus.shutdown()
        service_bus.shutdown()
        for recorder in recorders:
            recorder.stop()
    return Drive(logs, live, settings.sample_period_s)


def _timeline(events: list[tuple[float, str, str | None]]) -> list[tuple[str, str | None]]:
    return [(kind, code) for _, kind, code in events]


def test_the_live_run_set_the_dtc(drive: Drive) -> None:
    kinds = _timeline(drive.live_events)
    assert ("pending", "P0106") in kinds and ("confirmed", "P0106") in kinds


@pytest.mark.parametrize("suffix", FORMATS)
def test_replay_gives_the_live_dtcs_at_the_same_engine_time(drive: Drive, suffix: str) -> None:
    settings = load_settings(state_dir=Path("."))
    report = replay_log(drive.logs[suffix], settings)
    # The live run's events up to its last diagnosed sample; the replay then ends the
    # operation cycle, as the service's stop does (the observer does not see that).
    replayed = [(e.t_s, e.kind, e.code) for e in report.events]
    assert _timeline(replayed[: len(drive.live_events)]) == _timeline(drive.live_events)
    for (live_t, _, _), (replay_t, _, _) in zip(drive.live_events, replayed, strict=False):
        assert abs(live_t - replay_t) <= drive.period_s
    confirmed = report.first("P0106", "confirmed")
    assert confirmed is not None and confirmed.size_percent == pytest.approx(20.0, abs=5.0)
    assert report.dtcs["confirmed"] == ["P0106"]
    counters = report.counters
    assert counters["records"] == counters["frames"] + counters["ignored_frames"] > 0
    assert counters["bad_frames"] == counters["unreadable_records"] == 0
    # the simulator's ambient frame (0x122) is ignored by a service that does not map it
    ambient = sum(1 for m in can.LogReader(drive.logs[suffix]) if m.arbitration_id == 0x122)
    assert counters["ignored_frames"] in (0, ambient)
    assert counters["samples"] == pytest.approx(DURATION_S / drive.period_s, abs=1)


def _dirty_copy(source: Path, target: Path) -> dict[str, int]:
    """The log with OBD and foreign frames added, 3 s of sensor frames cut out, frames with
    a flipped byte or a short payload, and garbled lines; returns how many of each."""
    made = {"foreign": 0, "corrupt": 0, "short": 0, "garbled": 0}
    messages = []
    for index, msg in enumerate(can.LogReader(source)):
        if 20.0 <= msg.timestamp < 23.0:
            continue  # the gap
        if msg.arbitration_id == 0x122:
            continue  # the ambient frame: only the air-path frames here
        if index % 50 == 0:
            foreign_id = 0x7E8 if index % 100 == 0 else 0x3A0
            messages.append(
                can.Message(
                    timestamp=msg.timestamp,
                    arbitration_id=foreign_id,
                    data=b"\x02\x41\x00",
                    is_extended_id=False,
                )
            )
            made["foreign"] += 1
        if index % 97 == 13:
            data = bytearray(msg.data)
            data[2] ^= 0x5A  # the CRC-8 no longer fits
            msg = can.Message(
                timestamp=msg.timestamp,
                arbitration_id=msg.arbitration_id,
                data=data,
                is_extended_id=False,
            )
            made["corrupt"] += 1
        elif index == 777:
            msg = can.Message(
                timestamp=msg.timestamp,
                arbitration_id=msg.arbitration_id,
                data=msg.data[:3],
                is_extended_id=False,
            )
            made["short"] += 1
        messages.append(msg)
    with can.Logger(target) as logger:
        for msg in messages:
            logger.on_message_received(msg)
    lines = target.read_text().splitlines()
    for at in (100, 2000):
        lines.insert(at, "(12.3) vcan0 this is not a frame")
        made["garbled"] += 1
    target.write_text("\n".join(lines) + "\n")
    return made


def test_foreign_traffic_gaps_and_corrupt_frames_are_counted_not_refused(
    drive: Drive, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    dirty = tmp_path / "dirty.log"
    made = _dirty_copy(drive.logs[".log"], dirty)
    report_path, plot_path = tmp_path / "r.json", tmp_path / "r.png"
    code = service_main(
        ["replay", str(dirty), "--report", str(report_path), "--plot", str(plot_path)]
    )
    out = capsys.readouterr().out
    assert code == 0, out
    report = json.loads(report_path.read_text())
    counters = report["counters"]
    assert counters["ignored_frames"] == made["foreign"]
    assert counters["bad_frames_by_reason"] == {
        "checksum": made["corrupt"],
        "length": made["short"],
    }
    assert counters["unreadable_records"] == made["garbled"]
    assert counters["gaps"] == 1 and counters["stale_periods"] >= 1
    kinds = [(e["kind"], e["code"]) for e in report["events"]]
    assert ("confirmed", "P0106") in kinds
    assert ("pending", "U0100") in kinds  # the gap: lost communication, as live
    lost = next(e for e in report["events"] if e["code"] == "U0100")
    assert 20.0 <= lost["t_s"] <= 23.5
    stale = [s for s in report["samples"] if s["state"] == "no sample"]
    assert stale and all(s["inputs"] is None for s in stale)
    assert plot_path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "P0106 confirmed" in out and f"report     {report_path}" in out


def test_report_next_to_the_log_and_json_output(
    drive: Drive, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = tmp_path / "drive.blf"
    log.write_bytes(drive.logs[".blf"].read_bytes())
    code = service_main(["replay", str(log), "--json", "--no-plot"])
    assert code == 0
    printed = json.loads(capsys.readouterr().out)
    written = json.loads((tmp_path / "drive.blf.report.json").read_text())
    assert printed == written
    assert printed["dtcs"]["confirmed"] == ["P0106"]
    assert not (tmp_path / "drive.blf.report.png").exists()


def test_mf4_when_asammdf_is_installed(drive: Drive, tmp_path: Path) -> None:
    pytest.importorskip("asammdf")
    log = tmp_path / "drive.mf4"
    with can.Logger(log) as logger:
        for msg in can.LogReader(drive.logs[".blf"]):
            logger.on_message_received(msg)
    report = replay_log(log, load_settings(state_dir=Path(".")))
    assert report.dtcs["confirmed"] == ["P0106"]


@pytest.mark.parametrize(
    ("name", "content", "message"),
    [
        ("missing.log", None, "missing.log: no such file"),
        ("drive.txt", "hello\n", "not a CAN log python-can reads (suffix .txt"),
    ],
)
def test_bad_logs_name_themselves(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], name: str, content: str | None, message: str
) -> None:
    path = tmp_path / name
    if content is not None:
        path.write_text(content)
    with pytest.raises(LogReadError, match=re.escape(message)):
        replay_log(path, load_settings(state_dir=Path(".")))
    assert service_main(["replay", str(path)]) == 2
    assert message in capsys.readouterr().err


def test_engine_sim_run_records_a_log(tmp_path: Path) -> None:
    logs = [tmp_path / "run.log", tmp_path / "run.asc"]
    argv = ["run", "-i", "virtual", "--speed", "max", "--duration", "2"]
    for log in logs:
        argv += ["--log", str(log)]
    assert sim_main(argv) == 0
    for log in logs:
        frames = list(can.LogReader(log))
        # 0x120 every 10 ms, 0x121 every 20 ms and 0x122 every 100 ms over 2 s, stamped
        # with engine time
        assert {f.arbitration_id for f in frames} == {0x120, 0x121, 0x122}
        assert len(frames) == pytest.approx(321, abs=3)
        assert frames[-1].timestamp == pytest.approx(2.0, abs=0.02)


def test_engine_sim_run_refuses_an_unknown_log_format(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as stop:
        sim_main(["run", "-i", "virtual", "--duration", "1", "--log", str(tmp_path / "x.xyz")])
    assert stop.value.code == 2
    assert "--log" in capsys.readouterr().err


def test_wall_clock_stamps_are_shown_from_the_log_start(
    drive: Drive, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A recording of a real bus carries Unix time; the timeline is the same, shown from the
    log's first frame."""
    shifted = tmp_path / "wall.log"
    origin = 1_765_000_000.0
    with can.Logger(shifted) as logger:
        for msg in can.LogReader(drive.logs[".log"]):
            msg.timestamp += origin
            logger.on_message_received(msg)
    engine = replay_log(drive.logs[".log"], load_settings(state_dir=Path(".")))
    wall = replay_log(shifted, load_settings(state_dir=Path(".")))
    assert wall.time_origin_s == origin and engine.time_origin_s == 0.0
    assert [(e.kind, e.code) for e in wall.events] == [(e.kind, e.code) for e in engine.events]
    for a, b in zip(wall.events, engine.events, strict=True):
        assert a.t_s - origin == pytest.approx(b.t_s, abs=1e-3)
    confirmed = engine.first("P0106", "confirmed")
    assert confirmed is not None
    assert f"t={confirmed.t_s:9.2f} s  P0106 confirmed" in "\n".join(wall.text_lines())


@pytest.mark.parametrize("suffix", [".log", ".blf"])
def test_progress_bar_runs_to_the_file_size(
    drive: Drive, suffix: str, capsys: pytest.CaptureFixture[str]
) -> None:
    replay_log(drive.logs[suffix], load_settings(state_dir=Path(".")), progress=True)
    bar = capsys.readouterr().err.replace("\r", "\n").splitlines()
    size_kb = drive.logs[suffix].stat().st_size / 1000
    final = [line for line in bar if line.startswith(f"drive{suffix}: 100%")]
    assert final, bar[-3:]
    assert f"{size_kb:.0f}k" in final[-1] or f"{size_kb:.1f}k" in final[-1], final[-1]


def test_the_replay_and_the_live_service_fed_the_same_frames_agree_exactly(drive: Drive) -> None:
    """The frames of a recorded log, sent on a ``virtual`` bus with their stamps to the real
    service (watchdog off: the log's time is simulated), and the same log replayed: the same
    samples (period ends, inputs, decided state), the same DTC events at the same engine
    time, the same DTC memory at the end. Both are built by service/assembly.py; this shows
    that the threads and the bus add nothing and lose nothing. (A gap in the frames is where
    they would part: live, its stale outcome is one period and the wall-clock watchdog adds
    the others; the replay, whose only clock is the stamps, counts each period of it.)"""
    log = drive.logs[".blf"]
    channel = f"equivalence-{uuid.uuid4().hex[:8]}"
    sender = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    service_bus = can.Bus(interface="virtual", channel=channel)
    with tempfile.TemporaryDirectory() as state:
        service = Service(service_bus, load_settings(state_dir=state, watchdog_timeout_s=0.0))
        reports: list[SampleReport] = []
        service.add_observer(reports.append)
        service.start()
        try:
            last_s = 0.0
            for msg in can.LogReader(log):
                sender.send(msg)
                last_s = msg.timestamp
            assert service.wait_for_sample(math.floor(last_s / 0.5) * 0.5, timeout_s=30.0)
        finally:
            service.stop()
            sender.shutdown()
            service_bus.shutdown()
    replay = replay_log(log, load_settings(state_dir=Path(".")))

    def state(report: SampleReport) -> str:
        diagnosis = report.diagnosis
        if report.sample is None or diagnosis is None:
            return "no sample"
        return "unknown" if diagnosis.unknown else diagnosis.family.value

    live_samples = [
        (r.end_s, None if r.sample is None else r.sample.x_raw, state(r)) for r in reports
    ]
    replayed_samples = [(s.t_s, s.inputs, s.state) for s in replay.samples]
    assert len(live_samples) == replay.counters["samples"] > 50
    assert live_samples == replayed_samples
    live_events = [
        (r.end_s, e.kind.value, e.dtc.code if e.dtc else None) for r in reports for e in r.events
    ]
    replayed_events = [(e.t_s, e.kind, e.code) for e in replay.events]
    assert ("confirmed", "P0106") in [(kind, code) for _, kind, code in live_events]
    # The replay goes on to end the operation cycle, as the service's stop does (unobserved).
    assert replayed_events[: len(live_events)] == live_events
    memory = service.memory
    assert replay.dtcs == {
        "confirmed": [d.code for d in memory.confirmed_dtcs()],
        "pending": [d.code for d in memory.pending_dtcs()],
        "permanent": [d.code for d in memory.permanent_dtcs()],
    }
    assert service.counters.samples == replay.counters["samples"]
    assert service.counters.dtc_events == replay.counters["dtc_events"] - (
        len(replayed_events) - len(live_events)
    )
