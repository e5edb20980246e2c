"""Service 09: vehicle information (SAE J1979 / ISO 15031-5 on CAN).

``09 00`` -> ``49 00`` + 4-byte bitmap of the InfoTypes supported (0x02, 0x0A);
``09 02`` -> ``49 02 01`` + the 17 ASCII characters of the VIN (one data item; 20 bytes, so a
first frame ``10 14``); ``09 0A`` -> ``49 0A 01`` + 20 bytes of ECU name: the acronym NUL-padded
to 4 bytes, '-', the name NUL-padded to 15 bytes (first frame ``10 17``). Both are configurable
(:class:`service.obd.ecu_view.EcuIdentity`).
"""

from __future__ import annotations

from service.obd.ecu_view import EcuView
from service.obd.responses import (
    NRC_SUBFUNCTION_NOT_SUPPORTED,
    POSITIVE_OFFSET,
    RequestRejected,
    supported_bitmap,
)

__all__ = ["SID", "SUPPORTED_INFOTYPES", "handle"]

SID = 0x09
INFOTYPE_VIN = 0x02
INFOTYPE_ECU_NAME = 0x0A
SUPPORTED_INFOTYPES = frozenset({INFOTYPE_VIN, INFOTYPE_ECU_NAME})
_ONE_DATA_ITEM = b"\x01"


def handle(request: bytes, ecu: EcuView) -> bytes:
    if len(request) != 2:
        # Several InfoTypes per request are for support bitmaps only; this ECU has one.
        raise RequestRejected(
            NRC_SUBFUNCTION_NOT_SUPPORTED,
            f"service 09 takes one InfoType, got {request[1:].hex(' ') or 'none'}",
        )
    infotype = request[1]
    head = bytes((SID + POSITIVE_OFFSET, infotype))
    if infotype == 0x00:
        return head + supported_bitmap(0x00, SUPPORTED_INFOTYPES)
    if infotype == INFOTYPE_VIN:
        return head + _ONE_DATA_ITEM + ecu.identity.vin.encode("ascii")
    if infotype == INFOTYPE_ECU_NAME:
        return head + _ONE_DATA_ITEM + ecu.identity.ecu_name_bytes()
    raise RequestRejected(NRC_SUBFUNCTION_NOT_SUPPORTED, f"InfoType 0x{infotype:02X} not supported")
