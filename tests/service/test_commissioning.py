"""Commissioning's pieces: the training range chosen over a calibrated engine's drives, the
trims without a learning phase, and settings files naming files relative to themselves."""

from __future__ import annotations

import numpy as np
import pytest

from dbc.states import STATES
from service.assembly import baseline_config
from service.calibration.training_set import (
    BELOW_CLOSED_DEG,
    OperatingPoint,
    load_factor_for,
    operating_points,
    simulated_engine,
    training_spec,
)
from service.features.baseline import BaselineConfig, BaselineTrims
from service.features.nominal_engine import NominalEngine
from service.settings import SettingsError, load_settings
from simulator import model
from simulator.batch import BatchSimulation, EngineRun
from simulator.params import DEFAULT_PARAMETERS


def test_load_factor_closes_the_power_balance_of_the_simulated_steady_state() -> None:
    """On the load law's own steady states (load factor 1 and 1.3), the load factor found
    for their (throttle, speed) is that load factor."""
    for load in (1.0, 1.3):
        for alpha in (22.0, 30.0, 38.0):
            steady = model.steady_state(DEFAULT_PARAMETERS, alpha, load_factor=load)
            found = load_factor_for(DEFAULT_PARAMETERS, alpha, steady.state.engine_speed_krpm)
            assert found == pytest.approx(load, rel=1e-6)


def test_operating_points_cover_the_samples_and_hold_them_in_simulation() -> None:
    rng = np.random.default_rng(3)
    throttle = np.r_[np.full(200, 12.0), rng.uniform(16.0, 34.0, 400)]
    speed = np.r_[rng.uniform(0.75, 0.85, 200), rng.uniform(1.2, 3.2, 400)]
    points = operating_points(DEFAULT_PARAMETERS, throttle, speed)
    levels = sorted({p.throttle_deg for p in points})
    assert levels[0] == 12.0 and levels[-1] == pytest.approx(throttle.max(), abs=0.01)
    assert len(levels) >= 5
    assert min(p.speed_krpm for p in points) < 0.85 and max(p.speed_krpm for p in points) > 2.5
    # every point held: the speed controller at the point's load keeps the speed there
    spec = training_spec(points, closed_deg=12.0)
    held = [s for s in spec.sets if "krpm at" in s.description]
    open_loop = [s for s in spec.sets if "open loop" in s.description]
    assert len(held) == len(points) and 0 < len(open_loop) <= len(points)
    runs = [EngineRun(mode=s.mode) for s in held]
    sim = BatchSimulation(runs)
    sim.advance_to(20.0)
    speeds = sim.states()[:, 2]
    assert np.allclose(speeds, [p.speed_krpm for p in points], rtol=0.01)
    # open loop, the load factor alone holds the point's speed
    stable = [p for p in points if p.load_factor >= 0.2 and p.throttle_deg > 12.0]
    sim = BatchSimulation([EngineRun(mode=s.mode) for s in open_loop])
    sim.advance_to(20.0)
    assert np.allclose(sim.states()[:, 2], [p.speed_krpm for p in stable], rtol=0.01)
    # decelerations end at the idle (the lowest-speed closed-throttle point)
    decel = [s for s in spec.sets if s.description.startswith("deceleration")]
    assert decel and all(s.mode.speed_reference(39.0) < 0.85 for s in decel)
    closed_loop = [s for s in spec.sets if s.mode.closed_loop]
    assert len(closed_loop) == len(spec.sets) - len(open_loop)
    assert all(s.mode.pid.throttle_min_deg == 12.0 - BELOW_CLOSED_DEG for s in closed_loop)


def test_a_calibrated_idle_below_the_models_friction_is_held_as_a_motored_engine() -> None:
    """A throttle table whose closed area is too small for the model's friction at idle: the
    load factor there is negative, and the speed controller holds it, under every Table 1
    fault too (the throttle table goes below the closed position for the EGR faults)."""
    engine = NominalEngine(
        throttle_table_deg=(12.0, 20.0, 40.0, 90.0),
        throttle_table_area=(0.004, 0.03, 0.2, 1.0),
    )
    params = simulated_engine(engine)
    assert params.throttle_table_deg is not None
    assert params.throttle_table_deg[0] == 12.0 - BELOW_CLOSED_DEG
    assert load_factor_for(params, 12.35, 0.75) < 0
    points = operating_points(params, np.full(50, 12.0), np.full(50, 0.75))
    assert len(points) == 1 and points[0].load_factor < 0
    spec = training_spec(points, closed_deg=12.0)
    runs = [
        EngineRun(params=params, mode=spec.sets[0].mode, faults=(s.fault(0.0),)) for s in STATES[1:]
    ]
    sim = BatchSimulation(runs)
    sim.advance_to(30.0)
    assert np.allclose(sim.states()[:, 2], 0.75, rtol=0.02)


def test_training_sets_can_be_sized() -> None:
    points = [OperatingPoint(10.0 + k, 1.0 + 0.2 * k, 1.0) for k in range(6)]
    full = training_spec(points, closed_deg=10.0)
    small = training_spec(points, closed_deg=10.0, max_sets=4)
    # held, steps between neighbours, decelerations from above 1.2 x the idle speed
    assert len(full.sets) == 6 + 5 + 5 + 4  # and each point above closed open loop too
    assert len(small.sets) == 4
    assert [s.set_id for s in small.sets] == [0, 1, 2, 3]
    with pytest.raises(ValueError, match="nothing to train on"):
        training_spec([], closed_deg=10.0)


def test_commissioned_trims_have_no_learning_phase() -> None:
    """A residual present from the first sample is learnt away by the learning phase, and is
    not without it: the commissioned trims start at 0 and learn only confident no-fault
    samples."""
    leak_like = np.array([-0.04, 0.0, 0.03, 0.0])
    learning = BaselineTrims(config=BaselineConfig(warmup_samples=20))
    commissioned = BaselineTrims(config=BaselineConfig(warmup_samples=20, learning_phase=False))
    assert bool(learning.learning) and not bool(commissioned.learning)
    for _ in range(40):
        learning.learn(leak_like, confident_healthy=False)
        commissioned.learn(leak_like, confident_healthy=False)
    assert np.allclose(learning.trims, [-0.04, 0.0, 0.03, 0.0])
    assert np.array_equal(commissioned.trims, np.zeros(4))
    commissioned.learn(leak_like, confident_healthy=True)
    assert commissioned.trims[0] == pytest.approx(-0.04 / 7200.0)


def test_trim_start_setting(tmp_path) -> None:
    assert baseline_config(load_settings(state_dir=tmp_path)).learning_phase
    settings = load_settings(state_dir=tmp_path, trim_start="commissioned")
    assert not baseline_config(settings).learning_phase
    with pytest.raises(SettingsError, match="trim_start"):
        load_settings(state_dir=tmp_path, trim_start="never")


def test_a_settings_file_names_files_relative_to_itself(tmp_path, monkeypatch) -> None:
    folder = tmp_path / "commissioned"
    folder.mkdir()
    (folder / "model.npz").write_bytes(b"x")
    (folder / "fdi.toml").write_text('[fdi-service]\nmodel = "model.npz"\n', encoding="utf-8")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    settings = load_settings(folder / "fdi.toml", state_dir=tmp_path)
    assert settings.model == folder / "model.npz"
    # on the command line a relative path stays relative to the working directory
    with pytest.raises(SettingsError, match="model file model.npz does not exist"):
        load_settings(folder / "fdi.toml", state_dir=tmp_path, model="model.npz")
