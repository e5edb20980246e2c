"""Service 03: confirmed emission-related DTCs; the DTC-list layout services 07 and 0A share.

``03`` -> ``43 N`` followed by N two-byte DTCs (SAE J2012 encoding). On CAN the count byte is
always there (``43 00`` = none); more than two DTCs need a multi-frame ISO-TP answer, which the
transport (can-isotp) makes.
"""

from __future__ import annotations

from collections.abc import Sequence

from dbc.j2012 import Dtc
from service.obd.ecu_view import EcuView
from service.obd.responses import NRC_SUBFUNCTION_NOT_SUPPORTED, POSITIVE_OFFSET, RequestRejected

__all__ = ["SID", "dtc_list_response", "check_no_parameters", "handle"]

SID = 0x03
MAX_DTCS = 0xFF


def check_no_parameters(request: bytes) -> None:
    if len(request) != 1:
        raise RequestRejected(
            NRC_SUBFUNCTION_NOT_SUPPORTED,
            f"service {request[0]:02X} takes no parameters, got {request[1:].hex(' ')}",
        )


def dtc_list_response(sid: int, dtcs: Sequence[Dtc]) -> bytes:
    """``SID+0x40 N DTC1hi DTC1lo ...``"""
    listed = list(dtcs)[:MAX_DTCS]
    return bytes((sid + POSITIVE_OFFSET, len(listed))) + b"".join(d.to_bytes() for d in listed)


def handle(request: bytes, ecu: EcuView) -> bytes:
    check_no_parameters(request)
    return dtc_list_response(SID, ecu.memory.confirmed_dtcs())
