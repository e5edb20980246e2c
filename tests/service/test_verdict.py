"""The verdict mapping from a diagnosis to what the DTC memory records, and the live values."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from dbc.states import STATES, FaultFamily, state_by_slug
from service.bus.sampling import Sample
from service.classifier.online import Diagnosis, OnlineClassifier
from service.diagnostics.live_values import LiveValues
from service.diagnostics.memory import SampleVerdict
from service.diagnostics.verdict import live_values_of, verdict_for


def diagnosis(slug: str, *, unknown: bool = False, estimate: float | None = None) -> Diagnosis:
    state = state_by_slug(slug)
    return Diagnosis(
        state=state.index,
        family=state.family,
        size_percent=state.size_percent,
        size_estimate_percent=state.size_percent if estimate is None else estimate,
        outputs=np.zeros(len(STATES)),
        residuals=np.zeros(len(STATES)),
        fired=state.family is not FaultFamily.NONE,
        unknown=unknown,
    )


def test_no_fault_passes_every_monitor() -> None:
    assert verdict_for(diagnosis("no-fault")) == SampleVerdict.fault_free()


@pytest.mark.parametrize("slug", ["leak-10", "egr-50-closed", "temp-under-20", "pressure-over-10"])
def test_a_fault_fails_its_family_with_the_size_estimate(slug: str) -> None:
    verdict = verdict_for(diagnosis(slug, estimate=12.5))
    assert verdict == SampleVerdict.fault(state_by_slug(slug).family, 12.5)
    assert not verdict.communication_lost


@pytest.mark.parametrize("slug", ["no-fault", "leak-20"])
def test_an_unknown_input_runs_no_monitor_whatever_the_decided_state(slug: str) -> None:
    verdict = verdict_for(diagnosis(slug, unknown=True))
    assert verdict == SampleVerdict.unknown()
    assert verdict.family is None and not verdict.communication_lost


def test_the_shipped_classifier_through_the_mapping(shipped: OnlineClassifier) -> None:
    classifier = copy.deepcopy(shipped)
    # The no-fault point of the 30 deg reference (docs/classifier.md), then an input far
    # outside anything trained.
    assert verdict_for(classifier.step([30.0, 0.616, 331.7, 3.30])) == SampleVerdict.fault_free()
    assert verdict_for(classifier.step([30.0, 3.0, 900.0, 0.2])) == SampleVerdict.unknown()


def test_live_values_of_a_sample() -> None:
    sample = Sample(10.0, 10.5, (30.0, 0.616, 331.7, 3.3), (50, 25, 25, 50))
    assert live_values_of(sample) == LiveValues(
        manifold_pressure_bar=0.616,
        manifold_temperature_k=331.7,
        engine_speed_krpm=3.3,
        throttle_deg=30.0,
        intake_manifold_valid=True,
        engine_speed_throttle_valid=True,
    )
