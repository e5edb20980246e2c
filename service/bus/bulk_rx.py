"""The sensor frames of a recorded log checked and decoded many at a time (pure, numpy): the
bulk counterpart of :class:`service.bus.frames_rx.SensorFrameListener`, for the fast replay.

The same checks in the same order, per frame ID of the signal map: error, remote and 29-bit
frames and frames on other IDs are ignored; then the length (the DBC's), for a protected
message the CRC-8 (:func:`dbc.bulk_decode.bulk_checksums`), the decode
(:class:`dbc.bulk_decode.BulkMessageDecoder`: a plain message of the right length always
decodes), and for a protected message the alive counter: a frame whose counter repeats the
last decoded frame's of its ID is rejected, as :class:`dbc.codec.AliveCounterCheck` does. The
counters and the per-ID counter state carry from one batch to the next.

A batch's valid frames come out in file order with the classifier inputs they carry
(``SignalMap.inputs``' conversion, vectorised; NaN where a frame does not carry an input).
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass

import can
import numpy as np
from numpy.typing import NDArray

from dbc.bulk_decode import PAYLOAD_BYTES, BulkMessageDecoder, bulk_checksums
from dbc.codec import COUNTER_MODULO, FrameCodec
from service.bus.frames_rx import RateLimitedLog
from service.bus.signal_map import InputSource, SignalMap

__all__ = ["BulkSensorFrames", "FrameBatch", "ValidFrames", "frame_batch"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class FrameBatch:
    """Consecutive frames of a log as arrays (payloads padded or cut to 8 bytes)."""

    frame_ids: NDArray[np.int64]
    stamps_s: NDArray[np.float64]
    lengths: NDArray[np.int64]
    payloads: NDArray[np.uint8]
    listened: NDArray[np.bool_]
    """Data frames with an 11-bit ID (error, remote and 29-bit frames are ignored)."""

    def __len__(self) -> int:
        return len(self.frame_ids)


def frame_batch(messages: Sequence[can.Message]) -> FrameBatch:
    """The arrays of ``messages`` (python-can's, as a log reader gives them)."""
    count = len(messages)
    payloads = bytearray(count * PAYLOAD_BYTES)
    lengths = np.empty(count, dtype=np.int64)
    for index, msg in enumerate(messages):
        data = msg.data
        size = len(data)
        lengths[index] = size
        if size:
            keep = min(size, PAYLOAD_BYTES)
            payloads[index * PAYLOAD_BYTES : index * PAYLOAD_BYTES + keep] = data[:keep]
    return FrameBatch(
        frame_ids=np.fromiter((m.arbitration_id for m in messages), np.int64, count),
        stamps_s=np.fromiter((m.timestamp for m in messages), np.float64, count),
        lengths=lengths,
        payloads=np.frombuffer(bytes(payloads), dtype=np.uint8).reshape(count, PAYLOAD_BYTES),
        listened=np.fromiter(
            (not (m.is_error_frame or m.is_remote_frame or m.is_extended_id) for m in messages),
            np.bool_,
            count,
        ),
    )


@dataclass(frozen=True)
class ValidFrames:
    """A batch's frames that passed every check, in file order."""

    frame_ids: NDArray[np.int64]
    stamps_s: NDArray[np.float64]
    inputs: dict[str, NDArray[np.float64]]
    """Each mapped input's value per frame, NaN where the frame's ID does not carry it."""

    def __len__(self) -> int:
        return len(self.frame_ids)


@dataclass
class _FrameChecks:
    """What one sensor frame ID is checked and decoded with."""

    decoder: BulkMessageDecoder
    sources: tuple[InputSource, ...]
    counter_signal: str | None
    last_counter: int | None = None
    jumps: int = 0


class BulkSensorFrames:
    """Check and decode batches of frames (module docstring). Counters as the listener's:
    ``frames``, ``bad_frames``, ``bad_by_reason`` (reasons in the order first met),
    ``ignored``, ``counter_jumps``.

    Raises :class:`dbc.bulk_decode.UnsupportedMessage` for a mapped message it cannot
    decode in bulk (the caller uses the per-frame path then)."""

    def __init__(self, codec: FrameCodec, signal_map: SignalMap) -> None:
        self.signal_map = signal_map
        protected = signal_map.protected_ids
        self._checks = {
            fid: _FrameChecks(
                BulkMessageDecoder(codec.message(fid)),
                tuple(s for s in signal_map.sources if s.frame_id == fid),
                codec.counter_signal(fid) if fid in protected else None,
            )
            for fid in signal_map.frame_ids
        }
        self._ids = np.array(sorted(self._checks), dtype=np.int64)
        self.input_names = tuple(s.input_name for s in signal_map.sources)
        self.frames = 0
        self.bad_frames = 0
        self.ignored = 0
        self.bad_by_reason: Counter[str] = Counter()
        self._bad_log = RateLimitedLog(log)

    @property
    def counter_jumps(self) -> int:
        return sum(check.jumps for check in self._checks.values())

    def check(self, batch: FrameBatch) -> ValidFrames:
        """The batch's valid frames; the counters move on."""
        sensor = batch.listened & np.isin(batch.frame_ids, self._ids)
        self.ignored += int(len(batch) - sensor.sum())
        rows_of_valid: list[NDArray[np.int64]] = []
        first_bad: dict[str, int] = {}
        bad_counts: Counter[str] = Counter()
        for fid, checks in self._checks.items():
            rows = np.flatnonzero(sensor & (batch.frame_ids == fid))
            if not rows.size:
                continue
            good = self._check_id(fid, checks, batch, rows, first_bad, bad_counts)
            rows_of_valid.append(good)
        for reason in sorted(first_bad, key=first_bad.__getitem__):
            self.bad_by_reason[reason] += bad_counts[reason]
            self._bad_log.warning(
                "bad sensor frames, not used: %d (%s) from %s",
                bad_counts[reason],
                reason,
                f"{batch.stamps_s[first_bad[reason]]:.3f} s",
            )
        self.bad_frames += sum(bad_counts.values())
        valid = np.sort(np.concatenate(rows_of_valid)) if rows_of_valid else np.empty(0, np.int64)
        self.frames += len(valid)
        return self._inputs(batch, valid)

    def _check_id(
        self,
        fid: int,
        checks: _FrameChecks,
        batch: FrameBatch,
        rows: NDArray[np.int64],
        first_bad: dict[str, int],
        bad_counts: Counter[str],
    ) -> NDArray[np.int64]:
        def reject(reason: str, bad: NDArray[np.int64]) -> None:
            if bad.size:
                bad_counts[reason] += int(bad.size)
                first_bad[reason] = min(first_bad.get(reason, int(bad[0])), int(bad[0]))

        right_length = batch.lengths[rows] == checks.decoder.length
        reject("length", rows[~right_length])
        rows = rows[right_length]
        if checks.counter_signal is None:
            return rows
        payloads = batch.payloads[rows]
        sound = payloads[:, 0] == bulk_checksums(fid, payloads, checks.decoder.length)
        reject("checksum", rows[~sound])
        rows = rows[sound]
        if not rows.size:
            return rows
        values = checks.decoder.decode(batch.payloads[rows], (checks.counter_signal,))
        counters = np.trunc(values[checks.counter_signal]).astype(np.int64)
        previous = np.empty_like(counters)
        previous[1:] = counters[:-1]
        previous[0] = -1 if checks.last_counter is None else checks.last_counter
        repeated = counters == previous
        reject("counter", rows[repeated])
        stepped = (previous + 1) % COUNTER_MODULO
        checks.jumps += int(np.sum(~repeated & (counters != stepped) & (previous >= 0)))
        checks.last_counter = int(counters[-1])
        return rows[~repeated]

    def _inputs(self, batch: FrameBatch, rows: NDArray[np.int64]) -> ValidFrames:
        frame_ids = batch.frame_ids[rows]
        inputs = {name: np.full(len(rows), np.nan) for name in self.input_names}
        for fid, checks in self._checks.items():
            mine = np.flatnonzero(frame_ids == fid)
            if not mine.size:
                continue
            signals = tuple(dict.fromkeys(s.signal for s in checks.sources))
            decoded = checks.decoder.decode(batch.payloads[rows[mine]], signals)
            for source in checks.sources:
                conversion = source.conversion
                inputs[source.input_name][mine] = (
                    conversion.scale * decoded[source.signal] + conversion.offset
                )
        return ValidFrames(frame_ids, batch.stamps_s[rows], inputs)
