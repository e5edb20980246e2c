"""FdiFaultStatus content from the real DTC memory, encoded by the DBC codec, and its pacing."""

from dataclasses import replace

import numpy as np
import pytest

from dbc import load_engine_database
from dbc.codec import FrameCodec
from dbc.states import STATES, FaultFamily, state_by_slug
from service.classifier.online import Diagnosis
from service.diagnostics.fault_frame import (
    FAULT_FRAME,
    DtcStatus,
    FaultFramePacer,
    FaultStatus,
    FaultType,
    fault_status,
)
from service.diagnostics.live_values import LiveValues
from service.diagnostics.memory import DebounceConfig, DtcMemory, SampleVerdict

CODEC = FrameCodec(load_engine_database())


def test_lost_communication_and_permanent_only_status():
    memory = DtcMemory(DebounceConfig(pending_after_samples=1, confirmed_after_samples=2))
    for _ in range(2):
        memory.record(SampleVerdict.fault(FaultFamily.EGR, 80.0), LiveValues())
    status = fault_status(None, memory, communication_lost=True)
    assert (status.dtc_status, status.active_dtc, int(status.mil)) == (
        DtcStatus.CONFIRMED,
        0x0401,
        1,
    )
    assert (status.fault_type, status.sensor_comm_lost) == (FaultType.COMMUNICATION_LOST, True)
    assert status.classifier_state == 31  # not available: no sample
    memory.clear()  # service 04: only the permanent DTC remains
    after = fault_status(None, memory, communication_lost=False)
    assert (after.dtc_status, after.active_dtc, int(after.mil)) == (DtcStatus.PERMANENT, 0x0401, 0)
    decoded = CODEC.decode(0x3D0, CODEC.encode(FAULT_FRAME, after.signals(), 3))
    assert (decoded["DtcStatus"], decoded["ActiveDtc"], decoded["FFS_AliveCounter"]) == (
        3,
        0x0401,
        3,
    )


def test_sent_on_change_but_not_for_the_size_alone_and_every_cycle():
    pacer = FaultFramePacer(cycle_s=1.0)
    status = FaultStatus(classifier_state=0)
    assert pacer.due(status, 0.0)
    assert not pacer.due(replace(status, fault_size_percent=1.5), 0.3)
    assert pacer.due(replace(status, classifier_state=13), 0.4)
    assert not pacer.due(replace(status, classifier_state=13), 1.3)
    assert pacer.due(replace(status, classifier_state=13), 1.5)
    with pytest.raises(ValueError, match="cycle time"):
        FaultFramePacer(cycle_s=0)


def _leak_10() -> Diagnosis:
    """The classifier's decision of a 10 % leak."""
    state = state_by_slug("leak-10")
    return Diagnosis(
        state=state.index,
        family=state.family,
        size_percent=state.size_percent,
        size_estimate_percent=10.0,
        outputs=np.zeros(len(STATES)),
        residuals=np.zeros(len(STATES)),
        fired=True,
        unknown=False,
    )


@pytest.mark.parametrize(
    ("ready", "steady", "expected"),
    [
        (False, True, ("NotReady", "NotAvailable")),
        (False, False, ("NotReady", "NotAvailable")),
        (True, False, ("NotSteady", "NotAvailable")),
        (True, True, ("IntakeLeak", "Leakage 10%")),
    ],
)
def test_no_fault_family_while_the_monitors_do_not_run(ready, steady, expected):
    """The classifier names a leak; the frame names it only when the monitors ran on the
    sample, and says why not otherwise, as the DBC's value table reads it."""
    leak = _leak_10()
    status = fault_status(
        leak, DtcMemory(), communication_lost=False, size_percent=9.6, ready=ready, steady=steady
    )
    decoded = CODEC.database.decode_message(
        FAULT_FRAME, CODEC.encode(FAULT_FRAME, status.signals(), 0), decode_choices=True
    )
    assert (str(decoded["FaultType"]), str(decoded["ClassifierState"])) == expected
    assert decoded["FaultSize"] == pytest.approx(9.6 if ready and steady else 0.0)
    assert decoded["UnknownInput"] == 0


@pytest.mark.parametrize("last", [None, "leak-10"])
def test_not_ready_while_the_engine_is_not_running(last):
    """Key on, engine off: whatever the last diagnosis was (or none yet), the frame says
    NotReady, names no family and no size, and no lost communication."""
    diagnosis = None if last is None else _leak_10()
    status = fault_status(diagnosis, DtcMemory(), communication_lost=False, engine_running=False)
    decoded = CODEC.database.decode_message(
        FAULT_FRAME, CODEC.encode(FAULT_FRAME, status.signals(), 0), decode_choices=True
    )
    assert (str(decoded["FaultType"]), str(decoded["ClassifierState"])) == (
        "NotReady",
        "NotAvailable",
    )
    assert decoded["FaultSize"] == 0.0 and decoded["SensorCommLost"] == 0
