"""The diagnosis front end: the service's nominal engine, the residuals and the baseline trims.

The nominal engine is the service's own (quasi-static) model; the checks compare it with the
simulator's full model at its equilibria, where the two must agree, and show what each fault
does to the residuals at operating points across the envelope.
"""

from __future__ import annotations

import numpy as np
import pytest

from service.features.baseline import BaselineConfig, BaselineTrims
from service.features.nominal_engine import CALIBRATION_FIELDS, NominalEngine
from service.features.residuals import ResidualFrontEnd
from simulator import model
from simulator.params import DEFAULT_PARAMETERS

ANGLES = (20.0, 25.0, 30.0, 35.0, 40.0)


def _measured(ss: model.SteadyState, pressure_factor: float = 1.0, temp_factor: float = 1.0):
    s = ss.state
    return np.array(
        [
            ss.throttle_deg,
            s.manifold_pressure_bar * pressure_factor,
            s.manifold_temperature_k * temp_factor,
            s.engine_speed_krpm,
        ]
    )


def _settled(front_end: ResidualFrontEnd, x: np.ndarray, samples: int = 40) -> np.ndarray:
    """Residuals after the speed model has run long enough on a constant sample."""
    out = front_end(x)
    for _ in range(samples):
        out = front_end(x)
    return out


def test_nominal_engine_defaults_are_the_simulators_engine() -> None:
    nominal = NominalEngine()
    for name, value in nominal.model_dump(exclude=set(CALIBRATION_FIELDS)).items():
        assert getattr(DEFAULT_PARAMETERS, name) == value, name
    assert all(getattr(nominal, name) is None for name in CALIBRATION_FIELDS)


@pytest.mark.parametrize("throttle_deg", ANGLES)
def test_steady_pressure_and_map_agree_with_the_simulator(throttle_deg: float) -> None:
    ss = model.steady_state(DEFAULT_PARAMETERS, throttle_deg)
    nominal = NominalEngine()
    n = ss.state.engine_speed_krpm
    exact = float(nominal.steady_pressure_bar(throttle_deg, n))
    assert exact == pytest.approx(ss.state.manifold_pressure_bar, rel=1e-9)
    assert float(nominal.pressure_map(throttle_deg, n)) == pytest.approx(exact, rel=1.2e-4)
    refined = float(nominal.equilibrium_pressure_bar(throttle_deg, n))
    assert refined == pytest.approx(exact, rel=1e-8)
    # At the equilibrium the nominal crankshaft neither speeds up nor slows down.
    assert abs(float(nominal.speed_rate_krpm_s(throttle_deg, n))) < 2e-3


@pytest.mark.parametrize("throttle_deg", ANGLES)
def test_healthy_engine_has_zero_residuals_at_every_throttle(throttle_deg: float) -> None:
    ss = model.steady_state(DEFAULT_PARAMETERS, throttle_deg)
    r = _settled(ResidualFrontEnd(), _measured(ss))
    assert np.max(np.abs(r)) < 2e-4, r


@pytest.mark.parametrize("throttle_deg", ANGLES)
def test_each_fault_moves_its_own_residual(throttle_deg: float) -> None:
    p = DEFAULT_PARAMETERS
    front_end = ResidualFrontEnd()
    leak = _settled(front_end, _measured(model.steady_state(p, throttle_deg, leak_fraction=0.1)))
    front_end.reset()
    # A leak of l is an air-flow residual of l anywhere (eq. 4), with less pressure and speed.
    assert leak[2] == pytest.approx(0.10, abs=1e-4)
    assert leak[0] < -0.04 and leak[3] < -0.03 and abs(leak[1]) < 1e-4
    healthy = model.steady_state(p, throttle_deg)
    for factor in (0.8, 0.9, 1.1, 1.2):
        front_end.reset()
        pressure = _settled(front_end, _measured(healthy, pressure_factor=factor))
        assert pressure[0] == pytest.approx(factor - 1.0, abs=2e-4)
        assert abs(pressure[1]) < 1e-4 and abs(pressure[3]) < 2e-4
        front_end.reset()
        temp = _settled(front_end, _measured(healthy, temp_factor=factor))
        assert temp[1] == pytest.approx(factor - 1.0, abs=1e-9)
        assert abs(temp[0]) < 2e-4 and abs(temp[3]) < 2e-4
    front_end.reset()
    egr = _settled(
        front_end, _measured(model.steady_state(p, throttle_deg, egr_closed_fraction=1.0))
    )
    share = p.egr_share_of_inflow
    assert egr[2] == pytest.approx(share, abs=1e-4)  # c e / (1 + e) with c = 1
    assert egr[1] == pytest.approx(298.0 / model.mixing_temperature_k(p) - 1.0, abs=1e-6)


def test_front_end_runs_a_batch_of_engines_as_each_alone() -> None:
    p = DEFAULT_PARAMETERS
    rows = np.stack([_measured(model.steady_state(p, a)) for a in ANGLES]) * 1.01
    batch = ResidualFrontEnd()
    singles = [ResidualFrontEnd() for _ in ANGLES]
    for _ in range(5):
        together = batch(rows)
        alone = np.stack([fe(row) for fe, row in zip(singles, rows, strict=True)])
        np.testing.assert_allclose(together, alone, rtol=0, atol=1e-15)


def test_speed_model_follows_a_throttle_step_like_the_engine() -> None:
    """The parallel speed model settles where the engine does after a throttle step."""
    p = DEFAULT_PARAMETERS
    low, high = model.steady_state(p, 22.0), model.steady_state(p, 38.0)
    front_end = ResidualFrontEnd()
    front_end(_measured(low))
    x = _measured(high)
    x[3] = low.state.engine_speed_krpm  # the engine has not sped up yet
    first = front_end(x)
    assert first[3] < -0.01  # the model speeds up at once, the engine lags one sample
    assert abs(_settled(front_end, _measured(high))[3]) < 2e-4


def test_air_flow_residual_is_bounded_when_the_pressure_reads_ambient() -> None:
    x = np.array([30.0, 1.05, 331.7, 3.3])  # a sensor reading above ambient: no inflow
    r = ResidualFrontEnd()(x)
    assert np.all(np.isfinite(r)) and r[2] == -1.0


# --- baseline trims ------------------------------------------------------------------------


def test_learning_phase_takes_the_mean_of_every_sample() -> None:
    trims = BaselineTrims(config=BaselineConfig(warmup_samples=10, bound=0.05))
    rng = np.random.default_rng(1)
    samples = 0.02 + 0.001 * rng.standard_normal((10, 4))
    for r in samples:
        assert trims.learning
        trims.learn(r, confident_healthy=False)  # unconditional in the learning phase
    assert not trims.learning
    expected = samples.mean(axis=0)
    expected[3] = 0.0  # the speed trim is left to tracking: the load moves it as much
    np.testing.assert_allclose(trims.trims, expected, atol=1e-15)
    np.testing.assert_allclose(trims.correct(samples[0]), samples[0] - expected)


def test_after_learning_only_confident_healthy_samples_move_the_trims() -> None:
    config = BaselineConfig(warmup_samples=1, time_constant_samples=100.0, bound=0.05)
    trims = BaselineTrims(config=config)
    trims.learn(np.zeros(4), confident_healthy=False)
    for _ in range(50):
        trims.learn(np.full(4, 0.10), confident_healthy=False)  # a fault: not learnt
    np.testing.assert_array_equal(trims.trims, np.zeros(4))
    trims.learn(np.full(4, 0.01), confident_healthy=True)
    np.testing.assert_allclose(trims.trims, np.full(4, 0.01 / 100.0))


def test_trims_stay_within_their_bound_and_say_so() -> None:
    config = BaselineConfig(warmup_samples=5, time_constant_samples=1.0, bound=0.05)
    trims = BaselineTrims(config=config)
    for _ in range(5):  # in the learning phase, within twice the bound: learnt
        trims.learn(np.array([0.09, -0.09, 0.01, 0.0]), confident_healthy=False)
    np.testing.assert_allclose(trims.trims, [0.05, -0.05, 0.01, 0.0])
    trims.learn(np.array([0.2, -0.2, 0.01, 0.0]), confident_healthy=True)  # tracking
    np.testing.assert_allclose(trims.trims, [0.05, -0.05, 0.01, 0.0])
    assert trims.at_limit.tolist() == [True, True, False, False]


def test_non_finite_samples_are_not_learnt() -> None:
    trims = BaselineTrims(config=BaselineConfig(warmup_samples=3))
    trims.learn(np.array([np.nan, 0.0, 0.0, 0.0]), confident_healthy=True)
    assert int(trims.learnt_samples) == 0
    np.testing.assert_array_equal(trims.trims, np.zeros(4))


def test_batch_trims_learn_per_engine() -> None:
    trims = BaselineTrims(engines=2, config=BaselineConfig(warmup_samples=1))
    trims.learn(np.array([[0.01] * 4, [0.02] * 4]), confident_healthy=[False, False])
    trims.learn(np.array([[0.03] * 4, [0.03] * 4]), confident_healthy=[True, False])
    assert trims.learnt_samples.tolist() == [2, 1]
    assert trims.trims[1].tolist() == [0.02, 0.02, 0.02, 0.0]


def test_trims_round_trip_and_reject_malformed_state() -> None:
    trims = BaselineTrims(config=BaselineConfig(warmup_samples=2))
    trims.learn(np.array([0.01, -0.02, 0.03, 0.0]), confident_healthy=False)
    again = BaselineTrims(config=BaselineConfig(warmup_samples=2))
    again.load_dict(trims.to_dict())
    np.testing.assert_array_equal(again.trims, trims.trims)
    assert int(again.learnt_samples) == 1
    for bad in (
        None,
        {"version": 99},
        {**trims.to_dict(), "trims": [0.0, "x", 0.0, 0.0]},
        {**trims.to_dict(), "learnt_samples": -1},
        {**trims.to_dict(), "trims": [0.0]},
    ):
        with pytest.raises(ValueError, match="baseline trims"):
            again.load_dict(bad)
    np.testing.assert_array_equal(again.trims, trims.trims)


def test_learning_phase_counts_but_does_not_learn_a_gross_fault() -> None:
    trims = BaselineTrims(config=BaselineConfig(warmup_samples=4, bound=0.05))
    trims.learn(np.array([0.01, 0.0, -0.01, 0.0]), confident_healthy=False)
    trims.learn(np.array([0.20, 0.0, -0.25, 0.0]), confident_healthy=False)  # a 20 % sensor
    trims.learn(np.array([0.03, 0.0, -0.03, 0.0]), confident_healthy=False)
    trims.learn(np.array([0.20, 0.0, -0.25, 0.0]), confident_healthy=False)
    assert not trims.learning
    np.testing.assert_allclose(trims.trims, [0.02, 0.0, -0.02, 0.0])
