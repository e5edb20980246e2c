"""From one sample period to what the DTC memory records: the verdict and the live values.

Pure functions: service/engine_monitor.py makes the verdict of each classified sample,
service/recorder.py the live values of its period. The verdict mapping (docs/obd.md, the
monitors): an input unlike any trained state leaves every monitor *not run*; the no-fault
state passes them; a fault state fails the monitor of its family with the classifier's
continuous size estimate; no sample at all (stale or silent sensor frames) is lost
communication.
"""

from __future__ import annotations

from dbc.states import FaultFamily
from service.bus.sampling import Sample
from service.classifier.online import Diagnosis
from service.diagnostics.live_values import LiveValues
from service.diagnostics.memory import SampleVerdict

__all__ = ["live_values_of", "verdict_for"]


def verdict_for(
    diagnosis: Diagnosis,
    size_percent: float | None = None,
    *,
    ready: bool = True,
    adaptation_at_limit: bool | None = None,
) -> SampleVerdict:
    """The verdict of one classified sample: unknown (no fault monitor runs) for an input
    unlike the training data or while the monitors are not ready (the baseline trims'
    learning phase), else its family with ``size_percent`` (default: the classifier's
    estimate)."""
    size = diagnosis.size_estimate_percent if size_percent is None else size_percent
    if diagnosis.unknown or not ready:
        return SampleVerdict(None, adaptation_at_limit=adaptation_at_limit)
    if diagnosis.family is FaultFamily.NONE:
        return SampleVerdict(FaultFamily.NONE, adaptation_at_limit=adaptation_at_limit)
    return SampleVerdict(diagnosis.family, size, adaptation_at_limit=adaptation_at_limit)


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
