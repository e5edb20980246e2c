"""The fault signatures of the nominal engine against the simulator's steady states, single
faults and pairs, and the two-fault / unknown test on them (service/features/fault_signatures.py,
service/diagnostics/isolation.py)."""

from __future__ import annotations

import numpy as np
import pytest

from dbc.states import FaultFamily, UntrainedFamily, UntrainedFault
from service.diagnostics.isolation import IsolationConfig, fits, isolate
from service.features.fault_signatures import physical_signatures, sensor_residuals
from service.features.nominal_engine import NominalEngine
from service.features.residuals import ResidualFrontEnd
from simulator.batch import BatchSimulation, EngineRun
from simulator.faults import Fault
from simulator.modes import parse_mode
from simulator.params import DEFAULT_PARAMETERS

L, E = FaultFamily.LEAK, FaultFamily.EGR
P, T = FaultFamily.PRESSURE_SENSOR, FaultFamily.TEMP_SENSOR
CASES = {
    "leak": (Fault(L, 0.10),),
    "egr": (Fault(E, 0.5),),
    "pressure": (Fault(P, 1.1),),
    "temperature": (Fault(T, 0.9),),
    "leak+egr": (Fault(L, 0.10), Fault(E, 0.5)),
    "leak+pressure": (Fault(L, 0.12), Fault(P, 1.15)),
    "leak+temperature": (Fault(L, 0.12), Fault(T, 0.85)),
    "egr+pressure": (Fault(E, 0.6), Fault(P, 1.15)),
    "egr+temperature": (Fault(E, 0.75), Fault(T, 1.12)),
    "pressure+temperature": (Fault(P, 1.12), Fault(T, 0.88)),
}


@pytest.fixture(scope="module")
def steady() -> dict[tuple[str, str], tuple[np.ndarray, np.ndarray]]:
    """(case, throttle) -> the steady raw sample and the front end's residuals (no noise)."""
    runs, keys = [], []
    for throttle in ("22", "30", "38"):
        for name, faults in (("none", ()), *CASES.items()):
            runs.append(EngineRun(DEFAULT_PARAMETERS, parse_mode(throttle), faults))
            keys.append((name, throttle))
    x = _steady_samples(runs)
    front_end = ResidualFrontEnd()
    for _ in range(200):  # the speed model settles at the steady throttle
        r = front_end(x)
    return {k: (x[i], r[i]) for i, k in enumerate(keys)}


def _steady_samples(runs: list[EngineRun]) -> np.ndarray:
    """The measurements [alpha, p, T, n] after 40 s, without noise: the steady state."""
    simulation = BatchSimulation(runs)
    simulation.advance_to(40.0)
    return simulation.measure(noise=False)


def _predicted(x: np.ndarray, faults: tuple[Fault, ...]) -> np.ndarray:
    size = {f.family: f.magnitude for f in faults}
    engine = NominalEngine()
    sig = physical_signatures(engine, x[0], x[3], [size.get(L, 0.0)], [size.get(E, 0.0)])
    return sensor_residuals(engine, x[0], x[3], sig, size.get(P, 1.0), size.get(T, 1.0))[0]


@pytest.mark.parametrize("throttle", ["22", "30", "38"])
@pytest.mark.parametrize("name", list(CASES))
def test_signatures_match_the_simulators_steady_states(steady, name: str, throttle: str) -> None:
    x, r = steady[(name, throttle)]
    predicted = _predicted(x, CASES[name])
    # Manifold residuals within 0.5 points, speed within 1 point (the linearised speed).
    assert np.abs(predicted[:3] - r[:3]).max() < 0.005, (predicted, r)
    assert abs(predicted[3] - r[3]) < 0.01, (predicted, r)


_ALIKE = {
    ("leak+pressure", "38"): "at 38 deg the leak costs 4.4 % of speed, the one residual that "
    "tells it from the pressure sensor alone: the pair gains 4.8 in chi2, short of pair_gain",
    ("egr+pressure", "22"): "at 22 deg EGR's speed effect is -0.6 %: EGR + pressure and "
    "temperature + pressure sensors fit alike (chi2 0.00 and 0.04)",
}


@pytest.mark.parametrize(
    ("name", "throttle"),
    [
        pytest.param(n, a, marks=pytest.mark.xfail(strict=True, reason=_ALIKE[(n, a)]))
        if (n, a) in _ALIKE
        else (n, a)
        for n in CASES
        if "+" in n
        for a in ("22", "30", "38")
    ],
)
def test_each_pair_is_isolated_with_its_sizes(steady, name: str, throttle: str) -> None:
    x, r = steady[(name, throttle)]
    config = IsolationConfig()
    found = isolate(FaultFamily.NONE, fits(NominalEngine(), x, r, config.sigma), config)
    truth = {f.family: f.size_percent for f in CASES[name]}
    assert not found.unidentified
    assert set(found.families) == set(truth)
    for family, size in found.faults:
        assert abs(size - truth[family]) <= 3.0, (family, size, truth)


def test_a_healthy_engine_and_single_faults_stay_as_the_classifier_says(steady) -> None:
    config = IsolationConfig()
    engine = NominalEngine()
    x, r = steady[("none", "30")]
    assert isolate(FaultFamily.NONE, fits(engine, x, r, config.sigma), config).faults == ()
    for name, family in (("leak", L), ("egr", E), ("pressure", P), ("temperature", T)):
        x, r = steady[(name, "30")]
        found = isolate(family, fits(engine, x, r, config.sigma), config)
        assert found.families == (family,), name


def test_an_engine_speed_sensor_reading_off_is_unidentified() -> None:
    fault = UntrainedFault(UntrainedFamily.SPEED_SENSOR, 1.15)
    x = _steady_samples([EngineRun(DEFAULT_PARAMETERS, parse_mode("30"), (fault,))])
    front_end = ResidualFrontEnd()
    for _ in range(200):
        r = front_end(x)
    config = IsolationConfig()
    for classified in (FaultFamily.NONE, None):
        found = isolate(classified, fits(NominalEngine(), x[0], r[0], config.sigma), config)
        assert found.unidentified, found
