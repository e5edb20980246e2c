"""What one sample says about each monitor on a vehicle (``engine_load = "vehicle"``), pure.

On the paper's test bench every decided sample runs every monitor (service/diagnostics/
verdict.py). On a vehicle (docs/diagnosis.md, "Enable conditions on a vehicle"):

- **IAT change test (P0111)** runs on every sample of a running engine once the trims are
  learnt: without an ambient temperature signal and with a heat-soaked intake there is no
  model of IAT to compare with (a cold start reads 20 K below a warm drive's), so what is
  checkable is change: the reading against its own slow reference (T / T_ref - 1, the
  reference an exponentially weighted mean over 300 s of the reading filtered over 5 s,
  held while the test fails, not run in the first 60 s after a start). A gain
  fault of the reading in kelvin steps it by the gain less one; it fails beyond
  :data:`VEHICLE_SIZE_LIMITS_PERCENT`, unless the air-flow residual shows EGR closing's
  signature (a cooler mixture while air is missing, r_m >= :data:`EGR_SIGNATURE_AIR_FLOW`):
  an IAT reading low moves r_m the other way (1 - 1/k < 0). It needs no quasi-steady
  window: the reading does not depend on the operating point. A gain fault present since
  key-on is not a change and is not found (nor by production ECUs without an ambient
  sensor); where an ambient temperature is mapped, the paper's mode applies its residual.
- **The air-path monitors (P0106, P2279, P0401, P0068)** run only in the operating states
  :data:`AIR_PATH_STATES` that held still over the window (service/features/vehicle_enable.py),
  per monitor (no EGR at idle), on a known input. The classifier names the family; the
  family's size (the reported, averaged one) against :data:`VEHICLE_SIZE_LIMITS_PERCENT`
  decides whether the sample fails its monitor or passes all of them, as a production
  monitor compares its test value with its limits (mode 06 reports both).
- **A leak or a MAP sensor reading low**: with the speed residual not evidence, the two move
  the pressure and air-flow residuals alike, so a sample the classifier calls either with
  the pressure residual below zero fails P0068 (MAP/MAF - throttle position correlation)
  when the MAP deviation is beyond the pressure limit, and neither P2279 nor P0106 runs: the
  service never names the wrong one of the two. A MAP reading high (r_p > 0) is no leak's
  signature and is P0106; a "leak" with r_p >= 0 is no leak either, and no air-path monitor
  runs on it.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numpy.typing import NDArray

from dbc.states import FaultFamily
from service.classifier.online import Diagnosis
from service.diagnostics.dtc_table import MAP_THROTTLE_CANDIDATES
from service.diagnostics.memory import SampleVerdict
from service.features.vehicle_enable import OperatingState, VehicleEnableConditions

__all__ = [
    "AIR_PATH_STATES",
    "EGR_SIGNATURE_AIR_FLOW",
    "VEHICLE_SIZE_LIMITS_PERCENT",
    "vehicle_verdict",
]

AIR_PATH_STATES = frozenset((OperatingState.IDLE, OperatingState.PART_LOAD))
"""The vehicle states in which the air-path monitors may run (and the trims and the network
learn)."""

VEHICLE_SIZE_LIMITS_PERCENT: Mapping[FaultFamily, tuple[float, float]] = {
    FaultFamily.LEAK: (0.0, 9.0),
    FaultFamily.EGR: (0.0, 25.0),
    FaultFamily.PRESSURE_SENSOR: (-9.0, 9.0),
    FaultFamily.TEMP_SENSOR: (-6.0, 6.0),
}
"""The size tests' limits on a vehicle (mode 06 reports them). A calibrated real engine's
healthy residuals spread far wider than the simulator's 2 % noise: on the Etios the pressure
residual's held-out p5/p95 is about -6/+7 % on quasi-steady samples (docs/commissioning.md),
a cold idle 5-10 % low, and the IAT heat soak moves the temperature residual by about
+-4 % (+-11 K). So the MAP (and P0068) limit sits between that spread and the 10-12 % of
the smallest sensor faults of the issue's targets, the IAT limit between +-4 % and the
+-10 % of an IAT gain fault, EGR at the issue's smallest EGR target (25 % closed)."""

EGR_SIGNATURE_AIR_FLOW = 0.05
"""An air-flow residual at least this high beside a low temperature residual is EGR closing
(air missing and a cooler mixture), not an IAT reading low (r_m = 1 - 1/k < 0)."""

_AIR_PATH = frozenset((FaultFamily.LEAK, FaultFamily.PRESSURE_SENSOR, FaultFamily.EGR))
_TEMP = frozenset((FaultFamily.TEMP_SENSOR,))


def _beyond(family: FaultFamily, size_percent: float) -> bool:
    lo, hi = VEHICLE_SIZE_LIMITS_PERCENT[family]
    return size_percent < lo or size_percent > hi


def vehicle_verdict(
    diagnosis: Diagnosis,
    state: OperatingState,
    trimmed: NDArray[np.float64],
    size_percent: float,
    temperature_deviation: float | None,
    *,
    ready: bool,
    steady: bool,
    at_limit: bool | None,
) -> SampleVerdict:
    """The verdict of one vehicle sample (module docstring). ``trimmed``: the residuals
    less the trims; ``size_percent``: the decided family's averaged size (for a leak or a
    pressure sensor, the MAP deviation); ``temperature_deviation``: the IAT reading against
    its slow reference (service/features/vehicle_enable.py, ``TemperatureReference``; None:
    the IAT test does not run yet);
    ``ready``: trims learnt and ambient ready;
    ``steady``: the residuals quasi-steady and ``state`` one of :data:`AIR_PATH_STATES`."""
    if not ready:
        return SampleVerdict(None, adaptation_at_limit=at_limit)
    r_p, r_m = float(trimmed[0]), float(trimmed[2])
    temp_off = frozenset() if temperature_deviation is not None else _TEMP
    if temperature_deviation is not None:
        temp_size = 100.0 * temperature_deviation
        egr_like = temperature_deviation < 0.0 and r_m >= EGR_SIGNATURE_AIR_FLOW
        if _beyond(FaultFamily.TEMP_SENSOR, temp_size) and not egr_like:
            return SampleVerdict(FaultFamily.TEMP_SENSOR, temp_size, adaptation_at_limit=at_limit)
        only_temp = SampleVerdict(
            FaultFamily.NONE, disabled=_AIR_PATH, adaptation_at_limit=at_limit
        )
    else:
        only_temp = SampleVerdict(None, adaptation_at_limit=at_limit)
    family = diagnosis.family
    disabled = VehicleEnableConditions.disabled(state) | temp_off
    if diagnosis.unknown or not steady or family in disabled:
        return only_temp
    if family in MAP_THROTTLE_CANDIDATES:
        if r_p >= 0.0 and family is FaultFamily.LEAK:
            return only_temp  # a leak lowers MAP: this is no leak's signature
        if r_p < 0.0:
            failing = _beyond(FaultFamily.PRESSURE_SENSOR, size_percent)
            return SampleVerdict(
                FaultFamily.NONE,
                size_percent if failing else 0.0,
                adaptation_at_limit=at_limit,
                disabled=disabled | frozenset(MAP_THROTTLE_CANDIDATES),
                correlation_failing=failing,
            )
    correlation = None if FaultFamily.PRESSURE_SENSOR in disabled else False
    if family in _AIR_PATH and _beyond(family, size_percent):
        return SampleVerdict(
            family,
            size_percent,
            adaptation_at_limit=at_limit,
            disabled=disabled,
            correlation_failing=correlation,
        )
    # No fault, or a fault the size test passes: every enabled monitor passes.
    return SampleVerdict(
        FaultFamily.NONE,
        adaptation_at_limit=at_limit,
        disabled=disabled,
        correlation_failing=correlation,
    )
