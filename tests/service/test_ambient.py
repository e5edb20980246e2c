"""The barometric pressure learner and the choice of the front end's ambient inputs.

Samples come from the simulator's steady states (simulator.model) at the ambient of each case,
at the service's 0.5 s sample period; no mocks.
"""

from __future__ import annotations

import numpy as np
import pytest

from service.features.ambient import (
    BaroLearner,
    BaroLearnerConfig,
    BaroSource,
    select_ambient,
)
from service.features.ambient_checks import (
    AmbientTemperaturePlausibility,
    BaroPlausibility,
)
from service.features.nominal_engine import NominalEngine
from service.features.residuals import ResidualFrontEnd
from simulator import model
from simulator.params import EngineParameters

PERIOD_S = 0.5


def _steady(pa: float, ta: float, throttle_deg: float, **kw: float) -> tuple[float, float]:
    """(MAP, speed) of the simulator's engine at equilibrium."""
    params = EngineParameters(ambient_pressure_bar=pa, ambient_temperature_k=ta)
    s = model.steady_state(params, throttle_deg, **kw).state
    return s.manifold_pressure_bar, s.engine_speed_krpm


def _feed(
    learner: BaroLearner,
    t0: float,
    samples: int,
    map_bar: float,
    n: float,
    alpha: float,
    ta: float | None = None,
    **kw: bool,
) -> float:
    t = t0
    for _ in range(samples):
        learner.update(t, map_bar, n, alpha, ta, **kw)
        t += PERIOD_S
    return t


def test_without_a_reading_the_value_is_the_default_or_the_stored_one_and_not_ready() -> None:
    learner = BaroLearner()
    assert learner.status.source is BaroSource.DEFAULT
    assert learner.status.pressure_bar == 1.013 and not learner.status.ready
    assert learner.value_to_store() is None
    stored = BaroLearner(stored_bar=0.84)
    assert stored.status.source is BaroSource.STORED
    assert stored.status.pressure_bar == 0.84 and not stored.status.ready
    assert stored.value_to_store() == 0.84
    assert BaroLearner(stored_bar=0.2).status.source is BaroSource.DEFAULT  # implausible


def test_key_on_engine_off_reading_is_learnt_after_the_manifold_settles() -> None:
    """Engine stopped after running: the manifold refills from idle vacuum within a second;
    the 2 s settle keeps those samples out, the mean of the rest is baro."""
    learner = BaroLearner()
    t = _feed(learner, 0.0, 4, 0.35, 0.8, 5.0)  # idle
    for map_bar in (0.45, 0.70, 0.79, 0.80):  # stopped, refilling
        status = learner.update(t, map_bar, 0.0, 5.0)
        t += PERIOD_S
        assert not status.learnt
    readings = [0.80, 0.81, 0.80, 0.79]  # 1 kPa quantisation around 0.80 bar
    for map_bar in readings:
        status = learner.update(t, map_bar, 0.0, 5.0)
        t += PERIOD_S
    assert status.learnt and status.ready and status.source is BaroSource.ENGINE_OFF
    assert status.pressure_bar == pytest.approx(np.mean(readings), abs=1e-12)
    assert status.fresh and status.updated_s == t - PERIOD_S
    # Cranking (200 rpm) is not "stopped"; the value stays, no longer fresh.
    status = learner.update(t, 0.60, 0.2, 5.0)
    assert status.learnt and not status.fresh and status.pressure_bar == pytest.approx(0.80)
    assert learner.value_to_store() == pytest.approx(0.80)


def test_engine_off_settle_restarts_after_a_gap_and_hold_blocks_it() -> None:
    learner = BaroLearner()
    t = _feed(learner, 0.0, 3, 0.9, 0.0, 0.0)
    t = _feed(learner, t + 60.0, 4, 0.9, 0.0, 0.0)  # a gap: the settle starts again
    assert not learner.status.learnt
    _feed(learner, t, 10, 0.9, 0.0, 0.0, hold=True)
    assert not learner.status.learnt


@pytest.mark.parametrize(("pa", "ta"), [(0.80, 268.0), (0.75, 253.0), (1.013, 318.0)])
def test_wide_open_throttle_at_low_speed_learns_baro(pa: float, ta: float) -> None:
    map_bar, n = _steady(pa, ta, 90.0, load_factor=8.0)  # ~1.7-2.0 krpm
    learner = BaroLearner()
    for k in range(2):  # the first has no predecessor to be steady with, the second is one
        status = learner.update(k * PERIOD_S, map_bar, n, 90.0, ta)
        assert not status.learnt
    status = learner.update(2 * PERIOD_S, map_bar, n, 90.0, ta)
    assert status.learnt and status.source is BaroSource.WIDE_OPEN_THROTTLE
    assert status.pressure_bar == pytest.approx(pa, rel=1e-6)  # the same eq. 1 at equilibrium


def test_part_throttle_and_unsteady_samples_never_learn() -> None:
    learner = BaroLearner()
    for alpha in (20.0, 30.0, 40.0, 60.0):
        map_bar, n = _steady(0.8, 298.0, alpha)
        _feed(learner, 0.0, 10, map_bar, n, alpha)
        assert not learner.status.learnt, alpha
    map_bar, n = _steady(0.8, 298.0, 90.0, load_factor=8.0)
    t = 100.0
    for k in range(10):  # the throttle swings by 5 deg from sample to sample
        learner.update(t, map_bar, n, 90.0 - 5.0 * (k % 2))
        t += PERIOD_S
    assert not learner.status.learnt


@pytest.mark.parametrize("fault", [{"leak_fraction": 0.2}, {"egr_closed_fraction": 1.0}])
def test_the_air_path_faults_cannot_be_learnt_into_baro(fault: dict[str, float]) -> None:
    """Where the learner is enabled a 20 % leak or a closed EGR valve moves MAP / r by at most
    the 0.5 % the sensitivity bound allows."""
    pa, ta = 0.80, 268.0
    learner = BaroLearner()
    for alpha, load in ((90.0, 8.0), (80.0, 6.0)):
        map_bar, n = _steady(pa, ta, alpha, load_factor=load, **fault)
        ratio, sensitivity = learner.wot_ratio(alpha, n, ta)
        if ratio < 0.97 or sensitivity > 0.005:
            continue
        _feed(learner, 0.0, 3, map_bar, n, alpha, ta)
        assert learner.status.learnt
        assert abs(learner.status.pressure_bar / pa - 1.0) < 0.005
        break
    else:  # pragma: no cover - the operating points above are in the enabled region
        pytest.fail("no enabled operating point")


def test_enable_region_of_the_nominal_engine() -> None:
    """The docstring's figures: the highest speed each throttle angle is enabled at."""
    learner = BaroLearner()
    cfg = learner.config
    speeds = np.arange(0.5, 6.0, 0.1)
    top = {}
    for alpha in (50.0, 60.0, 70.0, 80.0, 90.0):
        ok = []
        for n in speeds:
            r, s = learner.wot_ratio(alpha, float(n))
            if r >= cfg.wot_min_ratio and s <= cfg.wot_max_sensitivity:
                ok.append(n)
        top[alpha] = round(max(ok), 1)
    assert top == {50.0: 1.0, 60.0: 1.6, 70.0: 2.3, 80.0: 3.1, 90.0: 4.0}
    assert all(learner.wot_ratio(a, 2.5)[0] < 0.97 for a in (20.0, 30.0, 40.0))


def test_tracking_is_rate_bounded_after_the_first_value_and_follows_a_climb() -> None:
    """Learnt at sea level, then a climb of 1.013 -> 0.75 bar in 20 min (the issue's
    profile) with a 2 s WOT event every 2 min: the bound (4e-4 bar/s) lets it follow, and
    the value never moves faster than the bound."""
    ta = 288.0
    learner = BaroLearner()
    sea_map, sea_n = _steady(1.013, ta, 90.0, load_factor=8.0)
    _feed(learner, 0.0, 3, sea_map, sea_n, 90.0, ta)
    assert learner.status.pressure_bar == pytest.approx(1.013, rel=1e-6)
    previous = learner.status
    for minute in range(2, 21, 2):
        t = minute * 60.0
        pa = 1.013 - (1.013 - 0.75) * minute / 20.0
        map_bar, n = _steady(pa, ta, 90.0, load_factor=8.0)
        for _ in range(4):
            status = learner.update(t, map_bar, n, 90.0, ta)
            assert status.updated_s is not None and previous.updated_s is not None
            if status.updated_s != previous.updated_s:
                rate = abs(status.pressure_bar - previous.pressure_bar) / (
                    status.updated_s - previous.updated_s
                )
                assert rate <= learner.config.max_rate_bar_s * (1 + 1e-9)
                previous = status
            t += PERIOD_S
        assert status.pressure_bar == pytest.approx(pa, abs=2e-3), minute
    # A step no road makes (a MAP sensor reading 10 % high from now on) is absorbed only at
    # the bound: 2e-4 bar per sample.
    map_bar, n = _steady(0.75, ta, 90.0, load_factor=8.0)
    before = learner.status.pressure_bar
    status = learner.update(t, map_bar * 1.1, n, 90.0, ta)
    assert status.pressure_bar - before <= 4e-4 * PERIOD_S + 1e-12
    held = learner.update(t + PERIOD_S, map_bar * 1.1, n, 90.0, ta, hold=True)
    assert held.pressure_bar == status.pressure_bar


def test_learner_config_is_checked() -> None:
    with pytest.raises(ValueError):
        BaroLearnerConfig(range_bar=(1.1, 0.5))
    with pytest.raises(ValueError):
        BaroLearnerConfig(wot_flow_deficit=1.0)


# --- select_ambient ---------------------------------------------------------------------


def test_select_ambient_prefers_a_plausible_sensor_then_the_learnt_value() -> None:
    engine = NominalEngine()
    baro_check = BaroPlausibility().update(0.0, 0.80)
    temp_check = AmbientTemperaturePlausibility().update(0.0, 268.0)
    chosen = select_ambient(
        engine,
        baro_bar=0.80,
        baro_check=baro_check,
        temperature_k=268.0,
        temperature_check=temp_check,
    )
    assert (chosen.pressure_bar, chosen.temperature_k, chosen.ready) == (0.80, 268.0, True)
    # No sensors at all and nothing learnt: not ready; the temperature stays nominal.
    learner = BaroLearner()
    none = select_ambient(engine, learnt=learner.status)
    assert not none.ready and none.reason == "baro not learnt"
    assert (none.pressure_bar, none.temperature_k) == (1.013, 298.0)
    # Learnt: ready on the learnt value.
    _feed(learner, 0.0, 8, 0.82, 0.0, 0.0)
    learnt = select_ambient(engine, learnt=learner.status)
    assert learnt.ready and learnt.pressure_bar == pytest.approx(0.82)
    # An implausible sensor falls back to the learnt value, or is not ready without it.
    bad = BaroPlausibility().update(0.0, 0.30)
    assert not bad.usable
    fallback = select_ambient(engine, baro_bar=0.30, baro_check=bad, learnt=learner.status)
    assert fallback.ready and fallback.pressure_bar == pytest.approx(0.82)
    alone = select_ambient(engine, baro_bar=0.30, baro_check=bad)
    assert not alone.ready and alone.reason == "baro sensor implausible"
    hot = AmbientTemperaturePlausibility().update(0.0, 400.0)
    t_bad = select_ambient(engine, baro_bar=0.8, temperature_k=400.0, temperature_check=hot)
    assert not t_bad.ready and "temperature" in t_bad.reason and t_bad.temperature_k == 298.0


def test_learnt_baro_through_select_ambient_gives_the_front_end_zero_residuals() -> None:
    """Key on at 2,000 m and -20 degC with no baro sensor: the engine-off MAP is learnt, and
    the healthy engine's residuals are zero on the learnt p_a (and far off without it)."""
    pa, ta = 0.80, 253.0
    engine = NominalEngine()
    learner = BaroLearner(stored_bar=1.013)  # parked at sea level last time
    t = _feed(learner, 0.0, 8, pa, 0.0, 0.0)
    plaus = AmbientTemperaturePlausibility()
    chosen = select_ambient(
        engine,
        learnt=learner.status,
        temperature_k=ta,
        temperature_check=plaus.update(t, ta),
    )
    assert chosen.ready and chosen.pressure_bar == pytest.approx(pa)
    params = EngineParameters(ambient_pressure_bar=pa, ambient_temperature_k=ta)
    s = model.steady_state(params, 30.0).state
    x = np.array([30.0, s.manifold_pressure_bar, s.manifold_temperature_k, s.engine_speed_krpm])
    fe = ResidualFrontEnd()
    for _ in range(41):
        r = fe(x, chosen.pressure_bar, chosen.temperature_k)
    assert np.max(np.abs(r)) < 1e-6
