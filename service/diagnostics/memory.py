"""DTC memory as an OBD-II ECU keeps it: debouncing, MIL, permanent DTCs, freeze frame, mode 06.

Pure state machine: :meth:`DtcMemory.record` takes one classified sample (a
:class:`SampleVerdict`) and the live values at that moment, and returns what changed;
:meth:`DtcMemory.end_operation_cycle` closes an operation (drive) cycle; :meth:`DtcMemory.clear`
is service 04. No files, clocks or threads: the caller persists :meth:`to_dict` when
:meth:`record` reports a change (service/state_store.py).

One monitor per DTC of service/diagnostics/dtc_table.py. For each sample a monitor either
*fails* (the classifier decides its fault family; for U0100 the sensor frames are stale; for
P1110 a baseline trim is held at its bound), *passes* (the sample is classified and decides
anything else; for P1110 the trims are within their bounds), or *does not run* (the
classifier cannot decide: an unknown input, the engine not running, or no sample because
communication is lost; P1110 also with raw features, which have no trims). U0100 runs only
once the sensor frames have been seen alive (a period with a sample) in the operation cycle,
as production ECUs enable their lost-communication monitors: a service started before the
engine ECU (key on, the ECU still booting, a bench not yet sending) stores no U0100; after
that, a loss is a fault. The ambient sensors' codes (P2226-P2230, P0070-P0074) are monitors
of their own: each sample carries their plausibility checks' results
(``SampleVerdict.ambient_results``), failing, passing or, where absent, not run. The rules
(docs/obd.md maps them onto OBD-II's drive-cycle rules):

- ``pending_after_samples`` consecutive failing samples: the DTC is *pending* (mode 07) and,
  if no freeze frame is held, the freeze frame is stored;
- ``confirmed_after_samples`` consecutive failing samples: *confirmed* (mode 03), the MIL is
  commanded on and a *permanent* DTC (mode 0A) is stored;
- a *passing run* is ``passed_after_samples`` consecutive passing samples, or an operation
  cycle that ends with the monitor having run and not failed and no passing run counted yet;
  the first passing run clears *pending*; ``mil_off_after_passes`` consecutive passing runs
  turn the MIL off and erase the permanent DTC; ``erase_after_passes`` erase the confirmed
  DTC and its freeze frame (aging);
- service 04 (:meth:`clear`) erases pending and confirmed DTCs, the freeze frame and the
  monitor results, never a permanent DTC: that one is erased only by the monitor's next
  passing run.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from dbc.j2012 import Dtc
from dbc.states import FaultFamily
from service.diagnostics.dtc_table import (
    ADAPTATION_LIMIT_DTC,
    AMBIENT_DTCS,
    FAMILY_DTC,
    LOST_COMMUNICATION_DTC,
    MAP_THROTTLE_CORRELATION_DTC,
    UNIDENTIFIED_FAULT_DTC,
    family_for_dtc,
)
from service.diagnostics.live_values import LiveValues

__all__ = [
    "STATE_VERSION",
    "DebounceConfig",
    "DEFAULT_SIZE_LIMITS_PERCENT",
    "SampleVerdict",
    "FreezeFrame",
    "MonitorResult",
    "DtcRecord",
    "DtcEventKind",
    "DtcEvent",
    "DtcMemory",
    "MONITORED_DTCS",
]

STATE_VERSION = 1
"""Version of the :meth:`DtcMemory.to_dict` layout; :meth:`DtcMemory.from_dict` refuses others."""

MONITORED_DTCS: tuple[Dtc, ...] = (
    *FAMILY_DTC.values(),
    LOST_COMMUNICATION_DTC,
    ADAPTATION_LIMIT_DTC,
    UNIDENTIFIED_FAULT_DTC,
    *AMBIENT_DTCS,
    MAP_THROTTLE_CORRELATION_DTC,
)

# Mode 06 limits on the estimated fault size: half the smallest Table 1 fault of each family
# (leak 5 %, EGR 25 % closed, sensors +/-10 %), so that a size test would pass a healthy
# engine and fail the smallest fault the classifier is trained on.
DEFAULT_SIZE_LIMITS_PERCENT: dict[FaultFamily, tuple[float, float]] = {
    FaultFamily.LEAK: (0.0, 2.5),
    FaultFamily.EGR: (0.0, 12.5),
    FaultFamily.PRESSURE_SENSOR: (-5.0, 5.0),
    FaultFamily.TEMP_SENSOR: (-5.0, 5.0),
}


@dataclass(frozen=True)
class DebounceConfig:
    """Debouncing thresholds; validated, errors name the field."""

    pending_after_samples: int = 3
    confirmed_after_samples: int = 10
    passed_after_samples: int = 10
    mil_off_after_passes: int = 3
    erase_after_passes: int = 40
    sample_period_s: float = 0.5
    """Time one sample stands for; PIDs 0x4D/0x4E (minutes with MIL on / since clear)."""
    size_limits_percent: Mapping[FaultFamily, tuple[float, float]] = field(
        default_factory=lambda: dict(DEFAULT_SIZE_LIMITS_PERCENT)
    )

    def __post_init__(self) -> None:
        for name in (
            "pending_after_samples",
            "confirmed_after_samples",
            "passed_after_samples",
            "mil_off_after_passes",
            "erase_after_passes",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if self.confirmed_after_samples < self.pending_after_samples:
            raise ValueError(
                f"confirmed_after_samples ({self.confirmed_after_samples}) must be >= "
                f"pending_after_samples ({self.pending_after_samples})"
            )
        if self.erase_after_passes < self.mil_off_after_passes:
            raise ValueError(
                f"erase_after_passes ({self.erase_after_passes}) must be >= "
                f"mil_off_after_passes ({self.mil_off_after_passes})"
            )
        if not (math.isfinite(self.sample_period_s) and self.sample_period_s > 0):
            raise ValueError(f"sample_period_s must be > 0, got {self.sample_period_s!r}")
        for family in FAMILY_DTC:
            if family not in self.size_limits_percent:
                raise ValueError(f"size_limits_percent has no limits for {family.value!r}")
            lo, hi = self.size_limits_percent[family]
            if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
                raise ValueError(
                    f"size_limits_percent[{family.value!r}] = ({lo}, {hi}): need min <= max"
                )


@dataclass(frozen=True)
class SampleVerdict:
    """What one sample says about every monitor.

    ``family`` is the fault family the classifier decides (``FaultFamily.NONE`` = no fault),
    or None when it cannot decide (unknown input) or no sample was classified.
    ``adaptation_at_limit``: some baseline trim is held at its bound (None: no trims, or not
    learnt yet). ``ambient_results``: (DTC, failing) of each ambient sensor check that ran on
    the sample (``AMBIENT_DTCS``; a code not listed did not run). ``also``: further fault
    families present at once (two faults, service/diagnostics/isolation.py), each with its
    size. ``unidentified``: the sample is unlike every known state, single or combined (True
    fails P1111, False passes it, None: the test did not run); ``residuals``: the trimmed
    residuals of the sample, kept in the freeze frame of P1111.

    With ``engine_load = "vehicle"`` (service/features/vehicle_enable.py): ``disabled``, the
    fault families whose monitors do not run on this sample (their enable conditions do not
    hold, or P0068 stands in for them); ``correlation_failing``, the MAP/throttle
    correlation monitor's result (P0068: a leak or a MAP sensor reading low, not told apart;
    None: it did not run). Both left at their defaults, every monitor of a decided sample
    runs, as before they existed.
    """

    family: FaultFamily | None
    size_estimate_percent: float = 0.0
    communication_lost: bool = False
    adaptation_at_limit: bool | None = None
    ambient_results: tuple[tuple[Dtc, bool], ...] = ()
    also: tuple[tuple[FaultFamily, float], ...] = ()
    unidentified: bool | None = None
    residuals: tuple[float, ...] | None = None
    disabled: frozenset[FaultFamily] = frozenset()
    correlation_failing: bool | None = None

    def __post_init__(self) -> None:
        if self.communication_lost and self.family is not None:
            raise ValueError("no sample is classified while communication is lost")
        if not math.isfinite(self.size_estimate_percent):
            raise ValueError(f"fault size estimate {self.size_estimate_percent!r} not finite")
        if self.communication_lost and self.ambient_results:
            raise ValueError("no ambient check runs while communication is lost")
        for dtc, _ in self.ambient_results:
            if dtc not in AMBIENT_DTCS:
                raise ValueError(f"{dtc} is not an ambient sensor DTC")
        for family, size in self.also:
            if family in (FaultFamily.NONE, self.family) or self.family in (None, FaultFamily.NONE):
                raise ValueError(f"{family.value!r} cannot be a further fault of {self.family!r}")
            if not math.isfinite(size):
                raise ValueError(f"fault size estimate {size!r} not finite")
        if self.unidentified and self.family is not None:
            raise ValueError("an unidentified sample decides no fault family")

    def size_of(self, family: FaultFamily) -> float | None:
        """The size of ``family`` if the sample finds it (the decided one or a further one)."""
        if family is self.family:
            return self.size_estimate_percent
        return dict(self.also).get(family)

    @classmethod
    def fault_free(cls) -> SampleVerdict:
        return cls(FaultFamily.NONE)

    @classmethod
    def fault(cls, family: FaultFamily, size_estimate_percent: float) -> SampleVerdict:
        return cls(family, size_estimate_percent)

    @classmethod
    def unknown(cls) -> SampleVerdict:
        return cls(None)

    @classmethod
    def lost_communication(cls) -> SampleVerdict:
        return cls(None, communication_lost=True)


@dataclass(frozen=True)
class FreezeFrame:
    """The conditions when a DTC was first set (mode 02 frame 0)."""

    dtc: Dtc
    live: LiveValues
    fault_size_percent: float | None
    """Estimated fault size at that moment; None for U0100 (no classified sample)."""
    residuals: tuple[float, ...] | None = None
    """The trimmed residuals (pressure, temperature, air flow, speed) at that moment, kept
    for P1111 (an unidentified fault: what it looked like is all there is to know)."""

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "dtc": self.dtc.code,
            "live": self.live.to_dict(),
            "fault_size_percent": self.fault_size_percent,
        }
        if self.residuals is not None:
            out["residuals"] = list(self.residuals)
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> FreezeFrame:
        size = data.get("fault_size_percent")
        if size is not None and (isinstance(size, bool) or not isinstance(size, int | float)):
            raise ValueError(f"freeze frame fault_size_percent must be a number, got {size!r}")
        residuals = data.get("residuals")
        if residuals is not None and (
            not isinstance(residuals, list)
            or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in residuals)
        ):
            raise ValueError(f"freeze frame residuals must be a list of numbers, got {residuals!r}")
        return cls(
            dtc=Dtc.parse(_require(data, "dtc", str)),
            live=LiveValues.from_dict(_require(data, "live", dict)),
            fault_size_percent=None if size is None else float(size),
            residuals=None if residuals is None else tuple(float(v) for v in residuals),
        )


@dataclass(frozen=True)
class MonitorResult:
    """A mode 06 test result: the estimated fault size against its limits."""

    family: FaultFamily
    test_value_percent: float
    min_percent: float
    max_percent: float
    completed: bool
    """False until the monitor has produced a result since the last clear (all values 0)."""

    @property
    def passed(self) -> bool:
        return self.min_percent <= self.test_value_percent <= self.max_percent


@dataclass
class DtcRecord:
    """Status of one monitored DTC (mutable; owned by :class:`DtcMemory`)."""

    dtc: Dtc
    pending: bool = False
    confirmed: bool = False
    mil: bool = False
    permanent: bool = False
    fail_streak: int = 0
    pass_streak: int = 0
    passes: int = 0
    """Consecutive passing runs since the last failure."""
    completed_since_clear: bool = False
    """The monitor has passed a run or detected a fault since the last clear (readiness)."""
    ran_this_cycle: bool = False
    failed_this_cycle: bool = False
    passed_this_cycle: bool = False
    last_failure_sequence: int = 0
    """Orders DTCs by their most recent detection (0 = never)."""
    test_value_percent: float = 0.0
    has_result: bool = False
    test_failed: bool = False
    """The monitor's latest completed result is a failure: set when a failure is detected
    (``pending_after_samples``), reset by a passing run (UDS status bit 0)."""
    failed_since_clear: bool = False
    """A failure was detected since the last clear (UDS status bit 5)."""
    occurrences: int = 0
    """Failures detected since the last clear (UDS extended data: occurrence counter)."""

    _FLAGS = (
        "pending",
        "confirmed",
        "mil",
        "permanent",
        "completed_since_clear",
        "ran_this_cycle",
        "failed_this_cycle",
        "passed_this_cycle",
        "has_result",
    )
    _COUNTS = ("fail_streak", "pass_streak", "passes", "last_failure_sequence")
    # Added for UDS after STATE_VERSION 1 files existed: optional when reading, derived from
    # the older flags where a file lacks them (so an update keeps the stored DTCs).
    _UDS_FLAGS = ("test_failed", "failed_since_clear")
    _UDS_COUNTS = ("occurrences",)

    @property
    def stored(self) -> bool:
        """Held in memory as pending or confirmed (what a freeze frame needs to stay)."""
        return self.pending or self.confirmed

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"dtc": self.dtc.code}
        names = self._FLAGS + self._COUNTS + self._UDS_FLAGS + self._UDS_COUNTS
        out.update({name: getattr(self, name) for name in names})
        out["test_value_percent"] = self.test_value_percent
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> DtcRecord:
        record = cls(Dtc.parse(_require(data, "dtc", str)))
        for name in cls._FLAGS:
            setattr(record, name, _require(data, name, bool))
        for name in cls._COUNTS:
            value = _require(data, name, int)
            if value < 0:
                raise ValueError(f"DTC record {name!r} must be >= 0, got {value}")
            setattr(record, name, value)
        detected = record.stored or record.failed_this_cycle
        fallback = {
            "test_failed": record.failed_this_cycle and not record.passed_this_cycle,
            "failed_since_clear": detected,
            "occurrences": 1 if detected else 0,
        }
        for name in cls._UDS_FLAGS + cls._UDS_COUNTS:
            if name not in data:
                setattr(record, name, fallback[name])
                continue
            kind = bool if name in cls._UDS_FLAGS else int
            value = _require(data, name, kind)
            if kind is int and value < 0:
                raise ValueError(f"DTC record {name!r} must be >= 0, got {value}")
            setattr(record, name, value)
        value = data.get("test_value_percent")
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"DTC record test_value_percent must be a number, got {value!r}")
        record.test_value_percent = float(value)
        return record


class DtcEventKind(enum.StrEnum):
    PENDING = "pending"
    CONFIRMED = "confirmed"
    """Confirmed, MIL on and permanent DTC stored."""
    PENDING_CLEARED = "pending-cleared"
    MIL_OFF = "mil-off"
    PERMANENT_ERASED = "permanent-erased"
    AGED_OUT = "aged-out"
    """Confirmed DTC erased after ``erase_after_passes`` passing runs."""
    FREEZE_FRAME_STORED = "freeze-frame-stored"
    CLEARED = "cleared"
    """Service 04."""


@dataclass(frozen=True)
class DtcEvent:
    kind: DtcEventKind
    dtc: Dtc | None

    def __str__(self) -> str:
        return f"{self.dtc} {self.kind.value}" if self.dtc else self.kind.value


class DtcMemory:
    """The DTC memory of one ECU; see the module docstring for the rules."""

    def __init__(self, config: DebounceConfig | None = None) -> None:
        self.config = config or DebounceConfig()
        self._records: dict[Dtc, DtcRecord] = {dtc: DtcRecord(dtc) for dtc in MONITORED_DTCS}
        self._freeze_frame: FreezeFrame | None = None
        self._freeze_frames: dict[Dtc, FreezeFrame] = {}
        self._sequence = 0
        self.mil_on_s = 0.0
        """Time run with the MIL on since the last clear (PID 0x4D)."""
        self.since_clear_s = 0.0
        """Time since the DTCs were last cleared (PID 0x4E)."""
        self.samples_recorded = 0
        self.sensors_seen_this_cycle = False
        """A period with a sample was recorded in this operation cycle: U0100's enable
        condition (not persisted: a restart is a new key cycle)."""

    # --- reading -------------------------------------------------------------------------

    def record_of(self, dtc: Dtc) -> DtcRecord:
        """The status of a monitored DTC (``KeyError`` for any other code)."""
        return self._records[dtc]

    @property
    def mil_on(self) -> bool:
        return any(r.mil for r in self._records.values())

    def confirmed_dtcs(self) -> list[Dtc]:
        return self._select(lambda r: r.confirmed)

    def pending_dtcs(self) -> list[Dtc]:
        return self._select(lambda r: r.pending)

    def permanent_dtcs(self) -> list[Dtc]:
        return self._select(lambda r: r.permanent)

    @property
    def freeze_frame(self) -> FreezeFrame | None:
        """Mode 02 frame 0: the conditions when the first stored DTC was set."""
        return self._freeze_frame

    def freeze_frame_of(self, dtc: Dtc) -> FreezeFrame | None:
        """Each stored DTC's own freeze frame (two faults at once: each its own conditions,
        UDS 0x19 0x04's snapshot per DTC); None when the DTC is not stored."""
        return self._freeze_frames.get(dtc)

    def freeze_frames(self) -> list[FreezeFrame]:
        """Every stored DTC's freeze frame, oldest detection first."""
        held = self._select(lambda r: r.dtc in self._freeze_frames)
        return [self._freeze_frames[dtc] for dtc in held]

    def most_recent_stored(self) -> DtcRecord | None:
        """The most recently detected DTC still pending, confirmed or permanent."""
        held = [r for r in self._records.values() if r.stored or r.permanent]
        return max(held, key=lambda r: r.last_failure_sequence) if held else None

    def monitor_result(self, family: FaultFamily) -> MonitorResult:
        """Mode 06 result of a fault family's monitor (all zero before its first result)."""
        return self.monitor_result_of(FAMILY_DTC[family])

    def monitor_result_of(self, dtc: Dtc) -> MonitorResult:
        """Mode 06 result of the monitor that sets ``dtc``, a family's or P0068 (the MAP
        deviation against the pressure sensor's limits); all zero before its first result."""
        family = family_for_dtc(dtc) or FaultFamily.PRESSURE_SENSOR
        record = self._records[dtc]
        if not record.has_result:
            return MonitorResult(family, 0.0, 0.0, 0.0, completed=False)
        lo, hi = self.config.size_limits_percent[family]
        return MonitorResult(family, record.test_value_percent, lo, hi, completed=True)

    def monitor_complete(self, family: FaultFamily) -> bool:
        """Readiness: the monitor has passed a run or detected its fault since the last clear."""
        return self._records[FAMILY_DTC[family]].completed_since_clear

    def monitor_complete_this_cycle(self, family: FaultFamily) -> bool:
        """PID 0x41: the monitor has passed a run or detected its fault in this cycle."""
        record = self._records[FAMILY_DTC[family]]
        return record.failed_this_cycle or record.passed_this_cycle

    def _select(self, keep: Any) -> list[Dtc]:
        # Oldest detection first, as a scan tool lists them.
        chosen = [r for r in self._records.values() if keep(r)]
        return [r.dtc for r in sorted(chosen, key=lambda r: (r.last_failure_sequence, r.dtc))]

    # --- updating ------------------------------------------------------------------------

    def record(self, verdict: SampleVerdict, live: LiveValues) -> list[DtcEvent]:
        """Count one sample against every monitor; returns the status changes it caused."""
        events: list[DtcEvent] = []
        was_mil = self.mil_on
        self.samples_recorded += 1
        if not verdict.communication_lost:
            self.sensors_seen_this_cycle = True
        ambient = dict(verdict.ambient_results)
        for dtc, record in self._records.items():
            family = family_for_dtc(dtc)
            if dtc in AMBIENT_DTCS:  # runs where the signal is mapped and its check ran
                failing: bool | None = ambient.get(dtc)
            elif dtc == LOST_COMMUNICATION_DTC:  # runs once the frames were seen in the cycle
                failing = verdict.communication_lost if self.sensors_seen_this_cycle else None
            elif dtc == ADAPTATION_LIMIT_DTC:  # runs where the front end has trims
                failing = verdict.adaptation_at_limit
            elif dtc == MAP_THROTTLE_CORRELATION_DTC:  # runs only with engine_load "vehicle"
                failing = verdict.correlation_failing
                if failing is not None:
                    record.test_value_percent = verdict.size_estimate_percent if failing else 0.0
                    record.has_result = True
            elif dtc == UNIDENTIFIED_FAULT_DTC:  # runs where the isolation test ran
                failing = verdict.unidentified
            elif verdict.family is None or family is None or family in verdict.disabled:
                failing = None
            else:
                found = verdict.size_of(family)
                failing = found is not None
                record.test_value_percent = found if found is not None else 0.0
                record.has_result = True
            if failing is None:
                continue
            record.ran_this_cycle = True
            if failing:
                size: float | None = verdict.size_estimate_percent
                if dtc != MAP_THROTTLE_CORRELATION_DTC:
                    size = None if family is None else verdict.size_of(family)
                residuals = verdict.residuals if dtc == UNIDENTIFIED_FAULT_DTC else None
                self._fail_sample(record, live, size, events, residuals)
            else:
                self._pass_sample(record, events)
        # Time accrues after the sample's own MIL change, as the sample period that follows.
        self.since_clear_s += self.config.sample_period_s
        if was_mil or self.mil_on:
            self.mil_on_s += self.config.sample_period_s
        return events

    def end_operation_cycle(self) -> list[DtcEvent]:
        """Close an operation cycle: a monitor that ran without failing has passed a run."""
        events: list[DtcEvent] = []
        for record in self._records.values():
            ran_and_passed = record.ran_this_cycle and not record.failed_this_cycle
            if ran_and_passed and not record.passed_this_cycle:
                self._passing_run(record, events)
            record.ran_this_cycle = record.failed_this_cycle = record.passed_this_cycle = False
            # Debouncing starts afresh in every cycle.
            record.fail_streak = record.pass_streak = 0
        self.sensors_seen_this_cycle = False
        return events

    def clear(self) -> list[DtcEvent]:
        """Service 04: erase pending/confirmed DTCs, freeze frame, monitor results; MIL off.

        Permanent DTCs stay until their monitor's next passing run.
        """
        for record in list(self._records.values()):
            keep_permanent = record.permanent
            sequence = record.last_failure_sequence if keep_permanent else 0
            self._records[record.dtc] = DtcRecord(
                record.dtc, permanent=keep_permanent, last_failure_sequence=sequence
            )
        self._freeze_frame = None
        self._freeze_frames.clear()
        self.mil_on_s = 0.0
        self.since_clear_s = 0.0
        return [DtcEvent(DtcEventKind.CLEARED, None)]

    def _fail_sample(
        self,
        record: DtcRecord,
        live: LiveValues,
        size: float | None,
        events: list[DtcEvent],
        residuals: tuple[float, ...] | None = None,
    ) -> None:
        record.pass_streak = 0
        record.fail_streak += 1
        config = self.config
        if record.fail_streak == config.pending_after_samples:
            record.failed_this_cycle = True
            record.completed_since_clear = True
            record.test_failed = record.failed_since_clear = True
            record.occurrences += 1
            record.passes = 0
            self._sequence += 1
            record.last_failure_sequence = self._sequence
            if not record.pending:
                record.pending = True
                events.append(DtcEvent(DtcEventKind.PENDING, record.dtc))
            frame = FreezeFrame(record.dtc, live, size, residuals)
            self._freeze_frames.setdefault(record.dtc, frame)
            if self._freeze_frame is None:
                self._freeze_frame = frame
                events.append(DtcEvent(DtcEventKind.FREEZE_FRAME_STORED, record.dtc))
        if record.fail_streak == config.confirmed_after_samples and not record.mil:
            record.confirmed = record.mil = record.permanent = True
            events.append(DtcEvent(DtcEventKind.CONFIRMED, record.dtc))

    def _pass_sample(self, record: DtcRecord, events: list[DtcEvent]) -> None:
        record.fail_streak = 0
        record.pass_streak += 1
        if record.pass_streak >= self.config.passed_after_samples:
            record.pass_streak = 0
            record.passed_this_cycle = True
            self._passing_run(record, events)

    def _passing_run(self, record: DtcRecord, events: list[DtcEvent]) -> None:
        record.passes += 1
        record.completed_since_clear = True
        record.test_failed = False
        if record.pending:
            record.pending = False
            events.append(DtcEvent(DtcEventKind.PENDING_CLEARED, record.dtc))
        if record.permanent and not record.confirmed:
            # After service 04 the permanent DTC waits for exactly this: a passing run.
            record.permanent = False
            events.append(DtcEvent(DtcEventKind.PERMANENT_ERASED, record.dtc))
        if record.mil and record.passes >= self.config.mil_off_after_passes:
            record.mil = False
            events.append(DtcEvent(DtcEventKind.MIL_OFF, record.dtc))
            if record.permanent:
                record.permanent = False
                events.append(DtcEvent(DtcEventKind.PERMANENT_ERASED, record.dtc))
        if record.confirmed and record.passes >= self.config.erase_after_passes:
            record.confirmed = False
            events.append(DtcEvent(DtcEventKind.AGED_OUT, record.dtc))
        if self._freeze_frame is not None and not self._records[self._freeze_frame.dtc].stored:
            self._freeze_frame = None
        if not record.stored:
            self._freeze_frames.pop(record.dtc, None)

    # --- persistence ---------------------------------------------------------------------

    def copy(self) -> DtcMemory:
        """An independent copy (a consistent snapshot for a reader in another thread)."""
        return DtcMemory.from_dict(self.to_dict(), self.config)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able state (the configuration is not part of it: it comes from settings)."""
        return {
            "version": STATE_VERSION,
            "records": [r.to_dict() for r in self._records.values()],
            "freeze_frame": None if self._freeze_frame is None else self._freeze_frame.to_dict(),
            "freeze_frames": [f.to_dict() for f in self._freeze_frames.values()],
            "sequence": self._sequence,
            "mil_on_s": self.mil_on_s,
            "since_clear_s": self.since_clear_s,
            "samples_recorded": self.samples_recorded,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], config: DebounceConfig | None = None) -> DtcMemory:
        """Rebuild from :meth:`to_dict`; ``ValueError`` saying what is wrong otherwise."""
        if not isinstance(data, Mapping):
            raise ValueError(f"DTC memory state must be an object, got {type(data).__name__}")
        version = data.get("version")
        if version != STATE_VERSION:
            raise ValueError(
                f"DTC memory state version {version!r} not supported (expected {STATE_VERSION})"
            )
        memory = cls(config)
        for item in _require(data, "records", list):
            if not isinstance(item, Mapping):
                raise ValueError(f"DTC record must be an object, got {item!r}")
            record = DtcRecord.from_dict(item)
            if record.dtc not in memory._records:
                raise ValueError(f"DTC {record.dtc} is not one this ECU monitors")
            memory._records[record.dtc] = record
        frame = data.get("freeze_frame")
        if frame is not None:
            if not isinstance(frame, Mapping):
                raise ValueError(f"freeze_frame must be an object or null, got {frame!r}")
            memory._freeze_frame = FreezeFrame.from_dict(frame)
        # Added with issue 21 (one freeze frame per DTC): optional, the first frame's DTC
        # gets it where an older file has none.
        frames = data.get("freeze_frames")
        if frames is None:
            frames = [] if memory._freeze_frame is None else [memory._freeze_frame.to_dict()]
        if not isinstance(frames, list) or not all(isinstance(f, Mapping) for f in frames):
            raise ValueError(f"freeze_frames must be a list of objects, got {frames!r}")
        for item in frames:
            parsed = FreezeFrame.from_dict(item)
            if parsed.dtc not in memory._records:
                raise ValueError(f"freeze frame of {parsed.dtc}, a DTC this ECU does not monitor")
            memory._freeze_frames[parsed.dtc] = parsed
        memory._sequence = _require(data, "sequence", int)
        memory.samples_recorded = _require(data, "samples_recorded", int)
        memory.mil_on_s = float(_require(data, "mil_on_s", (int, float)))
        memory.since_clear_s = float(_require(data, "since_clear_s", (int, float)))
        return memory


def _require(data: Mapping[str, Any], key: str, kind: type | tuple[type, ...]) -> Any:
    if key not in data:
        raise ValueError(f"state has no {key!r}")
    value = data[key]
    kinds = kind if isinstance(kind, tuple) else (kind,)
    if (isinstance(value, bool) and bool not in kinds) or not isinstance(value, kinds):
        names = "/".join(k.__name__ for k in kinds)
        raise ValueError(f"state {key!r} must be {names}, got {value!r}")
    return value
