"""One engine's per-sample diagnosis (service/engine_monitor.py): the size from the residuals,
the learning phase and the enable condition, with the shipped residual model."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from dbc.states import FaultFamily
from service.classifier.online import NonFiniteInputError, OnlineClassifier
from service.engine_monitor import EngineDiagnosis, residual_size_percent
from service.features.baseline import BaselineConfig, BaselineTrims
from service.features.residuals import ResidualFrontEnd
from simulator import model
from simulator.params import DEFAULT_PARAMETERS

P = DEFAULT_PARAMETERS


def _settled_residuals(ss: model.SteadyState, pressure: float = 1.0, temp: float = 1.0):
    s = ss.state
    x = np.array(
        [ss.throttle_deg, s.manifold_pressure_bar * pressure, s.manifold_temperature_k * temp,
         s.engine_speed_krpm]
    )  # fmt: skip
    front_end = ResidualFrontEnd()
    for _ in range(40):
        r = front_end(x)
    return x, r


@pytest.mark.parametrize("throttle_deg", [22.0, 30.0, 38.0])
def test_the_size_comes_from_the_residuals_at_any_throttle(throttle_deg: float) -> None:
    _, leak = _settled_residuals(model.steady_state(P, throttle_deg, leak_fraction=0.125))
    assert residual_size_percent(FaultFamily.LEAK, leak) == pytest.approx(12.5, abs=0.05)
    for closed in (0.25, 0.6, 1.0):
        _, egr = _settled_residuals(model.steady_state(P, throttle_deg, egr_closed_fraction=closed))
        assert residual_size_percent(FaultFamily.EGR, egr) == pytest.approx(100 * closed, abs=0.5)
    healthy = model.steady_state(P, throttle_deg)
    _, pressure = _settled_residuals(healthy, pressure=0.85)
    assert residual_size_percent(FaultFamily.PRESSURE_SENSOR, pressure) == pytest.approx(-15.0)
    _, temp = _settled_residuals(healthy, temp=1.15)
    assert residual_size_percent(FaultFamily.TEMP_SENSOR, temp) == pytest.approx(15.0)
    assert residual_size_percent(FaultFamily.NONE, temp) == 0.0


@pytest.fixture
def engine(shipped_residual: OnlineClassifier) -> EngineDiagnosis:
    trims = BaselineTrims(config=BaselineConfig(warmup_samples=4))
    return EngineDiagnosis(copy.deepcopy(shipped_residual), ResidualFrontEnd(), trims)


def test_no_monitor_runs_in_the_learning_phase(engine: EngineDiagnosis) -> None:
    x, _ = _settled_residuals(model.steady_state(P, 30.0))
    steps = [engine.step(x) for _ in range(8)]
    assert [s.ready for s in steps] == [False] * 4 + [True] * 4
    assert all(s.verdict.family is None for s in steps[:4])  # unknown: not run
    assert all(s.verdict.family is FaultFamily.NONE for s in steps[5:])


def test_a_jump_in_the_residuals_is_not_a_verdict(engine: EngineDiagnosis) -> None:
    healthy = model.steady_state(P, 30.0)
    x, _ = _settled_residuals(healthy)
    for _ in range(6):
        engine.step(x)
    faulty, _ = _settled_residuals(healthy, pressure=1.2)
    jump, settling, settled = (engine.step(faulty) for _ in range(3))
    assert not jump.steady and jump.verdict.family is None
    assert not settling.steady and settling.verdict.family is None  # STEADY_SAMPLES = 2
    assert settled.steady and settled.verdict.family is FaultFamily.PRESSURE_SENSOR
    assert settled.size_percent == pytest.approx(20.0, abs=0.5)


def test_a_non_finite_sample_changes_nothing(engine: EngineDiagnosis) -> None:
    x, _ = _settled_residuals(model.steady_state(P, 30.0))
    engine.step(x)
    learnt = int(engine.trims.learnt_samples) if engine.trims is not None else 0
    with pytest.raises(NonFiniteInputError, match="manifold_pressure_bar=nan"):
        engine.step([30.0, float("nan"), 331.7, 3.3])
    assert engine.trims is not None and int(engine.trims.learnt_samples) == learnt
