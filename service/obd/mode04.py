"""Service 04: clear emission-related diagnostic information.

``04`` -> ``44``. Clears pending and confirmed DTCs, the freeze frame, the mode 06 results,
readiness and the MIL timers; permanent DTCs stay (service/diagnostics/memory.py). The handler only
asks: the runtime's ``clear_diagnostics`` does it and persists the result. J1979 lets an ECU
refuse the clear with "conditions not correct" (e.g. engine running); this ECU clears whenever
it is asked, since it controls no actuator that a clear could upset.
"""

from __future__ import annotations

from service.obd.ecu_view import EcuView
from service.obd.mode03 import check_no_parameters
from service.obd.responses import NRC_CONDITIONS_NOT_CORRECT, POSITIVE_OFFSET, RequestRejected

__all__ = ["SID", "handle"]

SID = 0x04


def handle(request: bytes, ecu: EcuView) -> bytes:
    check_no_parameters(request)
    if ecu.clear_diagnostics is None:
        raise RequestRejected(NRC_CONDITIONS_NOT_CORRECT, "this view cannot clear the memory")
    ecu.clear_diagnostics()
    return bytes((SID + POSITIVE_OFFSET,))
