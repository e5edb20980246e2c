"""DTC codes and the DTC memory state machine: debouncing, MIL, permanent DTCs, freeze frame."""

import json
import math

import pytest
from obd.decoders import parse_dtc

from dbc.j2012 import Dtc, DtcFormatError
from dbc.states import STATES, FaultFamily
from service.diagnostics.dtc_table import (
    FAMILY_DTC,
    LOST_COMMUNICATION_DTC,
    dtc_for_family,
    family_for_dtc,
)
from service.diagnostics.live_values import LiveValues
from service.diagnostics.memory import (
    DEFAULT_SIZE_LIMITS_PERCENT,
    STATE_VERSION,
    DebounceConfig,
    DtcEventKind,
    DtcMemory,
    SampleVerdict,
)

P0401 = FAMILY_DTC[FaultFamily.EGR]
P2279 = FAMILY_DTC[FaultFamily.LEAK]
P0106 = FAMILY_DTC[FaultFamily.PRESSURE_SENSOR]
P0111 = FAMILY_DTC[FaultFamily.TEMP_SENSOR]

LIVE = LiveValues(
    manifold_pressure_bar=0.61,
    manifold_temperature_k=331.2,
    engine_speed_krpm=3.42,
    throttle_deg=30.0,
    intake_manifold_valid=True,
    engine_speed_throttle_valid=True,
)
STALE = LiveValues()

CONFIG = DebounceConfig(
    pending_after_samples=3,
    confirmed_after_samples=6,
    passed_after_samples=5,
    mil_off_after_passes=3,
    erase_after_passes=8,
)

EGR_50 = SampleVerdict.fault(FaultFamily.EGR, 48.5)
OK = SampleVerdict.fault_free()


def feed(memory, verdict, n, live=LIVE):
    events = []
    for _ in range(n):
        events += memory.record(verdict, live)
    return events


def kinds(events, dtc=None):
    return [e.kind for e in events if dtc is None or e.dtc == dtc]


# --- codes -----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "code, encoded",
    [("P0401", b"\x04\x01"), ("P2279", b"\x22\x79"), ("P0106", b"\x01\x06"),
     ("P0111", b"\x01\x11"), ("U0100", b"\xc1\x00"), ("C0123", b"\x41\x23"),
     ("B3FFF", b"\xbf\xff")],
)  # fmt: skip
def test_j2012_two_byte_encoding(code, encoded):
    dtc = Dtc.parse(code)
    assert dtc.to_bytes() == encoded
    assert Dtc.from_bytes(encoded) == dtc
    assert dtc.code == code
    # python-OBD's decoder reads our bytes as the same code.
    assert parse_dtc(tuple(encoded))[0].upper() == code  # it prints hex in lower case


def test_every_encoding_round_trips_and_agrees_with_python_obd():
    for value in range(1, 0x10000, 97):
        dtc = Dtc(value)
        assert Dtc.parse(dtc.code) == dtc
        assert parse_dtc(tuple(dtc.to_bytes()))[0].upper() == dtc.code


@pytest.mark.parametrize("text", ["P401", "X0401", "P4401", "P04G1", "", "P04011"])
def test_bad_dtc_text_is_named(text):
    with pytest.raises(DtcFormatError, match=repr(text)):
        Dtc.parse(text)


def test_bad_dtc_bytes():
    with pytest.raises(DtcFormatError, match="two bytes"):
        Dtc.from_bytes(b"\x04")
    with pytest.raises(DtcFormatError):
        Dtc(0)  # 00 00 is "no DTC"


def test_fault_family_table():
    assert {f: d.code for f, d in FAMILY_DTC.items()} == {
        FaultFamily.LEAK: "P2279",
        FaultFamily.EGR: "P0401",
        FaultFamily.PRESSURE_SENSOR: "P0106",
        FaultFamily.TEMP_SENSOR: "P0111",
    }
    assert LOST_COMMUNICATION_DTC.code == "U0100"
    for state in STATES[1:]:
        assert family_for_dtc(dtc_for_family(state.family)) is state.family
    assert family_for_dtc(LOST_COMMUNICATION_DTC) is None
    with pytest.raises(ValueError, match="none"):
        dtc_for_family(FaultFamily.NONE)
    assert all(d.text for d in (*FAMILY_DTC.values(), LOST_COMMUNICATION_DTC))


# --- debouncing ------------------------------------------------------------------------------


def test_one_faulty_sample_is_not_a_dtc():
    memory = DtcMemory(CONFIG)
    assert feed(memory, EGR_50, 1) == []
    feed(memory, OK, 20)
    assert memory.pending_dtcs() == memory.confirmed_dtcs() == memory.permanent_dtcs() == []
    assert memory.freeze_frame is None
    assert not memory.mil_on


def test_pending_then_confirmed_after_consecutive_faulty_samples():
    memory = DtcMemory(CONFIG)
    assert feed(memory, EGR_50, 2) == []
    events = feed(memory, EGR_50, 1)
    assert kinds(events) == [DtcEventKind.PENDING, DtcEventKind.FREEZE_FRAME_STORED]
    assert memory.pending_dtcs() == [P0401]
    assert memory.confirmed_dtcs() == [] and not memory.mil_on
    assert feed(memory, EGR_50, 2) == []
    events = feed(memory, EGR_50, 1)
    assert kinds(events) == [DtcEventKind.CONFIRMED]
    assert memory.confirmed_dtcs() == memory.permanent_dtcs() == [P0401]
    assert memory.pending_dtcs() == [P0401]  # still failing in this cycle
    assert memory.mil_on
    assert memory.most_recent_stored().dtc == P0401
    # Further faulty samples change nothing.
    assert feed(memory, EGR_50, 10) == []


def test_interrupted_fault_restarts_the_count():
    memory = DtcMemory(CONFIG)
    for _ in range(5):
        feed(memory, EGR_50, 2)
        feed(memory, OK, 1)
    assert memory.pending_dtcs() == []


def test_unknown_samples_neither_fail_nor_pass():
    memory = DtcMemory(CONFIG)
    feed(memory, EGR_50, 2)
    feed(memory, SampleVerdict.unknown(), 4)
    feed(memory, EGR_50, 1)
    assert memory.pending_dtcs() == [P0401]  # the streak went on across the unknown samples
    assert memory.record_of(P0401).pass_streak == 0


def test_freeze_frame_holds_the_first_dtc_and_its_conditions():
    memory = DtcMemory(CONFIG)
    feed(memory, EGR_50, 3)
    other_live = LiveValues(0.9, 340.0, 5.0, 60.0, True, True)
    feed(memory, SampleVerdict.fault(FaultFamily.LEAK, 10.2), 4, other_live)
    frame = memory.freeze_frame
    assert frame.dtc == P0401
    assert frame.live == LIVE
    assert frame.fault_size_percent == 48.5
    assert memory.pending_dtcs() == [P0401, P2279]
    # One more leak sample completes a passing run of the EGR monitor: its pending DTC is
    # gone, and the freeze frame with it (the leak came too late to store its own).
    feed(memory, SampleVerdict.fault(FaultFamily.LEAK, 10.2), 1, other_live)
    assert memory.pending_dtcs() == [P2279]
    assert memory.freeze_frame is None


def test_healing_mil_off_then_aging():
    memory = DtcMemory(CONFIG)
    feed(memory, EGR_50, 6)
    # First passing run (5 fault-free samples): no longer pending, MIL still on.
    events = feed(memory, OK, 5)
    assert kinds(events, P0401) == [DtcEventKind.PENDING_CLEARED]
    assert memory.mil_on and memory.confirmed_dtcs() == [P0401]
    # Third passing run: MIL off, the permanent DTC goes with it; the confirmed DTC stays.
    events = feed(memory, OK, 10)
    assert kinds(events, P0401) == [DtcEventKind.MIL_OFF, DtcEventKind.PERMANENT_ERASED]
    assert not memory.mil_on
    assert memory.permanent_dtcs() == []
    assert memory.confirmed_dtcs() == [P0401]
    assert memory.freeze_frame is not None
    # Eighth passing run: aged out, and its freeze frame with it.
    events = feed(memory, OK, 24)
    assert kinds(events, P0401) == []
    events = feed(memory, OK, 1)
    assert kinds(events, P0401) == [DtcEventKind.AGED_OUT]
    assert memory.confirmed_dtcs() == []
    assert memory.freeze_frame is None


def test_fault_recurring_while_healing_restarts_healing():
    memory = DtcMemory(CONFIG)
    feed(memory, EGR_50, 6)
    feed(memory, OK, 10)  # two passing runs
    feed(memory, EGR_50, 3)  # detected again: pending, the passing runs count from zero
    assert memory.pending_dtcs() == [P0401]
    assert memory.record_of(P0401).passes == 0
    feed(memory, OK, 10)
    assert memory.mil_on  # two runs only since the recurrence
    feed(memory, OK, 5)
    assert not memory.mil_on


def test_mil_relights_when_a_healed_dtc_is_confirmed_again():
    memory = DtcMemory(CONFIG)
    feed(memory, EGR_50, 6)
    feed(memory, OK, 15)
    assert not memory.mil_on and memory.confirmed_dtcs() == [P0401]
    events = feed(memory, EGR_50, 6)
    assert DtcEventKind.CONFIRMED in kinds(events)
    assert memory.mil_on and memory.permanent_dtcs() == [P0401]


def test_operation_cycles_count_as_passing_runs():
    memory = DtcMemory(CONFIG)
    feed(memory, EGR_50, 6)
    memory.end_operation_cycle()  # the cycle it failed in is no passing run
    assert memory.pending_dtcs() == [P0401]
    for cycle in range(3):
        feed(memory, OK, 2)  # shorter than a sample-counted run
        events = memory.end_operation_cycle()
        if cycle == 0:
            assert kinds(events, P0401) == [DtcEventKind.PENDING_CLEARED]
    assert not memory.mil_on
    # A cycle in which the monitor did not run is no passing run.
    before = memory.record_of(P0401).passes
    feed(memory, SampleVerdict.unknown(), 3)
    memory.end_operation_cycle()
    assert memory.record_of(P0401).passes == before


def test_a_cycle_with_a_sample_counted_run_is_not_counted_twice():
    memory = DtcMemory(CONFIG)
    feed(memory, EGR_50, 6)
    feed(memory, OK, 7)  # one run counted by samples, two samples over
    memory.end_operation_cycle()
    assert memory.record_of(P0401).passes == 1


def test_debouncing_restarts_in_a_new_cycle():
    memory = DtcMemory(CONFIG)
    feed(memory, EGR_50, 2)
    memory.end_operation_cycle()
    feed(memory, EGR_50, 2)
    assert memory.pending_dtcs() == []


# --- service 04 and permanent DTCs -----------------------------------------------------------


def test_clear_keeps_permanent_until_the_monitor_passes():
    memory = DtcMemory(CONFIG)
    feed(memory, EGR_50, 6)
    events = memory.clear()
    assert kinds(events) == [DtcEventKind.CLEARED]
    assert memory.confirmed_dtcs() == memory.pending_dtcs() == []
    assert memory.freeze_frame is None
    assert not memory.mil_on
    assert memory.permanent_dtcs() == [P0401]
    assert not memory.monitor_result(FaultFamily.EGR).completed
    memory.clear()  # clearing again does not erase it
    assert memory.permanent_dtcs() == [P0401]
    # Samples in which the monitor does not run do not erase it either.
    feed(memory, SampleVerdict.unknown(), 20)
    assert memory.permanent_dtcs() == [P0401]
    feed(memory, OK, 4)
    assert memory.permanent_dtcs() == [P0401]
    events = feed(memory, OK, 1)  # the monitor has run and passed
    assert kinds(events, P0401) == [DtcEventKind.PERMANENT_ERASED]
    assert memory.permanent_dtcs() == []


def test_fault_back_after_clear_is_confirmed_again_and_permanent_stays():
    memory = DtcMemory(CONFIG)
    feed(memory, EGR_50, 6)
    memory.clear()
    feed(memory, EGR_50, 6)
    assert memory.confirmed_dtcs() == memory.permanent_dtcs() == [P0401]
    assert memory.freeze_frame.dtc == P0401


# --- lost communication ----------------------------------------------------------------------


def test_lost_communication_sets_u0100_and_stops_the_air_path_monitors():
    memory = DtcMemory(CONFIG)
    feed(memory, EGR_50, 2)
    feed(memory, SampleVerdict.lost_communication(), 6, STALE)
    assert memory.confirmed_dtcs() == [LOST_COMMUNICATION_DTC]
    frame = memory.freeze_frame
    assert frame.dtc == LOST_COMMUNICATION_DTC and frame.fault_size_percent is None
    assert not frame.live.intake_manifold_valid
    # The EGR streak survives the gap: its monitor did not run.
    assert memory.record_of(P0401).fail_streak == 2
    feed(memory, SampleVerdict.unknown(), 15, LIVE)  # frames back: U0100 passes
    assert memory.record_of(LOST_COMMUNICATION_DTC).mil is False


def test_verdict_validation():
    with pytest.raises(ValueError, match="communication"):
        SampleVerdict(FaultFamily.NONE, communication_lost=True)
    with pytest.raises(ValueError, match="finite"):
        SampleVerdict.fault(FaultFamily.LEAK, math.nan)


# --- mode 06 results and timers --------------------------------------------------------------


def test_monitor_results_carry_the_size_estimate_with_limits():
    memory = DtcMemory(CONFIG)
    assert memory.monitor_result(FaultFamily.LEAK).completed is False
    assert memory.monitor_result(FaultFamily.LEAK).test_value_percent == 0.0
    feed(memory, SampleVerdict.fault(FaultFamily.PRESSURE_SENSOR, -19.4), 1)
    pressure = memory.monitor_result(FaultFamily.PRESSURE_SENSOR)
    assert pressure.completed
    assert (pressure.test_value_percent, pressure.min_percent, pressure.max_percent) == (
        -19.4,
        -5.0,
        5.0,
    )
    assert not pressure.passed
    egr = memory.monitor_result(FaultFamily.EGR)
    assert egr.completed and egr.test_value_percent == 0.0 and egr.passed
    assert (egr.min_percent, egr.max_percent) == (0.0, 12.5)
    # Readiness needs a whole passing run or a detection, not one sample.
    assert not memory.monitor_complete(FaultFamily.EGR)
    feed(memory, OK, 5)
    assert memory.monitor_complete(FaultFamily.EGR)


def test_timers_since_clear_and_with_mil_on():
    memory = DtcMemory(DebounceConfig(pending_after_samples=1, confirmed_after_samples=2))
    feed(memory, EGR_50, 1)
    assert memory.mil_on_s == 0.0
    feed(memory, EGR_50, 3)
    assert memory.mil_on_s == pytest.approx(3 * 0.5)
    assert memory.since_clear_s == pytest.approx(4 * 0.5)
    memory.clear()
    assert memory.mil_on_s == memory.since_clear_s == 0.0


def test_config_errors_name_the_field():
    with pytest.raises(ValueError, match="pending_after_samples"):
        DebounceConfig(pending_after_samples=0)
    with pytest.raises(ValueError, match="confirmed_after_samples"):
        DebounceConfig(pending_after_samples=5, confirmed_after_samples=4)
    with pytest.raises(ValueError, match="erase_after_passes"):
        DebounceConfig(mil_off_after_passes=5, erase_after_passes=4)
    with pytest.raises(ValueError, match="sample_period_s"):
        DebounceConfig(sample_period_s=0)
    with pytest.raises(ValueError, match="egr"):
        DebounceConfig(size_limits_percent={**DEFAULT_SIZE_LIMITS_PERCENT, FaultFamily.EGR: (3, 1)})
    with pytest.raises(ValueError, match="no limits for 'leak'"):
        DebounceConfig(size_limits_percent={FaultFamily.EGR: (0.0, 1.0)})


# --- persistence -----------------------------------------------------------------------------


def test_state_round_trips_through_json_and_carries_on():
    memory = DtcMemory(CONFIG)
    feed(memory, EGR_50, 6)
    feed(memory, SampleVerdict.fault(FaultFamily.TEMP_SENSOR, 9.7), 4)
    data = json.loads(json.dumps(memory.to_dict(), allow_nan=False))
    assert data["version"] == STATE_VERSION
    restored = DtcMemory.from_dict(data, CONFIG)
    assert restored.to_dict() == memory.to_dict()
    assert restored.freeze_frame == memory.freeze_frame
    # Both go on identically: two more faulty samples confirm P0111 in each.
    for m in (memory, restored):
        assert kinds(feed(m, SampleVerdict.fault(FaultFamily.TEMP_SENSOR, 9.7), 2), P0111) == [
            DtcEventKind.CONFIRMED
        ]
    assert restored.to_dict() == memory.to_dict()
    assert memory.copy().to_dict() == memory.to_dict()


def test_stale_freeze_frame_round_trips():
    memory = DtcMemory(CONFIG)
    feed(memory, SampleVerdict.lost_communication(), 3, STALE)
    text = json.dumps(memory.to_dict(), allow_nan=False)
    assert DtcMemory.from_dict(json.loads(text)).freeze_frame == memory.freeze_frame


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda d: d.update(version=99), "version 99"),
        (lambda d: d.pop("records"), "records"),
        (lambda d: d["records"][0].update(dtc="P0999"), "not one this ECU monitors"),
        (lambda d: d["records"][0].update(pending="yes"), "pending"),
        (lambda d: d["records"][0].update(passes=-1), "passes"),
        (lambda d: d["records"][0].update(dtc="bad"), "bad DTC"),
        (lambda d: d.update(freeze_frame=[1]), "freeze_frame"),
        (lambda d: d.update(sequence="x"), "sequence"),
    ],
)
def test_bad_state_is_a_clear_value_error(mutate, message):
    memory = DtcMemory(CONFIG)
    feed(memory, EGR_50, 6)
    data = json.loads(json.dumps(memory.to_dict()))
    mutate(data)
    with pytest.raises(ValueError, match=message):
        DtcMemory.from_dict(data, CONFIG)


def test_live_values_validity_and_their_json():
    with pytest.raises(ValueError, match="intake manifold"):
        LiveValues(intake_manifold_valid=True)
    with pytest.raises(ValueError, match="engine speed"):
        LiveValues(0.6, 330.0, math.inf, 30.0, True, True)
    half = LiveValues(0.6, 330.0, intake_manifold_valid=True)
    data = json.loads(json.dumps(half.to_dict(), allow_nan=False))
    assert data["engine_speed_krpm"] is None
    assert LiveValues.from_dict(data).to_dict() == half.to_dict()
    with pytest.raises(ValueError, match="throttle_deg"):
        LiveValues.from_dict({**data, "throttle_deg": "30"})
    with pytest.raises(ValueError, match="intake_manifold_valid"):
        LiveValues.from_dict({**data, "intake_manifold_valid": 1})
