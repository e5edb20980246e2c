"""What every OBD service handler shares: negative responses and supported-ID bitmaps (the
bitmaps are the bus contract's, dbc/obd_pids.py, which the simulated engine ECU answers too).

A handler returns the positive response bytes (``SID + 0x40`` ...) or raises
:class:`RequestRejected` with the negative response code (NRC) to send; the dispatcher turns that
into ``7F SID NRC`` on physical addressing and into silence on functional addressing.
"""

from __future__ import annotations

from dbc.obd_pids import is_bitmap_pid as is_bitmap_id
from dbc.obd_pids import support_bitmap as supported_bitmap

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
