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

**Several faults at once** (issue 21: two faults, service/diagnostics/isolation.py): the
sample's faults are reported one per frame, in turn (:func:`fault_statuses`, paced by
:class:`FaultFramePacer`): ``FaultCount`` says how many the sample shows, ``FaultIndex``
which one this frame describes (0 first, the classifier's own family), and ``ActiveDtc`` /
``DtcStatus`` are that fault's own DTC where it is stored. On a change the first is sent at
once, then the next at each cycle, so with two faults each is named every 2 s. Both signals
sit in bits the frame left unused (43-47), so a receiver of the older layout decodes every
other signal as before (and sees one fault at a time).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

from dbc.j2012 import Dtc
from dbc.states import FaultFamily
from service.diagnostics.dtc_table import FAMILY_DTC, UNIDENTIFIED_FAULT_DTC
from service.diagnostics.memory import DtcMemory, DtcRecord, SampleVerdict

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
    "fault_statuses",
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
    """The monitors are not ready: the baseline trims' learning phase, the engine is not
    running (key on, engine off), or ambient not ready (baro not learnt, an implausible
    ambient sensor)."""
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
    fault_count: int = 0
    """How many faults the current sample shows (two faults at once: 2; no fault: 0)."""
    fault_index: int = 0
    """Which of them this frame describes (0-based)."""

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
            "FaultCount": self.fault_count,
            "FaultIndex": self.fault_index,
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
    dtc_status, active = _dtc_fields(memory.most_recent_stored())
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
        fault_count=0 if diagnosis.unknown or diagnosis.family is FaultFamily.NONE else 1,
    )


def _dtc_fields(record: DtcRecord | None) -> tuple[DtcStatus, int]:
    if record is None:
        return DtcStatus.NONE, 0
    if record.confirmed:
        return DtcStatus.CONFIRMED, record.dtc.value
    if record.pending:
        return DtcStatus.PENDING, record.dtc.value
    return DtcStatus.PERMANENT, record.dtc.value


def fault_statuses(
    frame: FaultStatus, verdict: SampleVerdict | None, memory: DtcMemory
) -> tuple[FaultStatus, ...]:
    """One frame per fault the sample's ``verdict`` shows, from :func:`fault_status`'s
    ``frame``: where the two-fault / unknown test changed the classifier's decision, each
    family found (the first keeps the classifier's state only if it is the classifier's
    family; a further one has none, 31), or Unknown for an unidentified sample; each with
    its own DTC and status where that DTC is stored. Otherwise just ``frame``."""
    if verdict is None or frame.fault_type in (
        FaultType.COMMUNICATION_LOST,
        FaultType.NOT_READY,
        FaultType.NOT_STEADY,
    ):
        return (frame,)
    if verdict.unidentified:
        status, active = _dtc_fields(_stored(memory, UNIDENTIFIED_FAULT_DTC))
        if active == 0:
            status, active = frame.dtc_status, frame.active_dtc
        return (
            replace(
                frame,
                fault_type=FaultType.UNKNOWN,
                classifier_state=CLASSIFIER_STATE_NOT_AVAILABLE,
                unknown_input=True,
                fault_size_percent=0.0,
                fault_count=1,
                dtc_status=status,
                active_dtc=active,
            ),
        )
    found: list[FaultFamily] = []
    if verdict.family is not None and verdict.family is not FaultFamily.NONE:
        found.append(verdict.family)
    found += [family for family, _ in verdict.also]
    if not found:
        return (replace(frame, fault_type=FaultType.NONE, fault_count=0),)
    out = []
    for index, family in enumerate(found):
        size = verdict.size_of(family) or 0.0
        same = _FAMILY_FAULT_TYPE[family] is frame.fault_type
        status, active = _dtc_fields(_stored(memory, FAMILY_DTC[family]))
        if active == 0:
            status, active = frame.dtc_status, frame.active_dtc
        out.append(
            replace(
                frame,
                fault_type=_FAMILY_FAULT_TYPE[family],
                classifier_state=frame.classifier_state if same else CLASSIFIER_STATE_NOT_AVAILABLE,
                fault_size_percent=size if math.isfinite(size) else 0.0,
                fault_count=len(found),
                fault_index=index,
                dtc_status=status,
                active_dtc=active,
            )
        )
    return tuple(out)


def _stored(memory: DtcMemory, dtc: Dtc) -> DtcRecord | None:
    record = memory.record_of(dtc)
    return record if record.stored or record.permanent else None


@dataclass
class FaultFramePacer:
    """Send on change (of anything but the size) and when a cycle has passed since the last;
    several faults (a sequence of statuses) are sent one per cycle, in turn."""

    cycle_s: float = 1.0
    _last_sent: tuple[FaultStatus, ...] | None = field(init=False, default=None)
    _last_sent_s: float = field(init=False, default=-math.inf)
    _next_index: int = field(init=False, default=0)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.cycle_s) and self.cycle_s > 0):
            raise ValueError(f"fault frame cycle time {self.cycle_s!r} s must be > 0")

    def due(self, status: FaultStatus | Sequence[FaultStatus], now_s: float) -> FaultStatus | None:
        """The status to send now (it then counts as sent), or None."""
        statuses = (status,) if isinstance(status, FaultStatus) else tuple(status)
        if not statuses:
            raise ValueError("no fault status to pace")
        last = self._last_sent
        changed = (
            last is None
            or len(last) != len(statuses)
            or not all(a.same_but_size(b) for a, b in zip(last, statuses, strict=True))
        )
        if changed:
            self._next_index = 0
        elif now_s - self._last_sent_s < self.cycle_s:
            return None
        chosen = statuses[self._next_index % len(statuses)]
        self._next_index = (self._next_index + 1) % len(statuses)
        self._last_sent, self._last_sent_s = statuses, now_s
        return chosen
