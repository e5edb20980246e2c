"""The content of the ``FdiFaultStatus`` frame (0x3D0) and when to send it (pure).

The frame is modelled on a J1939 DM1: the lamp, the most recent active DTC with its status,
and what the monitors say of the current sample (fault type, Table 1 state, size, unknown-input
and lost-communication flags). While the monitors do not run (the trims' learning phase, a
transient) it names no fault family: ``FaultType`` says ``NotReady`` or ``NotSteady``, the
state is not available and the size 0, so that "not ready" reads apart from "no fault".

It is sent on change and at its cycle time (1000 ms, ``GenMsgSendType`` ``CyclicAndOnChange``
in the DBC). "Change" means a change of any field but the fault size: the size estimate moves
a little with every sample, and a frame at every sample would make the on-change rule a 2 Hz
cycle; the size rides along in every frame.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

from dbc.states import FaultFamily
from service.diagnostics.memory import DtcMemory

if TYPE_CHECKING:
    from service.classifier.online import Diagnosis

__all__ = [
    "FAULT_FRAME",
    "MilStatus",
    "DtcStatus",
    "FaultType",
    "CLASSIFIER_STATE_NOT_AVAILABLE",
    "FaultStatus",
    "fault_status",
    "FaultFramePacer",
]

FAULT_FRAME = "FdiFaultStatus"
CLASSIFIER_STATE_NOT_AVAILABLE = 31


class MilStatus(enum.IntEnum):
    OFF = 0
    ON = 1


class DtcStatus(enum.IntEnum):
    NONE = 0
    PENDING = 1
    CONFIRMED = 2
    PERMANENT = 3


class FaultType(enum.IntEnum):
    """The DBC's ``FaultType`` VAL_ table."""

    NONE = 0
    INTAKE_LEAK = 1
    EGR_STUCK = 2
    MANIFOLD_TEMPERATURE_SENSOR = 3
    MANIFOLD_PRESSURE_SENSOR = 4
    UNKNOWN = 5
    COMMUNICATION_LOST = 6
    NOT_READY = 7
    """The monitors are not ready: the baseline trims' learning phase, or the engine is not
    running (key on, engine off)."""
    NOT_STEADY = 8
    """The monitors wait for quasi-steady conditions (a transient)."""


_FAMILY_FAULT_TYPE = {
    FaultFamily.NONE: FaultType.NONE,
    FaultFamily.LEAK: FaultType.INTAKE_LEAK,
    FaultFamily.EGR: FaultType.EGR_STUCK,
    FaultFamily.TEMP_SENSOR: FaultType.MANIFOLD_TEMPERATURE_SENSOR,
    FaultFamily.PRESSURE_SENSOR: FaultType.MANIFOLD_PRESSURE_SENSOR,
}


@dataclass(frozen=True)
class FaultStatus:
    """The physical values of the frame's signals (counter and checksum are the codec's)."""

    mil: MilStatus = MilStatus.OFF
    dtc_status: DtcStatus = DtcStatus.NONE
    active_dtc: int = 0
    fault_type: FaultType = FaultType.NONE
    classifier_state: int = CLASSIFIER_STATE_NOT_AVAILABLE
    unknown_input: bool = False
    sensor_comm_lost: bool = False
    fault_size_percent: float = 0.0

    def signals(self) -> dict[str, float | int]:
        """For ``FrameCodec.encode("FdiFaultStatus", ...)``."""
        return {
            "MilStatus": int(self.mil),
            "DtcStatus": int(self.dtc_status),
            "ActiveDtc": self.active_dtc,
            "FaultType": int(self.fault_type),
            "ClassifierState": self.classifier_state,
            "UnknownInput": int(self.unknown_input),
            "SensorCommLost": int(self.sensor_comm_lost),
            "FaultSize": self.fault_size_percent,
        }

    def same_but_size(self, other: FaultStatus) -> bool:
        return replace(self, fault_size_percent=0.0) == replace(other, fault_size_percent=0.0)


def fault_status(
    diagnosis: Diagnosis | None,
    memory: DtcMemory,
    *,
    communication_lost: bool,
    size_percent: float | None = None,
    ready: bool = True,
    steady: bool = True,
    engine_running: bool = True,
) -> FaultStatus:
    """The frame's content from the latest diagnosis and the DTC memory; ``size_percent``
    is the reported fault size (default: the classifier's estimate), ``ready`` and ``steady``
    whether the monitors ran on that sample (``DiagnosisStep.ready`` / ``.steady``).

    ``diagnosis`` is None before the first classified sample. While communication is lost the
    classifier's fields say so (type 6, state not available), whatever the last diagnosis was;
    an unknown input says type 5; while the monitors do not run, type 7 or 8 and no state;
    with the engine not running (``engine_running`` False, key on), type 7 (not ready).
    """
    record = memory.most_recent_stored()
    if record is None:
        dtc_status, active = DtcStatus.NONE, 0
    elif record.confirmed:
        dtc_status, active = DtcStatus.CONFIRMED, record.dtc.value
    elif record.pending:
        dtc_status, active = DtcStatus.PENDING, record.dtc.value
    else:
        dtc_status, active = DtcStatus.PERMANENT, record.dtc.value
    frame = FaultStatus(
        mil=MilStatus.ON if memory.mil_on else MilStatus.OFF,
        dtc_status=dtc_status,
        active_dtc=active,
    )
    if communication_lost:
        return replace(frame, fault_type=FaultType.COMMUNICATION_LOST, sensor_comm_lost=True)
    if not engine_running:
        return replace(frame, fault_type=FaultType.NOT_READY)
    if diagnosis is None:
        return frame
    if not diagnosis.unknown and not (ready and steady):
        return replace(frame, fault_type=FaultType.NOT_STEADY if ready else FaultType.NOT_READY)
    size = diagnosis.size_estimate_percent if size_percent is None else size_percent
    return replace(
        frame,
        fault_type=FaultType.UNKNOWN if diagnosis.unknown else _FAMILY_FAULT_TYPE[diagnosis.family],
        classifier_state=diagnosis.state,
        unknown_input=diagnosis.unknown,
        fault_size_percent=size if math.isfinite(size) else 0.0,
    )


@dataclass
class FaultFramePacer:
    """Send on change (of anything but the size) and when a cycle has passed since the last."""

    cycle_s: float = 1.0
    _last_sent: FaultStatus | None = field(init=False, default=None)
    _last_sent_s: float = field(init=False, default=-math.inf)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.cycle_s) and self.cycle_s > 0):
            raise ValueError(f"fault frame cycle time {self.cycle_s!r} s must be > 0")

    def due(self, status: FaultStatus, now_s: float) -> bool:
        """Whether to send ``status`` now; if so it counts as sent."""
        changed = self._last_sent is None or not status.same_but_size(self._last_sent)
        if changed or now_s - self._last_sent_s >= self.cycle_s:
            self._last_sent, self._last_sent_s = status, now_s
            return True
        return False
