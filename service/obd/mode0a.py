"""Service 0A: permanent DTCs (kept through service 04; erased only by a passing monitor run).

``0A`` -> ``4A N`` + N two-byte DTCs, the layout of service 03.
"""

from __future__ import annotations

from service.obd.ecu_view import EcuView
from service.obd.mode03 import check_no_parameters, dtc_list_response

__all__ = ["SID", "handle"]

SID = 0x0A


def handle(request: bytes, ecu: EcuView) -> bytes:
    check_no_parameters(request)
    return dtc_list_response(SID, ecu.memory.permanent_dtcs())
