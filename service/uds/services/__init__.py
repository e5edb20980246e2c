"""The services of the UDS server, one module per service or pair of related services."""

from __future__ import annotations

from service.uds.services.dtc_information import (
    SUBFUNCTIONS,
    clear_diagnostic_information,
    read_dtc_information,
)
from service.uds.services.read_data import read_data_by_identifier
from service.uds.services.routine_control import RESULTS, START, STOP, routine_control
from service.uds.services.security_access import REQUEST_SEED, SEND_KEY, security_access
from service.uds.services.session_control import (
    SOFT_RESET,
    ecu_reset,
    session_control,
    tester_present,
)
from service.uds.spec import BOTH_SESSIONS, EXTENDED_ONLY, ServiceSpec

__all__ = ["SERVICES"]

# fmt: off
SERVICES: dict[int, ServiceSpec] = {
    0x10: ServiceSpec(session_control, BOTH_SESSIONS,
                      {0x01: BOTH_SESSIONS, 0x03: BOTH_SESSIONS}, suppressible=True),
    0x11: ServiceSpec(ecu_reset, BOTH_SESSIONS, {SOFT_RESET: BOTH_SESSIONS}, suppressible=True),
    0x14: ServiceSpec(clear_diagnostic_information, BOTH_SESSIONS),
    0x19: ServiceSpec(read_dtc_information, BOTH_SESSIONS,
                      dict.fromkeys(SUBFUNCTIONS, BOTH_SESSIONS)),
    0x22: ServiceSpec(read_data_by_identifier, BOTH_SESSIONS),
    0x27: ServiceSpec(security_access, EXTENDED_ONLY,
                      {REQUEST_SEED: EXTENDED_ONLY, SEND_KEY: EXTENDED_ONLY}, suppressible=True),
    0x31: ServiceSpec(routine_control, BOTH_SESSIONS,
                      {START: EXTENDED_ONLY, STOP: EXTENDED_ONLY, RESULTS: BOTH_SESSIONS},
                      suppressible=True),
    0x3E: ServiceSpec(tester_present, BOTH_SESSIONS, {0x00: BOTH_SESSIONS}, suppressible=True),
}
# fmt: on
"""SID -> the service (0x27 is left out by the server when security access is disabled)."""
