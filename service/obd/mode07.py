"""Service 07: pending DTCs (detected in this or the last operation cycle, not yet passed).

``07`` -> ``47 N`` + N two-byte DTCs, the layout of service 03.
"""

from __future__ import annotations

from service.obd.ecu_view import EcuView
from service.obd.mode03 import check_no_parameters, dtc_list_response

__all__ = ["SID", "handle"]

SID = 0x07


def handle(request: bytes, ecu: EcuView) -> bytes:
    check_no_parameters(request)
    return dtc_list_response(SID, ecu.memory.pending_dtcs())
