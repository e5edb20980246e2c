"""The CAN frames of one ISO-TP answer, as an ELM327 prints them (ISO 15765-2 framing).

The ISO-TP client hands over reassembled answers; the chip prints frames. The frames seen on
the bus are used when they are at hand (:func:`frames_of_answer`), so that the padding the
ECU sent is printed as it was; otherwise the answer is cut into frames again.
"""

from __future__ import annotations

from collections.abc import Sequence

__all__ = ["frame_count", "segment", "reassemble", "frames_of_answer", "single_frame_payload"]

FRAME_BYTES = 8
FIRST_FRAME_DATA = 6
CONSECUTIVE_FRAME_DATA = 7
SINGLE_FRAME_MAX = 7
MAX_FIRST_FRAME_LENGTH = 0xFFF


def frame_count(payload_length: int) -> int:
    """How many CAN frames carry an answer of ``payload_length`` bytes."""
    if payload_length <= SINGLE_FRAME_MAX:
        return 1
    rest = payload_length - FIRST_FRAME_DATA
    return 1 + -(-rest // CONSECUTIVE_FRAME_DATA)


def segment(payload: bytes, padding: int = 0x00) -> list[bytes]:
    """``payload`` cut into 8-byte ISO-TP frames: one single frame, or a first frame and
    consecutive frames numbered 1, 2, ... F, 0, ..."""
    if not payload:
        raise ValueError("an ISO-TP answer has at least one byte")
    if len(payload) > MAX_FIRST_FRAME_LENGTH:
        raise ValueError(f"{len(payload)} bytes do not fit a 12-bit ISO-TP length")
    pad = bytes((padding,))
    if len(payload) <= SINGLE_FRAME_MAX:
        return [(bytes((len(payload),)) + payload).ljust(FRAME_BYTES, pad)]
    frames = [bytes((0x10 | len(payload) >> 8, len(payload) & 0xFF)) + payload[:FIRST_FRAME_DATA]]
    rest = payload[FIRST_FRAME_DATA:]
    for index in range(0, len(rest), CONSECUTIVE_FRAME_DATA):
        sequence = (index // CONSECUTIVE_FRAME_DATA + 1) & 0x0F
        chunk = rest[index : index + CONSECUTIVE_FRAME_DATA]
        frames.append((bytes((0x20 | sequence,)) + chunk).ljust(FRAME_BYTES, pad))
    return frames


def reassemble(frames: Sequence[bytes]) -> bytes | None:
    """The answer carried by ``frames`` (a single frame, or a first frame and its
    consecutive frames in order), or None when they do not make one."""
    if not frames or len(frames[0]) < 2:
        return None
    first = frames[0]
    if first[0] >> 4 == 0:
        return bytes(first[1 : 1 + (first[0] & 0x0F)])
    length = (first[0] & 0x0F) << 8 | first[1]
    data = bytearray(first[2:])
    for expected, frame in enumerate(frames[1:], start=1):
        if frame[0] != 0x20 | (expected & 0x0F):
            return None
        data += frame[1:]
    return bytes(data[:length]) if len(data) >= length else None


def frames_of_answer(payload: bytes, seen: Sequence[bytes], padding: int = 0x00) -> list[bytes]:
    """The frames that carried ``payload``: the last run of frames in ``seen`` (one ECU's
    frames in order of arrival) that reassembles to it, else :func:`segment`'s."""
    needed = frame_count(len(payload))
    for start in range(len(seen) - needed, -1, -1):
        run = list(seen[start : start + needed])
        if all(len(frame) >= 2 for frame in run) and reassemble(run) == payload:
            return run
    return segment(payload, padding)


def single_frame_payload(frame: bytes) -> bytes | None:
    """The request inside a raw single frame (``02 01 0C`` -> ``01 0C``), or None when
    ``frame`` is not a valid single frame."""
    if not frame or frame[0] >> 4 != 0:
        return None
    length = frame[0] & 0x0F
    if not 1 <= length <= len(frame) - 1:
        return None
    return bytes(frame[1 : 1 + length])
