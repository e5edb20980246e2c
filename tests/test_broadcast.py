"""The sensor-frame broadcaster: schedule, encoding, and frames on a python-can virtual bus."""

from __future__ import annotations

import pytest

from dbc import load_engine_database
from dbc.codec import FrameCodec
from simulator.broadcast import (
    CyclicFrame,
    FrameSchedule,
    SensorFrameEncoder,
    cyclic_frames,
)


@pytest.fixture(scope="module")
def database():
    return load_engine_database()


@pytest.fixture(scope="module")
def codec(database):
    return FrameCodec(database)


# -- the schedule, pure ----------------------------------------------------------------------


def test_sensor_frames_come_from_the_dbc(database):
    frames = cyclic_frames(database)
    assert [(f.name, f.frame_id, f.cycle_ms) for f in frames] == [
        (m.name, m.frame_id, m.cycle_time)
        for m in sorted(database.messages, key=lambda m: m.frame_id)
        if "ENGINE" in m.senders
    ]
    assert {f.name for f in frames} == {"EngineSpeedThrottle", "IntakeManifold"}


def test_schedule_counts_match_cycle_times_over_simulated_time(database):
    schedule = FrameSchedule.from_database(database)
    assert schedule.tick_ms == 10
    counts: dict[str, int] = {}
    for t_ms in schedule.ticks(0, 10_000):
        for frame in schedule.due_at(t_ms):
            counts[frame.name] = counts.get(frame.name, 0) + 1
    # [0, 10 s] inclusive of both ends: 10 s / cycle + 1
    assert counts == {"EngineSpeedThrottle": 1001, "IntakeManifold": 501}


def test_schedule_between_and_off_ticks():
    schedule = FrameSchedule((CyclicFrame("A", 1, 20), CyclicFrame("B", 2, 50)))
    assert schedule.tick_ms == 10
    assert [f.name for f in schedule.due_at(100)] == ["A", "B"]
    assert [f.name for f in schedule.due_at(50)] == ["B"]
    assert schedule.due_at(10) == ()
    assert schedule.first_tick_at_or_after(0.0123 * 1000) == 20
    assert schedule.first_tick_at_or_after(30.0) == 30
    assert list(schedule.ticks(15, 45)) == [20, 30, 40]
    with pytest.raises(ValueError, match="cycle time"):
        FrameSchedule((CyclicFrame("C", 3, 0),))


def test_cyclic_frames_of_a_sender_without_any(database):
    with pytest.raises(ValueError, match="no cyclic frames sent by NOBODY"):
        cyclic_frames(database, "NOBODY")


# -- encoding, pure --------------------------------------------------------------------------


def test_encoder_counters_step_per_frame_and_checksums_hold(database, codec):
    encoder = SensorFrameEncoder(codec)
    (speed_frame, manifold_frame) = cyclic_frames(database)
    signals = {
        "EngineSpeed": 3012.3,
        "ThrottleAngle": 30.0,
        "ManifoldPressure": 0.61,
        "ManifoldTemperature": 331.0,
    }
    counters = []
    for _ in range(20):
        payload = encoder.encode(speed_frame, signals)
        counters.append(codec.decode(speed_frame.frame_id, payload)["EST_AliveCounter"])
    assert counters == [k % 16 for k in range(20)]
    # each frame ID has its own counter
    payload = encoder.encode(manifold_frame, signals)
    decoded = codec.decode(manifold_frame.frame_id, payload)  # raises on a bad checksum
    assert decoded["IM_AliveCounter"] == 0
    assert database.decode_message(manifold_frame.frame_id, payload)[
        "ManifoldPressure"
    ] == pytest.approx(0.61, abs=0.00005)
