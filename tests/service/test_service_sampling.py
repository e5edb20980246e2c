"""Sample assembly and sensor-frame reception, through the real codec and a virtual bus."""

import logging
import math
import time
import uuid

import can
import pytest

from dbc import load_engine_database
from dbc.codec import FrameCodec
from service.assembly import configure, prepare_state_dir
from service.bus.frames_rx import RateLimitedLog, SensorFrameListener
from service.bus.sampling import (
    Sample,
    SampleAssembler,
    SampleMode,
    WallClockWatchdog,
)
from service.settings import SettingsError, load_settings

SPEED_THROTTLE = {"EngineSpeed": 3000.0, "ThrottleAngle": 30.0}
MANIFOLD = {"ManifoldPressure": 0.6, "ManifoldTemperature": 330.0}


def feed(assembler, t_end_s, speed=lambda t: 3000.0, skip_manifold_after=math.inf):
    """Frames as the engine sends them: 0x120 every 10 ms, 0x121 every 20 ms."""
    outcomes = []
    for tick in range(int(round(t_end_s * 100)) + 1):
        t = tick / 100
        outcomes += assembler.add(t, {"EngineSpeed": speed(t), "ThrottleAngle": 30.0})
        if tick % 2 == 0 and t < skip_manifold_after:
            outcomes += assembler.add(t, MANIFOLD)
    return outcomes


def test_one_sample_per_period_with_the_period_mean():
    assembler = SampleAssembler(period_s=0.5)
    outcomes = feed(assembler, 2.0, speed=lambda t: 1000.0 * t)
    assert [type(o) for o in outcomes] == [Sample] * 4
    first = outcomes[0]
    assert (first.start_s, first.end_s) == (0.0, 0.5)
    assert first.frame_counts == (50, 25, 25, 50)
    # mean of 0, 10, ..., 490 rpm, in krpm
    assert first.engine_speed_krpm == pytest.approx(0.245)
    assert first.manifold_pressure_bar == pytest.approx(0.6)
    assert first.x_raw[0] == pytest.approx(30.0)


def test_latest_mode_takes_the_last_value_of_the_period():
    assembler = SampleAssembler(period_s=0.5, mode=SampleMode.LATEST)
    outcomes = feed(assembler, 1.0, speed=lambda t: 1000.0 * t)
    assert outcomes[0].engine_speed_krpm == pytest.approx(0.49)


def test_a_signal_that_stops_makes_periods_stale_and_recovers():
    assembler = SampleAssembler(period_s=0.5, stale_timeout_s=0.25)
    outcomes = feed(assembler, 3.0, skip_manifold_after=1.0)
    kinds = [type(o).__name__ for o in outcomes]
    # The last manifold frame is at 0.98 s: the period ending at 1.0 s is fine, the one
    # ending at 1.5 s is 0.52 s after it, past the 0.25 s timeout, so stale from then on.
    assert kinds[:2] == ["Sample", "Sample"]
    assert all(k == "StaleSignals" for k in kinds[2:])
    assert outcomes[2].signals == ("ManifoldPressure", "ManifoldTemperature")
    # The manifold frames come back: samples resume at once.
    more = []
    for tick in range(301, 420):
        t = tick / 100
        more += assembler.add(t, SPEED_THROTTLE)
        more += assembler.add(t, MANIFOLD)
    assert isinstance(more[-1], Sample)


def test_clock_restarts_when_time_goes_back():
    assembler = SampleAssembler(period_s=0.5)
    feed(assembler, 10.0)
    assert assembler.period_start_s == 10.0
    assert assembler.add(0.0, SPEED_THROTTLE) == []
    assert assembler.period_start_s == 0.0


def test_bad_parameters_are_refused():
    with pytest.raises(ValueError, match="period"):
        SampleAssembler(period_s=0)
    with pytest.raises(ValueError, match="stale"):
        SampleAssembler(stale_timeout_s=-1)


def test_wall_clock_watchdog():
    watchdog = WallClockWatchdog(timeout_s=1.0)
    assert not watchdog.expired(100.0)
    watchdog.feed(100.0)
    assert not watchdog.expired(100.9)
    assert watchdog.expired(101.1)


def test_listener_uses_good_frames_and_counts_bad_ones():
    codec = FrameCodec(load_engine_database())
    received = []
    listener = SensorFrameListener(codec, lambda fid, t, v: received.append((fid, t, v)))
    channel = f"rx-{uuid.uuid4()}"
    with (
        can.Bus(interface="virtual", channel=channel, preserve_timestamps=True) as tx,
        can.Bus(interface="virtual", channel=channel) as rx,
    ):
        notifier = can.Notifier(rx, [listener])
        good = [codec.encode(0x120, SPEED_THROTTLE, n) for n in range(3)]
        frames = [
            (0x120, good[0]),
            (0x120, good[0]),  # repeated alive counter: frozen sender
            (0x120, good[1][:5]),  # short
            (0x120, bytes([good[2][0] ^ 1]) + good[2][1:]),  # bad checksum
            (0x121, good[2]),  # right bytes, wrong ID: checksum covers the ID
            (0x7DF, b"\x02\x01\x00"),  # other traffic
            (0x120, good[2]),
        ]
        for i, (fid, data) in enumerate(frames):
            tx.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False, timestamp=i))
        deadline = 200
        while listener.frames + listener.bad_frames + listener.ignored < len(frames) and deadline:
            time.sleep(0.01)
            deadline -= 1
        notifier.stop()
    assert listener.frames == 2
    assert [t for _, t, _ in received] == [0.0, 6.0]
    assert received[1][2]["EngineSpeed"] == pytest.approx(3000.0)
    assert dict(listener.bad_by_reason) == {"counter": 1, "length": 1, "checksum": 2}
    assert listener.ignored == 1
    assert listener.counter_jumps == 1  # 0 -> 2: the frame with counter 1 was lost


def test_settings_errors_name_the_setting(tmp_path):
    with pytest.raises(SettingsError, match="sample_period_s .*--sample-period-s"):
        load_settings(sample_period_s=0)
    with pytest.raises(SettingsError, match="VIN never contains I, O or Q"):
        configure(load_settings(vin="1HGCM82633A00435I"))
    bad_file = tmp_path / "fdi.toml"
    bad_file.write_text("pending_after_samples = [\n")
    with pytest.raises(SettingsError, match=str(bad_file)):
        load_settings(config_file=bad_file)
    good_file = tmp_path / "good.toml"
    good_file.write_text("[fdi-service]\npending_after_samples = 2\nconfirmed_after_samples = 4\n")
    settings = load_settings(config_file=good_file, confirmed_after_samples=5)
    assert (settings.pending_after_samples, settings.confirmed_after_samples) == (2, 5)


def test_environment_overrides_the_file_and_cli_overrides_both(tmp_path, monkeypatch):
    config = tmp_path / "fdi.json"
    config.write_text('{"stale_timeout_s": 0.4, "erase_after_passes": 7}')
    monkeypatch.setenv("FDI_STALE_TIMEOUT_S", "0.3")
    settings = load_settings(config_file=config)
    assert (settings.stale_timeout_s, settings.erase_after_passes) == (0.3, 7)
    assert load_settings(config_file=config, stale_timeout_s=0.2).stale_timeout_s == 0.2
    state = tmp_path / "a" / "b"
    assert prepare_state_dir(load_settings(state_dir=state)).is_dir()


def test_a_jump_of_the_stamps_gives_one_stale_outcome():
    assembler = SampleAssembler(period_s=0.5)
    feed(assembler, 1.4)
    outcomes = assembler.add(1.7e9, SPEED_THROTTLE)
    assert [type(o).__name__ for o in outcomes] == ["Sample", "StaleSignals"]
    assert outcomes[1].end_s == 1.7e9


def test_bad_frame_log_is_rate_limited(caplog):
    now = [0.0]
    limited = RateLimitedLog(logging.getLogger("test.rate"), interval_s=5.0, clock=lambda: now[0])
    with caplog.at_level(logging.WARNING, logger="test.rate"):
        for i in range(100):
            now[0] = i * 0.01
            limited.warning("bad frame %d", i)
        now[0] = 6.0
        limited.warning("bad frame %d", 100)
    assert [r.getMessage() for r in caplog.records] == [
        "bad frame 0",
        "bad frame 100 (99 more since the last report)",
    ]
