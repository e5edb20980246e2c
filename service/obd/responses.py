"""What every OBD service handler shares: negative responses and supported-ID bitmaps.

A handler returns the positive response bytes (``SID + 0x40`` ...) or raises
:class:`RequestRejected` with the negative response code (NRC) to send; the dispatcher turns that
into ``7F SID NRC`` on physical addressing and into silence on functional addressing.
"""

from __future__ import annotations

from collections.abc import Iterable

__all__ = [
    "POSITIVE_OFFSET",
    "NEGATIVE_RESPONSE_SID",
    "NRC_GENERAL_REJECT",
    "NRC_SERVICE_NOT_SUPPORTED",
    "NRC_SUBFUNCTION_NOT_SUPPORTED",
    "NRC_CONDITIONS_NOT_CORRECT",
    "RequestRejected",
    "negative_response",
    "supported_bitmap",
    "is_bitmap_id",
]

POSITIVE_OFFSET = 0x40
NEGATIVE_RESPONSE_SID = 0x7F

NRC_GENERAL_REJECT = 0x10
NRC_SERVICE_NOT_SUPPORTED = 0x11
NRC_SUBFUNCTION_NOT_SUPPORTED = 0x12
"""Also "invalid format": ISO 15031-5 uses 0x12 for both a bad length and an unknown PID."""
NRC_CONDITIONS_NOT_CORRECT = 0x22


class RequestRejected(Exception):
    """A request this ECU answers negatively (physical) or not at all (functional)."""

    def __init__(self, nrc: int, reason: str) -> None:
        super().__init__(f"NRC 0x{nrc:02X}: {reason}")
        self.nrc = nrc
        self.reason = reason


def negative_response(sid: int, nrc: int) -> bytes:
    return bytes((NEGATIVE_RESPONSE_SID, sid & 0xFF, nrc & 0xFF))


def is_bitmap_id(pid: int) -> bool:
    """0x00, 0x20, ... 0xE0 ask which IDs of the next 32 are supported."""
    return pid % 0x20 == 0


def supported_bitmap(base: int, supported: Iterable[int]) -> bytes:
    """The 4-byte bitmap answering ID ``base`` (0x00, 0x20, ...): A bit 7 = base + 1 ...

    D bit 0 = base + 0x20, which is set whenever any ID above ``base + 0x20`` is supported,
    telling the scan tool to ask the next range.
    """
    bits = 0
    for pid in supported:
        offset = pid - base
        if 1 <= offset <= 0x20:
            bits |= 1 << (0x20 - offset)
        elif offset > 0x20:
            bits |= 1  # the next bitmap ID (base + 0x20) is then supported too
    return bits.to_bytes(4, "big")
