import pytest

from dbc.codec import (
    AliveCounterCheck,
    FrameChecksumError,
    FrameDecodeError,
    FrameLengthError,
    crc8_sae_j1850,
)


def test_crc8_check_value():
    # The published check value of CRC-8/SAE-J1850.
    assert crc8_sae_j1850(b"123456789") == 0x4B


def test_database_cycle_times(codec):
    assert codec.message("EngineSpeedThrottle").cycle_time == 10
    assert codec.message("IntakeManifold").cycle_time == 20
    assert codec.message("Ambient").cycle_time == 100  # production ECUs: 100-1000 ms
    assert codec.message("FdiFaultStatus").cycle_time == 1000


def test_round_trip_within_resolution(codec):
    payload = codec.encode(
        "IntakeManifold", {"ManifoldPressure": 0.59873, "ManifoldTemperature": 331.712}, 7
    )
    values = codec.decode(0x121, payload)
    assert values["IM_AliveCounter"] == 7
    assert values["ManifoldPressure"] == pytest.approx(0.59873, abs=0.0001 / 2 + 1e-12)
    assert values["ManifoldTemperature"] == pytest.approx(331.712, abs=0.01 / 2 + 1e-9)


def test_ambient_frame_round_trip_and_protection(codec):
    message = codec.message("Ambient")
    assert (message.frame_id, message.length, message.senders) == (0x122, 8, ["ENGINE"])
    assert codec.counter_signal(0x122) == "AMB_AliveCounter"
    payload = codec.encode("Ambient", {"BaroPressure": 0.79512, "AmbientTemperature": 253.147}, 11)
    values = codec.decode(0x122, payload)
    assert values["AMB_AliveCounter"] == 11
    assert values["BaroPressure"] == pytest.approx(0.79512, abs=0.0001 / 2 + 1e-12)
    assert values["AmbientTemperature"] == pytest.approx(253.147, abs=0.01 / 2 + 1e-9)
    with pytest.raises(FrameChecksumError):
        codec.decode(0x121, payload)  # the frame ID is in the CRC: not valid on another ID
    assert payload[6:] == b"\x00\x00"  # bytes 6-7 unused


def test_out_of_range_values_saturate(codec):
    payload = codec.encode("EngineSpeedThrottle", {"EngineSpeed": -5.0, "ThrottleAngle": 120}, 0)
    values = codec.decode(0x120, payload)
    assert values["EngineSpeed"] == 0
    assert values["ThrottleAngle"] == pytest.approx(90)


def test_rejects_bad_frames(codec):
    good = codec.encode("EngineSpeedThrottle", {"EngineSpeed": 3000, "ThrottleAngle": 30}, 1)
    with pytest.raises(FrameLengthError):
        codec.decode(0x120, good[:7])
    corrupted = bytes([good[0]]) + bytes([good[1] ^ 0x10]) + good[2:]
    with pytest.raises(FrameChecksumError):
        codec.decode(0x120, corrupted)
    with pytest.raises(FrameChecksumError):  # the same bytes on another ID fail the check
        codec.decode(0x121, good)
    with pytest.raises(FrameDecodeError):
        codec.decode(0x555, good)


def test_alive_counter_check():
    check = AliveCounterCheck()
    assert check.accept(14)
    assert check.accept(15)
    assert check.accept(0)
    assert not check.accept(0)  # frozen sender
    assert check.repeats == 1
    assert check.accept(5)  # frames lost: accepted, counted
    assert check.jumps == 1
