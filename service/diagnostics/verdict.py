"""From one sample period to what the DTC memory records: the verdict and the live values.

Pure functions, apart from the service's threads and locks (service/runtime.py calls them).
The verdict mapping (docs/obd.md, the monitors): an input unlike any trained state leaves
every monitor *not run*; the no-fault state passes them; a fault state fails the monitor of
its family with the classifier's continuous size estimate; no sample at all (stale or silent
sensor frames) is lost communication.
"""

from __future__ import annotations

from dbc.states import FaultFamily
from service.bus.sampling import Sample
from service.classifier.online import Diagnosis
from service.diagnostics.live_values import LiveValues
from service.diagnostics.memory import SampleVerdict

__all__ = ["live_values_of", "verdict_for"]


def verdict_for(diagnosis: Diagnosis) -> SampleVerdict:
    """The verdict of one classified sample."""
    if diagnosis.unknown:
        return SampleVerdict.unknown()
    if diagnosis.family is FaultFamily.NONE:
        return SampleVerdict.fault_free()
    return SampleVerdict.fault(diagnosis.family, diagnosis.size_estimate_percent)


def live_values_of(sample: Sample) -> LiveValues:
    """The live values (modes 01/02) of a sample: its four inputs, both frames valid."""
    return LiveValues(
        manifold_pressure_bar=sample.manifold_pressure_bar,
        manifold_temperature_k=sample.manifold_temperature_k,
        engine_speed_krpm=sample.engine_speed_krpm,
        throttle_deg=sample.throttle_deg,
        intake_manifold_valid=True,
        engine_speed_throttle_valid=True,
    )
