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
(leak or MAP low)  P0068  MAP/MAF - Throttle Position Correlation (engine_load "vehicle":
                          the two cannot be told apart without the speed residual)
(stale frames)     U0100  Lost Communication With ECM/PCM "A"
(trims at limit)   P1110  Air Path Adaptation At Limit (manufacturer-controlled code)
(unidentified)     P1111  Air Path Fault Unidentified (manufacturer-controlled code)
(baro sensor)      P2226  Barometric Pressure Circuit (no value)
                   P2227  Barometric Pressure Circuit Range/Performance (MAP, stuck)
                   P2228  Barometric Pressure Circuit Low
                   P2229  Barometric Pressure Circuit High
                   P2230  Barometric Pressure Circuit Intermittent/Erratic
(ambient T sensor) P0070  Ambient Air Temperature Sensor Circuit (no value)
                   P0071  Ambient Air Temperature Sensor Range/Performance (cold soak)
                   P0072  Ambient Air Temperature Sensor Circuit Low
                   P0073  Ambient Air Temperature Sensor Circuit High
                   P0074  Ambient Air Temperature Sensor Circuit Intermittent
=================  =====  ============================================================

The ambient sensors' codes are set by the plausibility checks of
service/features/ambient_checks.py, each code its own monitor (docs/diagnosis.md); they run
only where the vehicle maps the signal.
"""

from __future__ import annotations

from dbc.j2012 import Dtc
from dbc.states import FaultFamily

__all__ = [
    "ADAPTATION_LIMIT_DTC",
    "AMBIENT_DTCS",
    "AMBIENT_TEMPERATURE_DTCS",
    "BARO_DTCS",
    "FAMILY_DTC",
    "LOST_COMMUNICATION_DTC",
    "MAP_THROTTLE_CORRELATION_DTC",
    "MAP_THROTTLE_CANDIDATES",
    "UNIDENTIFIED_FAULT_DTC",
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

# The residual front end's baseline trims held at their bound (service/features/baseline.py):
# the engine drifted further than the adaptation may absorb, as a fuel system's "trim at
# limit". J2012 has no generic code for an air-path model adaptation; P1xxx codes are
# manufacturer-controlled, so this ECU defines its own (docs/obd.md).
ADAPTATION_LIMIT_DTC = Dtc.parse("P1110")

# With engine_load = "vehicle" the speed residual carries no evidence, and a manifold leak
# and a MAP sensor reading low then move the other residuals alike (docs/diagnosis.md): the
# measured MAP is below what the throttle position predicts, which is what J2012's P0068
# names. The ECU sets it rather than guess one of the two (docs/obd.md).
MAP_THROTTLE_CORRELATION_DTC = Dtc.parse("P0068")

MAP_THROTTLE_CANDIDATES: tuple[FaultFamily, ...] = (FaultFamily.LEAK, FaultFamily.PRESSURE_SENSOR)
"""The fault families P0068 leaves open (the fault frame, mode 06 and docs/obd.md say so)."""
# A sample unlike every known state, single or two at once (service/diagnostics/isolation.py):
# an air-path fault the ECU cannot name. J2012 has no generic code for it; P1111, next to
# P1110, is this ECU's own (docs/obd.md).
UNIDENTIFIED_FAULT_DTC = Dtc.parse("P1111")


BARO_DTCS: tuple[Dtc, ...] = tuple(
    Dtc.parse(code) for code in ("P2226", "P2227", "P2228", "P2229", "P2230")
)
"""The barometric pressure sensor's codes (SAE J2012)."""

AMBIENT_TEMPERATURE_DTCS: tuple[Dtc, ...] = tuple(
    Dtc.parse(code) for code in ("P0070", "P0071", "P0072", "P0073", "P0074")
)
"""The ambient air temperature sensor's codes (SAE J2012)."""

AMBIENT_DTCS: tuple[Dtc, ...] = (*BARO_DTCS, *AMBIENT_TEMPERATURE_DTCS)
"""Both sensors' codes, one monitor each."""


def dtc_for_family(family: FaultFamily) -> Dtc:
    """The DTC a fault family sets; ``ValueError`` for ``FaultFamily.NONE``."""
    try:
        return FAMILY_DTC[family]
    except KeyError:
        raise ValueError(f"fault family {family.value!r} sets no DTC") from None


def family_for_dtc(dtc: Dtc) -> FaultFamily | None:
    """The fault family behind a DTC, None for the lost-communication, adaptation and
    ambient sensor codes."""
    for family, code in FAMILY_DTC.items():
        if code == dtc:
            return family
    return None
