"""The DTC table of this ECU: which SAE J2012 code each fault family sets.

The codes and their two-byte encoding are :mod:`dbc.j2012`.

The table of this ECU (docs/obd.md gives the reasons):

=================  =====  ============================================================
fault family       code   SAE J2012 text
=================  =====  ============================================================
leak               P2279  Intake Air System Leak
egr                P0401  Exhaust Gas Recirculation Flow Insufficient Detected
pressure-sensor    P0106  Manifold Absolute Pressure/Barometric Pressure Circuit
                          Range/Performance
temp-sensor        P0111  Intake Air Temperature Sensor 1 Circuit Range/Performance
(stale frames)     U0100  Lost Communication With ECM/PCM "A"
=================  =====  ============================================================
"""

from __future__ import annotations

from dbc.j2012 import Dtc
from dbc.states import FaultFamily

__all__ = [
    "FAMILY_DTC",
    "LOST_COMMUNICATION_DTC",
    "dtc_for_family",
    "family_for_dtc",
]


FAMILY_DTC: dict[FaultFamily, Dtc] = {
    FaultFamily.LEAK: Dtc.parse("P2279"),
    FaultFamily.EGR: Dtc.parse("P0401"),
    FaultFamily.PRESSURE_SENSOR: Dtc.parse("P0106"),
    FaultFamily.TEMP_SENSOR: Dtc.parse("P0111"),
}
"""The DTC each fault family of Sec. 2.2 sets."""

# The sensor frames come from the ENGINE node of dbc/engine.dbc, the engine control module;
# J2012 names a lost link to it U0100 "Lost Communication With ECM/PCM A". (U0107, throttle
# actuator module, would claim a module this network does not have.)
LOST_COMMUNICATION_DTC = Dtc.parse("U0100")


def dtc_for_family(family: FaultFamily) -> Dtc:
    """The DTC a fault family sets; ``ValueError`` for ``FaultFamily.NONE``."""
    try:
        return FAMILY_DTC[family]
    except KeyError:
        raise ValueError(f"fault family {family.value!r} sets no DTC") from None


def family_for_dtc(dtc: Dtc) -> FaultFamily | None:
    """The fault family behind a DTC, None for the lost-communication code."""
    for family, code in FAMILY_DTC.items():
        if code == dtc:
            return family
    return None
