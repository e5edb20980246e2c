"""The fast replay path: a CAN log's frames checked, decoded and cut into samples a batch at a
time, then the service's own recorder per sample.

A batch of :data:`BATCH_FRAMES` frames (the log is streamed: memory does not grow with its
length) goes through :class:`service.bus.bulk_rx.BulkSensorFrames` (the listener's checks and
decode, vectorised) and ``SampleAssembler.add_many`` (the live sampler's own state machine, a
Python step per period instead of per frame); each outcome goes to the replay's recorder as
the per-frame path's does. A period without a sample reads the latest values as of the frame
that closed it, as live. The same outcomes in the same order, so the same report
(tests/service/test_fast_replay.py compares the two byte for byte).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import can
import numpy as np
from numpy.typing import NDArray

from service.bus.bulk_rx import BulkSensorFrames, ValidFrames, frame_batch
from service.bus.sampling import Outcome, Sample
from service.pipeline import DiagnosisPipeline

__all__ = ["BATCH_FRAMES", "FastFrameFeed"]

BATCH_FRAMES = 32768
"""Frames per batch: about 3 min of a 180 frames/s drive, a few MB of arrays."""


class FastFrameFeed:
    """Feed batches of a log's frames into ``pipeline``'s sampler; each outcome to ``emit``.

    Raises :class:`dbc.bulk_decode.UnsupportedMessage` when a mapped message cannot be
    decoded in bulk."""

    def __init__(self, pipeline: DiagnosisPipeline, emit: Callable[[Outcome], None]) -> None:
        self.pipeline = pipeline
        self.checks = BulkSensorFrames(pipeline.listener.codec, pipeline.signal_map)
        self._emit = emit
        self._inputs_of = {
            fid: tuple(s.input_name for s in pipeline.signal_map.sources if s.frame_id == fid)
            for fid in pipeline.signal_map.frame_ids
        }

    def feed(self, messages: Sequence[can.Message]) -> None:
        """The next frames of the log, in file order."""
        if not messages:
            return
        valid = self.checks.check(frame_batch(messages))
        rows_of = {fid: np.flatnonzero(valid.frame_ids == fid) for fid in self._inputs_of}
        sampler = self.pipeline.sampler
        for index, outcome in sampler.add_many(valid.stamps_s, valid.inputs):
            if isinstance(outcome, Sample):
                self.pipeline.check_frame_rate(outcome)
            else:  # the recorder reads the latest values for a period without a sample
                self._latest_through(valid, rows_of, index)
            self._emit(outcome)
        self._latest_through(valid, rows_of, len(valid) - 1)

    def _latest_through(
        self, valid: ValidFrames, rows_of: dict[int, NDArray[np.int64]], last: int
    ) -> None:
        """The latest values as of valid frame ``last`` of the batch (none: -1)."""
        if last < 0:
            return
        frames: dict[int, tuple[float, dict[str, float]]] = {}
        for fid, rows in rows_of.items():
            before = int(np.searchsorted(rows, last, side="right"))
            if before:
                row = int(rows[before - 1])
                frames[fid] = (
                    float(valid.stamps_s[row]),
                    {name: float(valid.inputs[name][row]) for name in self._inputs_of[fid]},
                )
        newest = float(np.fmax.reduce(valid.stamps_s[: last + 1], initial=-np.inf))
        self.pipeline.latest.update_frames(frames, newest)
