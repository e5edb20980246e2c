"""Several faults at once in the DTC memory and the fault frame (issue 21): each fault its own
DTC, size (mode 06) and freeze frame; an unidentified one P1111 with its residuals; the
FdiFaultStatus frames name them in turn, encoded and decoded through the DBC (cantools)."""

from dbc import load_engine_database
from dbc.codec import FrameCodec
from dbc.j2012 import Dtc
from dbc.states import FaultFamily
from service.diagnostics.dtc_table import FAMILY_DTC, UNIDENTIFIED_FAULT_DTC
from service.diagnostics.fault_frame import (
    FAULT_FRAME,
    DtcStatus,
    FaultFramePacer,
    FaultStatus,
    FaultType,
    fault_statuses,
)
from service.diagnostics.live_values import LiveValues
from service.diagnostics.memory import DebounceConfig, DtcEventKind, DtcMemory, SampleVerdict

CODEC = FrameCodec(load_engine_database())
LIVE = LiveValues(0.55, 325.0, 3.1, 27.0, True, True)
LEAK, TEMP = FAMILY_DTC[FaultFamily.LEAK], FAMILY_DTC[FaultFamily.TEMP_SENSOR]
TWO = SampleVerdict(
    FaultFamily.LEAK, 12.0, also=((FaultFamily.TEMP_SENSOR, -15.0),), unidentified=False
)


def test_two_faults_each_confirm_their_own_dtc_size_and_freeze_frame() -> None:
    memory = DtcMemory()
    events = [e for _ in range(10) for e in memory.record(TWO, LIVE)]
    confirmed = [e.dtc for e in events if e.kind is DtcEventKind.CONFIRMED]
    assert sorted(str(d) for d in confirmed) == ["P0111", "P2279"]
    assert memory.monitor_result(FaultFamily.LEAK).test_value_percent == 12.0
    assert memory.monitor_result(FaultFamily.TEMP_SENSOR).test_value_percent == -15.0
    assert not memory.monitor_result(FaultFamily.LEAK).passed
    leak_frame, temp_frame = memory.freeze_frame_of(LEAK), memory.freeze_frame_of(TEMP)
    assert leak_frame is not None and temp_frame is not None
    assert (leak_frame.fault_size_percent, temp_frame.fault_size_percent) == (12.0, -15.0)
    assert memory.freeze_frame is not None and memory.freeze_frame.dtc in (LEAK, TEMP)
    # A later sample with only the leak fails only the leak's monitor: the sensor's passes.
    memory.record(SampleVerdict(FaultFamily.LEAK, 12.0, unidentified=False), LIVE)
    assert memory.record_of(TEMP).fail_streak == 0
    assert memory.record_of(LEAK).fail_streak == 11


def test_unidentified_sets_p1111_with_its_residuals_and_survives_a_restart() -> None:
    memory = DtcMemory(DebounceConfig(pending_after_samples=2, confirmed_after_samples=4))
    residuals = (0.031, -0.004, -0.052, 0.088)
    odd = SampleVerdict(None, unidentified=True, residuals=residuals)
    for _ in range(4):
        memory.record(odd, LIVE)
    assert memory.confirmed_dtcs() == [UNIDENTIFIED_FAULT_DTC]
    assert str(UNIDENTIFIED_FAULT_DTC) == "P1111"
    frame = memory.freeze_frame_of(UNIDENTIFIED_FAULT_DTC)
    assert frame is not None and frame.residuals == residuals
    restored = DtcMemory.from_dict(memory.to_dict(), memory.config)
    again = restored.freeze_frame_of(UNIDENTIFIED_FAULT_DTC)
    assert again is not None and again.residuals == residuals
    # Table 1 monitors did not run on unidentified samples.
    assert not memory.record_of(LEAK).ran_this_cycle
    # A classified sample passes P1111 (ten of them clear its pending status).
    for _ in range(10):
        memory.record(SampleVerdict(FaultFamily.NONE, unidentified=False), LIVE)
    assert not memory.record_of(UNIDENTIFIED_FAULT_DTC).pending


def test_an_older_state_file_without_per_dtc_freeze_frames_loads() -> None:
    memory = DtcMemory()
    for _ in range(3):
        memory.record(SampleVerdict.fault(FaultFamily.EGR, 60.0), LIVE)
    state = memory.to_dict()
    del state["freeze_frames"]
    restored = DtcMemory.from_dict(state)
    frame = restored.freeze_frame_of(Dtc.parse("P0401"))
    assert frame is not None and frame.fault_size_percent == 60.0


def test_fault_frames_name_both_faults_in_turn_through_the_dbc() -> None:
    memory = DtcMemory()
    for _ in range(10):
        memory.record(TWO, LIVE)
    first = FaultStatus(fault_type=FaultType.INTAKE_LEAK, classifier_state=2, fault_count=1)
    frames = fault_statuses(first, TWO, memory)
    assert len(frames) == 2
    decoded = [CODEC.decode(0x3D0, CODEC.encode(FAULT_FRAME, f.signals(), 0)) for f in frames]
    assert [(d["FaultIndex"], d["FaultCount"]) for d in decoded] == [(0, 2), (1, 2)]
    assert [d["ActiveDtc"] for d in decoded] == [LEAK.value, TEMP.value]
    assert [d["DtcStatus"] for d in decoded] == [int(DtcStatus.CONFIRMED)] * 2
    assert decoded[1]["FaultType"] == int(FaultType.MANIFOLD_TEMPERATURE_SENSOR)
    assert decoded[1]["ClassifierState"] == 31  # the classifier named the leak only
    assert round(decoded[1]["FaultSize"], 2) == -15.0
    # One per cycle, in turn; a change sends the first at once.
    pacer = FaultFramePacer(cycle_s=1.0)
    sent = [pacer.due(frames, t) for t in (0.0, 0.5, 1.0, 2.0, 3.0)]
    assert [None if s is None else s.fault_index for s in sent] == [0, None, 1, 0, 1]
    only_leak = (frames[0],)
    changed = pacer.due(only_leak, 3.1)
    assert changed is not None and changed.fault_index == 0


def test_an_unidentified_sample_reads_unknown_in_the_frame() -> None:
    memory = DtcMemory()
    odd = SampleVerdict(None, unidentified=True, residuals=(0.0, 0.0, 0.1, 0.1))
    for _ in range(10):
        memory.record(odd, LIVE)
    (frame,) = fault_statuses(FaultStatus(fault_type=FaultType.NONE), odd, memory)
    decoded = CODEC.decode(0x3D0, CODEC.encode(FAULT_FRAME, frame.signals(), 1))
    assert decoded["FaultType"] == int(FaultType.UNKNOWN)
    assert decoded["ActiveDtc"] == UNIDENTIFIED_FAULT_DTC.value
    assert (decoded["UnknownInput"], decoded["FaultCount"]) == (1, 1)
