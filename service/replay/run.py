"""Diagnose a recorded drive: the frames of a CAN log, or the rows of an OBD-II PID log,
through the live service's pipeline.

The frames go, in file order, through the parts the live service is built from
(service/assembly.py: checks, the settings' signal map, the sampler on the log's time stamps,
the classifier with on-line adaptation, the period recorder) into a fresh DTC memory, as fast
as the machine goes. The classifier starts from the base model (``--model`` or the
shipped one), never from a live state directory, and nothing is written but the report.
What is not a mapped sensor frame (OBD traffic, other ECUs) is counted as ignored; broken
frames are counted by reason; records the log reader cannot parse are counted and skipped;
gaps in the sensor frames are periods without a sample (lost communication, U0100), as live,
one per sample period of the gap (live, the wall-clock watchdog counts them; a log's clock
is its stamps).

A PID log (service/replay/pid_log.py: a CSV of polled PIDs, the settings' ``pid_log``
columns) is read and checked whole first, then its rows go into the same sampler as a frame's
values would, with each period taking the latest polled value and the log's own stale
timeout (``assembly.polled_log_settings``).
"""

from __future__ import annotations

import logging
import math
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import can
from tqdm import tqdm

from dbc.bulk_decode import UnsupportedMessage
from dbc.states import FaultFamily
from service.assembly import assemble, pid_map, polled_log_settings
from service.bus.bulk_rx import BulkSensorFrames
from service.bus.frame_time import stamp_text
from service.bus.frames_rx import SensorFrameListener
from service.bus.sampling import Outcome, Sample
from service.diagnostics.dtc_table import FAMILY_DTC
from service.diagnostics.memory import DtcEvent, DtcEventKind, SampleVerdict
from service.recorder import Period
from service.replay.fast import BATCH_FRAMES, FastFrameFeed
from service.replay.log_source import LogCounters, file_size, read_log
from service.replay.pid_log import looks_like_pid_log, read_pid_log
from service.replay.report import (
    ENGINE_OFF,
    MAP_THROTTLE_STATE,
    NO_SAMPLE,
    NOT_ENABLED,
    UNKNOWN,
    ReplayReport,
    SamplePoint,
    TimelineEvent,
)
from service.settings import ServiceSettings

__all__ = ["FORMATS", "ReplayCounters", "log_format", "replay_log"]

log = logging.getLogger(__name__)

FORMATS = ("auto", "can", "pid-csv")
"""``auto``: a ``.csv`` file whose header is not python-can's is a PID log, anything else a
CAN log."""

_SIZED_KINDS = (DtcEventKind.PENDING, DtcEventKind.CONFIRMED, DtcEventKind.FREEZE_FRAME_STORED)


@dataclass
class ReplayCounters:
    """What the replay met (the pipeline's counters and the listener's)."""

    records: int = 0
    unreadable_records: int = 0
    frames: int = 0
    bad_frames: int = 0
    ignored_frames: int = 0
    samples: int = 0
    stale_periods: int = 0
    gaps: int = 0
    """Stretches of periods without a sample (one gap may span many periods)."""
    engine_off_samples: int = 0
    """Samples of an engine not running (key on, engine off): no monitor ran."""
    diagnoses: int = 0
    fault_diagnoses: int = 0
    unknown_inputs: int = 0
    dtc_events: int = 0
    internal_errors: int = 0


class _Replay:
    """One log's replay: the pipeline, the DTC memory and what the report collects."""

    def __init__(self, settings: ServiceSettings) -> None:
        self.counters = ReplayCounters()
        self._outcomes: list[Outcome] = []
        # No state store: the base model, and trims learnt from the log's start.
        parts = assemble(settings, self.counters, self._outcomes.append)
        self.model_origin = parts.model_origin
        self.pipeline = parts.pipeline
        self.recorder = parts.recorder
        self.memory = parts.memory
        self.events: list[TimelineEvent] = []
        self.samples: list[SamplePoint] = []
        self.last_end_s = -math.inf

    def feed(self, msg: can.Message) -> None:
        self.pipeline.feed(msg)
        self._flush()

    def feed_row(self, t_s: float, inputs: dict[str, float]) -> None:
        self.pipeline.feed_inputs(t_s, inputs)
        self._flush()

    def _flush(self) -> None:
        for outcome in self._outcomes:
            self.period(outcome)
        self._outcomes.clear()

    def period(self, outcome: Outcome) -> None:
        """One sampler outcome into the recorder and the report."""
        if not isinstance(outcome, Sample) and (
            not self.samples or self.samples[-1].inputs is not None
        ):
            self.counters.gaps += 1
        for period in self.recorder.periods(outcome, every_gap_period=True):
            self._note(period, self.recorder.record(period))

    def _note(self, period: Period, events: tuple[DtcEvent, ...]) -> None:
        diagnosis = period.diagnosis
        if period.sample is not None and not period.engine_running:
            state, size = ENGINE_OFF, None
            self.counters.engine_off_samples += 1
        elif period.sample is None or diagnosis is None:
            state, size = NO_SAMPLE, None
        elif period.step is not None and period.step.operating_state is not None:
            state, size = _vehicle_state(period.verdict, diagnosis.unknown)
        else:
            state = UNKNOWN if diagnosis.unknown else diagnosis.family.value
            size = None if diagnosis.unknown else period.size_percent
        self.samples.append(
            SamplePoint(
                period.end_s,
                None if period.sample is None else period.sample.x_raw,
                state,
                size,
            )
        )
        self.last_end_s = max(self.last_end_s, period.end_s)
        self._events(period.end_s, events)

    def _events(self, t_s: float, events: Sequence[DtcEvent]) -> None:
        self.counters.dtc_events += len(events)
        for event in events:
            code = event.dtc.code if event.dtc else None
            size = None
            if event.dtc is not None and event.kind in _SIZED_KINDS:
                record = self.memory.record_of(event.dtc)
                size = record.test_value_percent if record.has_result else None
            self.events.append(
                TimelineEvent(
                    t_s,
                    event.kind.value,
                    code,
                    (event.dtc.text or None) if event.dtc else None,
                    size,
                )
            )
            log.info("%s: DTC %s", stamp_text(t_s), event)

    def end(self) -> None:
        """The end of the log ends the operation cycle, as the service's stop does."""
        end_s = self.last_end_s if math.isfinite(self.last_end_s) else 0.0
        self._events(end_s, self.memory.end_operation_cycle())


def _vehicle_state(verdict: SampleVerdict, unknown_input: bool) -> tuple[str, float | None]:
    """A vehicle sample's state in the report, from what its monitors did (the verdict of
    service/diagnostics/vehicle_verdict.py): the failing family, P0068's two candidates,
    "none" where the air-path monitors ran and passed, else unknown (an input unlike any
    trained) or not enabled."""
    if verdict.correlation_failing:
        return MAP_THROTTLE_STATE, verdict.size_estimate_percent
    family = verdict.family
    if family is FaultFamily.TEMP_SENSOR:
        return family.value, verdict.size_estimate_percent
    air_path_ran = family is not None and FaultFamily.PRESSURE_SENSOR not in verdict.disabled
    if family is None or not (air_path_ran or verdict.correlation_failing is not None):
        return (UNKNOWN if unknown_input else NOT_ENABLED), None
    return family.value, (None if family is FaultFamily.NONE else verdict.size_estimate_percent)


def _fast_feed(replay: _Replay, path: Path) -> FastFrameFeed | None:
    """The fast path's feed, or None (with the reason logged) where it cannot decode a mapped
    message in bulk: the per-frame path then."""
    try:
        return FastFrameFeed(replay.pipeline, replay.period)
    except UnsupportedMessage as exc:
        log.info("%s: the per-frame path (%s)", path, exc)
        return None


def log_format(path: Path, requested: str = "auto") -> str:
    """``can`` or ``pid-csv``: ``requested``, or for ``auto`` what the file looks like."""
    if requested != "auto":
        return requested
    return "pid-csv" if looks_like_pid_log(path) else "can"


def replay_log(
    path: Path,
    settings: ServiceSettings,
    *,
    progress: bool = False,
    log_format_name: str = "auto",
    fast: bool = True,
) -> ReplayReport:
    """Diagnose the log at ``path``; see the module docstring. ``log_format_name``: one of
    :data:`FORMATS`. ``fast``: a CAN log's frames through the fast path (service/replay/fast.py:
    the same report, tested byte for byte); False: frame by frame through the live service's
    listener and sampler (the reference; ``fdi-service replay --per-frame``).

    Raises :class:`service.replay.log_source.LogReadError` when it is not a readable log
    (:class:`~service.replay.pid_log.PidLogError` for a PID log),
    :class:`service.classifier.model_io.ModelFileError` for an unreadable model,
    :class:`service.settings.SettingsError` for a PID log without its ``pid_log`` settings.
    """
    if log_format(path, log_format_name) == "pid-csv":
        return _replay_pid_log(path, settings, progress=progress)
    return _replay_can_log(path, settings, progress=progress, fast=fast)


def _replay_can_log(
    path: Path, settings: ServiceSettings, *, progress: bool, fast: bool
) -> ReplayReport:
    replay = _Replay(settings)
    feed = _fast_feed(replay, path) if fast else None
    batch: list[can.Message] = []
    log_counters = LogCounters()
    first_s = last_s = math.nan
    with tqdm(
        total=file_size(path),
        unit="B",
        unit_scale=True,
        desc=path.name,
        disable=not progress,
        file=sys.stderr,
    ) as bar:
        for msg in read_log(path, log_counters, bar):
            if math.isnan(first_s):
                first_s = msg.timestamp
            last_s = msg.timestamp
            if feed is None:
                replay.feed(msg)
                continue
            batch.append(msg)
            if len(batch) >= BATCH_FRAMES:
                feed.feed(batch)
                batch = []
    if feed is not None:
        feed.feed(batch)
    replay.end()
    listener: SensorFrameListener | BulkSensorFrames = (
        replay.pipeline.listener if feed is None else feed.checks
    )
    counters = replay.counters
    counters.records = log_counters.records
    counters.unreadable_records = log_counters.unreadable_records
    counters.frames = listener.frames
    counters.bad_frames = listener.bad_frames
    counters.ignored_frames = listener.ignored
    return _report(
        replay,
        {
            "path": str(path),
            "format": "".join(path.suffixes[-2:]) if path.suffix == ".gz" else path.suffix,
            "records": log_counters.records,
            "start_s": None if math.isnan(first_s) else first_s,
            "end_s": None if math.isnan(last_s) else last_s,
            "unreadable_tail": log_counters.unreadable_tail,
            "model": replay.model_origin,
        },
        {"bad_frames_by_reason": dict(listener.bad_by_reason)},
    )


def _replay_pid_log(path: Path, settings: ServiceSettings, *, progress: bool) -> ReplayReport:
    mapping = pid_map(settings, source=str(path))
    pid_log = read_pid_log(path, mapping)  # read and checked whole before anything runs
    replay = _Replay(polled_log_settings(settings, mapping))
    rows = pid_log.rows
    bar = tqdm(rows, unit="row", desc=path.name, disable=not progress, file=sys.stderr)
    with bar:
        for row in bar:
            replay.feed_row(row.t_s, row.inputs)
    replay.end()
    counters = replay.counters
    counters.records = pid_log.counters.rows
    return _report(
        replay,
        {
            "path": str(path),
            "format": "pid-csv",
            "records": len(rows),
            "start_s": rows[0].t_s,
            "end_s": rows[-1].t_s,
            "columns": mapping.describe(),
            "times": pid_log.times,
            "stale_timeout_s": mapping.stale_timeout_s,
            "refresh_s": pid_log.refresh_s,
            "model": replay.model_origin,
        },
        {"pid_log": asdict(pid_log.counters)},
    )


def _report(
    replay: _Replay, log_info: dict[str, object], extra_counters: dict[str, object]
) -> ReplayReport:
    memory = replay.memory
    return ReplayReport(
        log=log_info,
        counters={**asdict(replay.counters), **extra_counters},
        events=replay.events,
        samples=replay.samples,
        readiness={family.value: memory.monitor_complete(family) for family in FAMILY_DTC},
        dtcs={
            "confirmed": [d.code for d in memory.confirmed_dtcs()],
            "pending": [d.code for d in memory.pending_dtcs()],
            "permanent": [d.code for d in memory.permanent_dtcs()],
        },
    )
