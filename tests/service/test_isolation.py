"""The decision of the two-fault / unknown test on given fits (service/diagnostics/isolation.py):
the classifier first, a pair only where it explains the sample much better, unidentified
where nothing does."""

from __future__ import annotations

import itertools

import pytest

from dbc.states import FaultFamily
from service.diagnostics.isolation import FAMILIES, Fit, IsolationConfig, isolate

L, E, P, T = FAMILIES
CONFIG = IsolationConfig()
SIZE = {L: 12.0, E: 60.0, P: 15.0, T: -15.0}


def _fits(chi2: dict[frozenset[FaultFamily], float], default: float = 100.0):
    out = {frozenset(): Fit(frozenset(), chi2.get(frozenset(), default), {})}
    for n in (1, 2):
        for combo in itertools.combinations(FAMILIES, n):
            key = frozenset(combo)
            out[key] = Fit(key, chi2.get(key, default), {f: SIZE[f] for f in combo})
    return out


def test_the_classifiers_family_stays_when_it_fits_and_no_pair_gains_enough() -> None:
    fits = _fits({frozenset({L}): 1.0, frozenset({L, T}): 0.5})
    assert isolate(L, fits, CONFIG).faults == ((L, 12.0),)


def test_a_pair_replaces_the_classifiers_family_only_where_that_does_not_fit_at_all() -> None:
    fits = _fits({frozenset({T}): 40.0, frozenset({E, P}): 0.1, frozenset(): 60.0})
    found = isolate(T, fits, CONFIG)
    assert found.faults == ((E, 60.0), (P, 15.0)) and not found.unidentified
    # within the novelty limit the classifier's single decision stands (single faults as before)
    fits[frozenset({T})] = Fit(frozenset({T}), 20.0, {T: -15.0})
    assert isolate(T, fits, CONFIG).faults == ((T, -15.0),)


def test_pairs_are_found_where_the_classifier_saw_no_fault() -> None:
    fits = _fits({frozenset(): 20.0, frozenset({L, P}): 0.2, frozenset({P}): 7.0})
    assert isolate(FaultFamily.NONE, fits, CONFIG).families == (L, P)


def test_a_pair_holds_with_half_the_gain_once_found() -> None:
    fits = _fits({frozenset(): 20.0, frozenset({L, P}): 1.0, frozenset({P}): 5.0})
    assert isolate(FaultFamily.NONE, fits, CONFIG).families == ()
    held = isolate(FaultFamily.NONE, fits, CONFIG, previous_pair=frozenset({L, P}))
    assert held.families == (L, P)


def test_a_pair_with_a_size_below_its_mode_06_limit_is_not_two_faults() -> None:
    fits = _fits({frozenset(): 20.0, frozenset({L, P}): 0.2, frozenset({P}): 7.0})
    small = Fit(frozenset({L, P}), 0.2, {L: 1.0, P: 15.0})
    fits[frozenset({L, P})] = small
    assert isolate(FaultFamily.NONE, fits, CONFIG).families == ()


@pytest.mark.parametrize("classified", [FaultFamily.NONE, L, None])
def test_nothing_that_fits_is_unidentified(classified: FaultFamily | None) -> None:
    found = isolate(classified, _fits({}, default=50.0), CONFIG)
    assert found.unidentified and found.faults == ()


def test_the_classifiers_decision_stands_up_to_the_novelty_limit() -> None:
    fits = _fits({frozenset({L}): 20.0}, default=50.0)
    assert isolate(L, fits, CONFIG).families == (L,)
    assert isolate(FaultFamily.NONE, _fits({frozenset(): 30.0}), CONFIG).faults == ()


def test_bad_thresholds_are_refused() -> None:
    with pytest.raises(ValueError, match="sigma"):
        IsolationConfig(sigma=(0.01, 0.0, 0.01, 0.01))
    with pytest.raises(ValueError, match="fit_limit"):
        IsolationConfig(fit_limit=40.0, novelty_limit=36.0)


def test_one_familys_fit_from_its_own_grid_rows_is_the_full_grids_and_decides_alike() -> None:
    # isolate_sample narrows the grid to the classified family where that fit alone decides
    # (a fault's every sample): the same fit, and the same decision as the full grid's.
    import numpy as np

    from service.diagnostics.isolation import fits, isolate_sample
    from service.features.nominal_engine import NominalEngine

    engine, config = NominalEngine(), IsolationConfig()
    rng = np.random.default_rng(1)
    for i in range(40):
        x = np.array([rng.uniform(15.0, 45.0), 0.5, 310.0, rng.uniform(1.5, 4.5)])
        r = rng.normal(0.0, 0.08, 4)
        ambient = {} if i % 2 else {"ambient_pressure_bar": 0.8, "ambient_temperature_k": 260.0}
        full = fits(engine, x, r, config.sigma, **ambient)
        for family in FAMILIES:
            one = frozenset({family})
            assert fits(engine, x, r, config.sigma, only=one, **ambient) == {one: full[one]}
            manifold = float(np.sum((r[:3] / np.asarray(config.sigma[:3])) ** 2))
            assert isolate_sample(engine, x, r, family, config, **ambient) == isolate(
                family, full, config, None, manifold
            )
