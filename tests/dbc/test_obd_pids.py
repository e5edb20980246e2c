"""The mode 01 PID contract (dbc/obd_pids.py) and the poll plan built on it
(service/bus/polled_pids.py): scalings against J1979's worked values, bitmaps, multi-PID
answers, and an ECU that lacks a PID."""

from __future__ import annotations

import pytest

from dbc.obd_pids import (
    Mode01Error,
    bitmap_pids_for,
    decode_pid,
    encode_pid,
    split_mode01_response,
    support_bitmap,
    supported_in_bitmap,
)
from service.bus.polled_pids import PollPlanError, plan_poll, supported_pids


def test_scalings_of_the_j1979_examples():
    assert decode_pid(0x0C, bytes.fromhex("1a f8")) == 1726.0  # (256 * 26 + 248) / 4
    assert encode_pid(0x0C, 1726.0) == bytes.fromhex("1a f8")
    assert decode_pid(0x0F, b"\x50") == 40.0 and encode_pid(0x0F, -45.0) == b"\x00"
    assert decode_pid(0x11, b"\xff") == pytest.approx(100.0) and encode_pid(0x11, 120) == b"\xff"
    with pytest.raises(Mode01Error, match="0x0C"):
        decode_pid(0x0C, b"\x01")


def test_bitmaps_and_the_ranges_to_read():
    bitmap = support_bitmap(0x00, [0x0B, 0x0C, 0x0F, 0x11, 0x33])
    assert bitmap == bytes.fromhex("00 32 80 01")  # 0x20 marked: the next range is there
    assert supported_in_bitmap(0x00, bitmap) == [0x0B, 0x0C, 0x0F, 0x11, 0x20]
    assert bitmap_pids_for([0x0C]) == (0x00,)
    assert bitmap_pids_for([0x20]) == (0x00,)
    assert bitmap_pids_for([0x33, 0x46]) == (0x00, 0x20, 0x40)


def test_a_multi_pid_answer_splits_by_the_pids_lengths():
    payload = bytes.fromhex("41 0c 1a f8 0b 3d 11 5a")
    assert split_mode01_response(payload, [0x0B, 0x0C, 0x11]) == {
        0x0C: bytes.fromhex("1a f8"),
        0x0B: b"\x3d",
        0x11: b"\x5a",
    }
    with pytest.raises(Mode01Error, match="cut short"):
        split_mode01_response(payload[:-1], [0x0B, 0x0C, 0x11])
    with pytest.raises(Mode01Error, match="not asked"):
        split_mode01_response(payload, [0x0B, 0x0C])
    with pytest.raises(Mode01Error, match="NRC 0x22"):
        split_mode01_response(b"\x7f\x01\x22", [0x0C])


def test_the_poll_plan_converts_to_the_classifier_units_and_needs_the_four_inputs():
    plan = plan_poll({0x0B, 0x0C, 0x0F, 0x11, 0x46}, throttle_full_travel_deg=84.0)
    assert plan.pids == (0x11, 0x0B, 0x0F, 0x0C, 0x46)  # 0x33 not supported: not asked
    inputs = plan.inputs(bytes.fromhex("41 11 ff 0b 64 0f 28 0c 2e e0 46 28"))
    assert inputs == pytest.approx(
        {
            "throttle_deg": 84.0,
            "manifold_pressure_bar": 1.0,
            "manifold_temperature_k": 273.15,
            "engine_speed_krpm": 3.0,
            "ambient_temperature_k": 273.15,
        }
    )
    with pytest.raises(PollPlanError, match=r"0x0F \(manifold_temperature_k\)"):
        plan_poll(supported_pids({0x00: support_bitmap(0x00, [0x0B, 0x0C, 0x11])}))
