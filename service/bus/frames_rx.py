"""Receive the engine's sensor frames: check, decode, count, hand over (a python-can Listener).

Every frame on a sensor ID of ``engine.dbc`` is checked by :class:`dbc.codec.FrameCodec`
(length, CRC-8, decodable) and by one :class:`dbc.codec.AliveCounterCheck` per ID (a repeated
counter means a frozen sender). A frame failing any check is counted by reason, logged at most
once per ``log_interval_s`` with the number suppressed in between, and never used. Frames on
other IDs, remote and error frames are ignored (the bus filters should keep most away).

A foreign engine ECU's frames (a user's DBC, service/bus/signal_map.py) usually carry no such
protection: for IDs not in ``protected_ids`` only the length and the decode are checked.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import can

from dbc.codec import (
    AliveCounterCheck,
    FrameChecksumError,
    FrameCodec,
    FrameDecodeError,
    FrameError,
    FrameLengthError,
)

__all__ = ["ValidFrame", "SensorFrameListener", "RateLimitedLog", "sensor_frame_ids"]

log = logging.getLogger(__name__)

ValidFrame = Callable[[int, float, Mapping[str, float]], None]
"""Called with (frame ID, time stamp, physical values) for each frame that passed."""


def sensor_frame_ids(codec: FrameCodec, sender: str = "ENGINE") -> tuple[int, ...]:
    """IDs of the frames ``sender`` sends in the database (the service listens to these)."""
    return tuple(sorted(m.frame_id for m in codec.database.messages if sender in (m.senders or ())))


def _decode_unprotected(codec: FrameCodec, frame_id: int, payload: bytes) -> dict[str, Any]:
    """Length-checked physical values of a frame without CRC or counter (a foreign ECU's)."""
    message = codec.message(frame_id)
    if len(payload) != message.length:
        raise FrameLengthError(
            f"{message.name} (0x{frame_id:03X}): {len(payload)} bytes, expected {message.length}"
        )
    try:
        decoded = message.decode(payload, decode_choices=False, scaling=True)
    except Exception as exc:  # cantools raises several types for bad payloads
        raise FrameDecodeError(f"{message.name} (0x{frame_id:03X}): {exc}") from exc
    if not isinstance(decoded, dict):
        raise FrameDecodeError(f"{message.name} (0x{frame_id:03X}): not a plain message")
    return decoded


class RateLimitedLog:
    """Log a recurring warning at most once per interval, saying how many were held back."""

    def __init__(
        self,
        logger: logging.Logger,
        interval_s: float = 5.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.logger = logger
        self.interval_s = interval_s
        self._clock = clock
        self._last_s: float | None = None
        self._suppressed = 0
        self._lock = threading.Lock()

    def warning(self, message: str, *args: object) -> None:
        with self._lock:
            now = self._clock()
            if self._last_s is not None and now - self._last_s < self.interval_s:
                self._suppressed += 1
                return
            suppressed, self._suppressed, self._last_s = self._suppressed, 0, now
        if suppressed:
            self.logger.warning(message + " (%d more since the last report)", *args, suppressed)
        else:
            self.logger.warning(message, *args)


class SensorFrameListener(can.Listener):
    """Check and decode sensor frames; pass each valid one to ``on_valid``.

    Counters (read them any time; plain ints updated from the notifier thread):
    ``frames`` valid frames used, ``bad_frames`` rejected ones, ``bad_by_reason`` the
    rejected ones by reason (``length``, ``checksum``, ``decode``, ``counter``), ``ignored``
    frames on other IDs, ``counter_jumps`` accepted frames after lost ones.
    """

    def __init__(
        self,
        codec: FrameCodec,
        on_valid: ValidFrame,
        *,
        frame_ids: Iterable[int] | None = None,
        protected_ids: Iterable[int] | None = None,
        log_interval_s: float = 5.0,
    ) -> None:
        self.codec = codec
        self.on_valid = on_valid
        self.frame_ids = frozenset(sensor_frame_ids(codec) if frame_ids is None else frame_ids)
        self.protected_ids = self.frame_ids if protected_ids is None else frozenset(protected_ids)
        self._counters: dict[int, tuple[str, AliveCounterCheck] | None] = {
            fid: (codec.counter_signal(fid), AliveCounterCheck())
            if fid in self.protected_ids
            else None
            for fid in self.frame_ids
        }
        self.frames = 0
        self.bad_frames = 0
        self.ignored = 0
        self.bad_by_reason: Counter[str] = Counter()
        self._bad_log = RateLimitedLog(log, log_interval_s)

    @property
    def counter_jumps(self) -> int:
        return sum(entry[1].jumps for entry in self._counters.values() if entry is not None)

    def on_message_received(self, msg: can.Message) -> None:
        fid = msg.arbitration_id
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            self.ignored += 1
            return
        if fid not in self._counters:
            self.ignored += 1
            return
        entry = self._counters[fid]
        try:
            values = (
                self.codec.decode(fid, bytes(msg.data))
                if entry is not None
                else _decode_unprotected(self.codec, fid, bytes(msg.data))
            )
        except FrameError as exc:
            reason = (
                "length"
                if isinstance(exc, FrameLengthError)
                else "checksum"
                if isinstance(exc, FrameChecksumError)
                else "decode"
            )
            self._reject(reason, str(exc))
            return
        if entry is not None and not entry[1].accept(int(values[entry[0]])):
            self._reject("counter", f"0x{fid:03X}: alive counter {entry[1].last} repeated")
            return
        self.frames += 1
        self.on_valid(fid, float(msg.timestamp), values)

    def _reject(self, reason: str, detail: str) -> None:
        self.bad_frames += 1
        self.bad_by_reason[reason] += 1
        self._bad_log.warning("bad sensor frame, not used: %s", detail)
