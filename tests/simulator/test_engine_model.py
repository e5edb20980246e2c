"""The engine model (eq. 1-4), its faults, operating modes and the time simulation."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pydantic import ValidationError
from scipy.integrate import solve_ivp

from dbc.states import STATES, Fault, FaultFamily, state_by_slug
from simulator import model
from simulator.modes import (
    Constant,
    OperatingMode,
    Sawtooth,
    Sine,
    SpeedController,
    Step,
    load_scenario,
    parse_load,
    parse_mode,
    parse_profile,
)
from simulator.params import DEFAULT_PARAMETERS, EngineParameters, aged
from simulator.simulation import (
    EngineSimulation,
    FaultMagnitudes,
    Measurement,
    reference_measurement,
)

P = DEFAULT_PARAMETERS

FAULT_CASES = [
    {},
    {"leak_fraction": 0.15},
    {"egr_closed_fraction": 0.5},
    {"egr_closed_fraction": 1.0},
    {"leak_fraction": 0.1, "egr_closed_fraction": 0.25},
]


def _open_loop(throttle_deg: float) -> OperatingMode:
    return OperatingMode(throttle=Constant(value=throttle_deg))


# --- steady state ---------------------------------------------------------------------------


@pytest.mark.parametrize("throttle", [20.0, 30.0, 40.0])
@pytest.mark.parametrize("faults", FAULT_CASES)
def test_derivatives_vanish_and_mass_balances_at_steady_state(throttle, faults):
    ss = model.steady_state(P, throttle, **faults)
    d = model.derivatives(P, ss.state, throttle, **faults)
    assert d.manifold_pressure_bar_s == pytest.approx(0.0, abs=1e-9)
    assert d.manifold_temperature_k_s == pytest.approx(0.0, abs=1e-7)
    assert d.engine_speed_krpm_s == pytest.approx(0.0, abs=1e-9)
    f = ss.flows
    # throttle + EGR in = port flow out + leak
    assert f.throttle_kg_s + f.egr_kg_s == pytest.approx(f.port_kg_s + f.leak_kg_s, rel=1e-9)
    leak = faults.get("leak_fraction", 0.0)
    assert f.leak_kg_s == pytest.approx(leak * (f.throttle_kg_s + f.egr_kg_s))


def test_healthy_egr_is_one_sixth_of_the_inflow_and_stuck_valve_scales_it():
    ss = model.steady_state(P, 30.0)
    assert ss.flows.egr_kg_s / ss.flows.inflow_kg_s == pytest.approx(1.0 / 6.0)
    stuck = model.steady_state(P, 30.0, egr_closed_fraction=0.75)
    m_at = stuck.flows.throttle_kg_s
    assert stuck.flows.egr_kg_s == pytest.approx(0.25 * m_at / 5.0)
    closed = model.steady_state(P, 30.0, egr_closed_fraction=1.0)
    assert closed.flows.egr_kg_s == 0.0


def test_steady_temperature_is_the_mixing_temperature_whatever_the_throttle():
    mixing = (P.ambient_temperature_k + P.egr_temperature_k / 5.0) / 1.2
    temps = [model.steady_state(P, a).state.manifold_temperature_k for a in (20, 25, 30, 35, 40)]
    assert temps == pytest.approx([mixing] * 5, rel=1e-12)
    no_egr = model.steady_state(P, 30.0, egr_closed_fraction=1.0)
    assert no_egr.state.manifold_temperature_k == pytest.approx(P.ambient_temperature_k)


def test_throttle_20_to_40_spans_the_speed_references():
    speeds = [model.steady_state(P, a).state.engine_speed_krpm for a in (20, 30, 40)]
    assert speeds == sorted(speeds)
    assert speeds[0] < 2.5 and speeds[2] > 3.5
    for ref in (2.5, 3.0, 3.5):
        ss = model.steady_throttle_for_speed(P, ref)
        assert 20.0 < ss.throttle_deg < 40.0
        assert ss.state.engine_speed_krpm == pytest.approx(ref, abs=1e-6)


def test_unreachable_speed_is_a_clear_error():
    with pytest.raises(ValueError, match="not reachable"):
        model.steady_throttle_for_speed(P, 9.0)


def test_reference_measurement_is_the_30_deg_steady_state():
    ref = reference_measurement()
    ss = model.steady_state(P, 30.0)
    assert ref.throttle_deg == 30.0
    assert ref.as_array()[1:] == pytest.approx(
        [ss.state.manifold_pressure_bar, ss.state.manifold_temperature_k,
         ss.state.engine_speed_krpm]
    )  # fmt: skip


# --- faults move the measurements the way the physics says -----------------------------------


@pytest.mark.parametrize("throttle", [22.0, 30.0, 38.0])
def test_leak_lowers_manifold_pressure_at_a_given_throttle(throttle):
    pressures = [
        model.steady_state(P, throttle, leak_fraction=f).state.manifold_pressure_bar
        for f in (0.0, 0.05, 0.10, 0.15, 0.20)
    ]
    assert all(b < a for a, b in zip(pressures, pressures[1:], strict=False))


def test_leak_in_a_running_engine_lowers_pressure_and_speed():
    healthy = EngineSimulation(mode=_open_loop(30.0))
    leaking = EngineSimulation(mode=_open_loop(30.0), faults=[Fault(FaultFamily.LEAK, 0.1, 1.0)])
    for sim in (healthy, leaking):
        sim.advance_to(0.9)
    assert leaking.measure() == healthy.measure()
    for sim in (healthy, leaking):
        sim.advance_to(8.0)
    h, f = healthy.measure(), leaking.measure()
    assert f.manifold_pressure_bar < h.manifold_pressure_bar
    assert f.engine_speed_krpm < h.engine_speed_krpm
    assert f.manifold_temperature_k == pytest.approx(h.manifold_temperature_k, abs=0.5)


def test_stuck_egr_changes_pressure_and_temperature():
    healthy = model.steady_state(P, 30.0).state
    for closed in (0.25, 0.5, 0.75, 1.0):
        stuck = model.steady_state(P, 30.0, egr_closed_fraction=closed).state
        assert stuck.manifold_pressure_bar < healthy.manifold_pressure_bar - 0.01
        assert stuck.manifold_temperature_k < healthy.manifold_temperature_k - 5.0


@pytest.mark.parametrize(
    ("family", "column"),
    [(FaultFamily.TEMP_SENSOR, 2), (FaultFamily.PRESSURE_SENSOR, 1)],
)
@pytest.mark.parametrize("factor", [1.2, 1.1, 0.9, 0.8])
def test_sensor_fault_scales_its_measurement_only_and_not_the_engine(family, column, factor):
    mode = OperatingMode(throttle=Step(initial=22.0, final=38.0, at_s=0.5))
    healthy = EngineSimulation(mode=mode)
    faulty = EngineSimulation(mode=mode, faults=[Fault(family, factor, 1.0)])
    for t in (0.5, 2.0, 4.0):
        healthy.advance_to(t)
        faulty.advance_to(t)
        assert faulty.true_measurement() == healthy.true_measurement()
        expected = healthy.measure().as_array()
        if t >= 1.0:
            expected[column] *= factor
        assert faulty.measure().as_array() == pytest.approx(expected, rel=1e-12)


def test_presets_match_table1():
    paper = [
        "No fault",
        "Leakage 5%", "Leakage 10%", "Leakage 15%", "Leakage 20%",
        "EGR stuck 25% closed", "EGR stuck 50% closed", "EGR stuck 75% closed",
        "EGR stuck 100% closed",
        "Temp. sensor 20% over reading", "Temp. sensor 10% over reading",
        "Temp. sensor 10% under reading", "Temp. sensor 20% under reading",
    ]  # fmt: skip
    assert [s.name for s in STATES[:13]] == paper
    expected = (
        [FaultMagnitudes()]
        + [FaultMagnitudes(leak_fraction=f) for f in (0.05, 0.10, 0.15, 0.20)]
        + [FaultMagnitudes(egr_closed_fraction=f) for f in (0.25, 0.50, 0.75, 1.00)]
        + [FaultMagnitudes(temperature_factor=f) for f in (1.2, 1.1, 0.9, 0.8)]
        + [FaultMagnitudes(pressure_factor=f) for f in (1.2, 1.1, 0.9, 0.8)]
    )
    for state, magnitudes in zip(STATES, expected, strict=True):
        faults = [] if state.index == 0 else [state.fault()]
        assert EngineSimulation(faults=faults).magnitudes() == magnitudes, state.slug


def test_latest_fault_of_a_family_wins_and_faults_can_be_added_while_running():
    sim = EngineSimulation(faults=[Fault(FaultFamily.LEAK, 0.05, 0.0)])
    sim.advance_to(1.0)
    sim.add_fault(Fault(FaultFamily.LEAK, 0.20, 2.0))
    sim.add_fault(Fault(FaultFamily.PRESSURE_SENSOR, 0.9, 0.5))  # onset already past
    assert sim.magnitudes().leak_fraction == 0.05
    assert sim.magnitudes().pressure_factor == 0.9
    assert len(sim.active_faults()) == 2
    sim.advance_to(2.0)
    assert sim.t_s == pytest.approx(2.0)
    assert sim.magnitudes().leak_fraction == 0.20
    assert len(sim.active_faults()) == 3


# --- dynamics ---------------------------------------------------------------------------------


def _settling_time(times, values, final, start, band=0.02):
    outside = np.nonzero(np.abs(values - final) > band * abs(final - start))[0]
    return times[outside[-1] + 1] if outside.size else times[0]


def test_throttle_step_22_to_38_settles_in_about_six_seconds():
    sim = EngineSimulation(mode=OperatingMode(throttle=Step(initial=22.0, final=38.0)))
    times = np.arange(0.05, 15.0, 0.05)
    x = sim.sample(times)
    start = model.steady_state(P, 22.0).state
    final = model.steady_state(P, 38.0).state
    n_settle = _settling_time(times, x[:, 3], final.engine_speed_krpm, start.engine_speed_krpm)
    p_settle = _settling_time(
        times, x[:, 1], final.manifold_pressure_bar, start.manifold_pressure_bar
    )
    assert 5.0 <= n_settle <= 7.0
    assert 4.5 <= p_settle <= 7.0
    assert x[-1, 1:] == pytest.approx(
        [final.manifold_pressure_bar, final.manifold_temperature_k, final.engine_speed_krpm],
        rel=1e-4,
    )


def test_rk4_agrees_with_scipy_solve_ivp():
    params = P.model_copy(update={"torque_delay_revolutions": 0.0})
    start = model.steady_state(params, 25.0).state

    def rhs(_t, y):
        d = model.derivatives(params, model.AirPathState(*y), 35.0)
        return [d.manifold_pressure_bar_s, d.manifold_temperature_k_s, d.engine_speed_krpm_s]

    y0 = [start.manifold_pressure_bar, start.manifold_temperature_k, start.engine_speed_krpm]
    ref = solve_ivp(rhs, (0.0, 3.0), y0, method="LSODA", rtol=1e-9, atol=1e-9, t_eval=[0.5, 3.0])
    sim = EngineSimulation(params, mode=OperatingMode(throttle=Step(initial=25.0, final=35.0)))
    for k, t in enumerate((0.5, 3.0)):
        sim.advance_to(t)
        got = sim.true_measurement().as_array()[1:]
        assert got == pytest.approx(ref.y[:, k], rel=1e-6)


@pytest.mark.parametrize(("start", "target"), [(3.0, 2.5), (3.0, 3.5), (2.5, 3.0)])
def test_pid_reaches_its_speed_references(start, target):
    mode = OperatingMode(speed_reference=Step(initial=start, final=target, at_s=1.0))
    sim = EngineSimulation(mode=mode)
    assert sim.true_measurement().engine_speed_krpm == pytest.approx(start, abs=1e-6)
    sim.advance_to(15.0)
    m = sim.true_measurement()
    assert m.engine_speed_krpm == pytest.approx(target, abs=0.01)
    assert 20.0 < m.throttle_deg < 40.0


def test_pid_follows_a_sinusoidal_reference_and_load():
    mode = parse_mode("pid:sine:2.5:3.5:30", load="saw:0.8:1.2:30")
    sim = EngineSimulation(mode=mode)
    times = np.arange(5.0, 60.0, 0.5)
    x = sim.sample(times)
    ref = np.array([mode.speed_reference(t) for t in times])
    assert np.max(np.abs(x[:, 3] - ref)) < 0.15
    assert x[:, 0].min() > 15.0 and x[:, 0].max() < 45.0


def test_speed_controller_anti_windup_keeps_the_integral_at_the_limit():
    controller = SpeedController(OperatingMode(speed_reference=Constant(value=3)).pid, 30.0)
    for _ in range(1000):
        throttle = controller.update(5.0, 0.01)
    assert throttle == 70.0
    # one step of negative error leaves saturation at once instead of unwinding a huge integral
    assert controller.update(-0.5, 0.01) < 70.0


def test_torque_delay_lags_the_speed_response():
    mode = OperatingMode(throttle=Step(initial=22.0, final=38.0))
    lagged = EngineSimulation(P.model_copy(update={"torque_delay_revolutions": 10.0}), mode=mode)
    prompt = EngineSimulation(P.model_copy(update={"torque_delay_revolutions": 0.0}), mode=mode)
    for sim in (lagged, prompt):
        sim.advance_to(0.2)
    assert lagged.state.engine_speed_krpm < prompt.state.engine_speed_krpm


# --- measurements and noise -------------------------------------------------------------------


def test_measurement_column_order():
    m = Measurement(30.0, 0.6, 330.0, 3.3)
    assert m.as_array().tolist() == [30.0, 0.6, 330.0, 3.3]
    assert Measurement.COLUMNS[1] == "manifold_pressure_bar"


def test_noise_is_seeded_zero_mean_and_about_two_percent():
    a = EngineSimulation(noise_fraction=0.02, seed=7)
    b = EngineSimulation(noise_fraction=0.02, seed=7)
    c = EngineSimulation(noise_fraction=0.02, seed=8)
    times = np.arange(0.1, 2.0, 0.1)
    sa, sb, sc = a.sample(times), b.sample(times), c.sample(times)
    np.testing.assert_array_equal(sa, sb)
    assert not np.array_equal(sa[:, 1:], sc[:, 1:])
    # at a steady state, repeated readings show the noise's statistics
    xa, xb, xc = (np.array([s.measure().as_array() for _ in range(4000)]) for s in (a, b, c))
    np.testing.assert_array_equal(xa, xb)
    assert not np.array_equal(xa, xc)
    truth = a.true_measurement().as_array()
    assert np.all(xa[:, 0] == truth[0])  # the throttle is the known input
    rel_std = (xa[:, 1:] - truth[1:]).std(axis=0) / truth[1:]
    assert rel_std == pytest.approx([0.02] * 3, rel=0.1)
    assert np.abs((xa[:, 1:] - truth[1:]).mean(axis=0) / truth[1:]).max() < 0.003


# --- parameters, modes, scenarios -------------------------------------------------------------


def test_parameters_are_validated_frozen_and_age():
    with pytest.raises(ValidationError):
        EngineParameters(displacement_l=-1.0)
    with pytest.raises(ValidationError):
        EngineParameters(inertia_kg_m2=float("nan"))
    with pytest.raises(ValidationError):
        P.displacement_l = 2.0
    assert aged().displacement_l == pytest.approx(1.01 * P.displacement_l)
    assert P.aged().manifold_volume_m3 == P.manifold_volume_m3
    assert P.inertia_kw_s_krpm2 == pytest.approx(10.966 * P.inertia_kg_m2, rel=1e-4)


def test_aged_engine_needs_a_little_more_throttle_for_the_same_speed():
    nominal = model.steady_throttle_for_speed(P, 3.0)
    older = model.steady_throttle_for_speed(aged(), 3.0)
    assert older.throttle_deg != pytest.approx(nominal.throttle_deg, abs=1e-6)
    assert older.throttle_deg == pytest.approx(nominal.throttle_deg, abs=1.0)


@pytest.mark.parametrize(
    ("text", "t", "value"),
    [
        ("30", 5.0, 30.0),
        ("constant:30", 5.0, 30.0),
        ("step:22:38@5", 4.9, 22.0),
        ("step:22:38@5s", 5.0, 38.0),
        ("sine:25:35:20", 5.0, 35.0),
        ("saw:25:35:20", 10.0, 30.0),
        ("sawtooth:25:35:20", 20.0, 25.0),
    ],
)
def test_profile_texts(text, t, value):
    assert parse_profile(text)(t) == pytest.approx(value)


def test_random_steps_hold_and_repeat():
    profile = parse_profile("random:20:40:6:3")
    assert profile(0.5) == profile(5.9)
    assert profile(6.1) != profile(5.9)
    assert profile(13.0) == parse_profile("random:20:40:6:3")(13.0)
    values = [profile(6.0 * k) for k in range(50)]
    assert min(values) >= 20.0 and max(values) <= 40.0


@pytest.mark.parametrize("text", ["sine:1:2", "wobble:1", "step:1@x", "pid:", "saw:1:2:-3"])
def test_bad_mode_text_is_a_clear_error(text):
    with pytest.raises(ValueError, match="bad profile"):
        parse_mode(text)


def test_mode_texts():
    closed = parse_mode("pid:3.0")
    assert closed.closed_loop and closed.speed_reference == Constant(value=3.0)
    assert parse_mode("pid:saw:2.5:3.5:30").speed_reference == Sawtooth(
        low=2.5, high=3.5, period_s=30
    )
    assert parse_mode("step:22:38@5").throttle == Step(initial=22, final=38, at_s=5)
    assert parse_load("sine:0.8:1.2:30") == Sine(low=0.8, high=1.2, period_s=30)
    with pytest.raises(ValidationError):
        OperatingMode()


def test_scenario_file(tmp_path):
    path = tmp_path / "scenario.json"
    path.write_text(
        json.dumps(
            {
                "mode": {
                    "speed_reference": {"kind": "sine", "low": 2.5, "high": 3.5, "period_s": 30},
                    "load": {"kind": "constant", "value": 1.1},
                },
                "faults": ["leak:0.10@20s", "pressure-over-20@60"],
                "noise_fraction": 0.02,
                "aged": True,
            }
        )
    )
    scenario = load_scenario(path)
    assert scenario.mode.closed_loop and scenario.mode.load(0.0) == 1.1
    assert scenario.fault_list() == [
        Fault(FaultFamily.LEAK, 0.10, 20.0),
        state_by_slug("pressure-over-20").fault(60.0),
    ]
    bad = tmp_path / "bad.json"
    bad.write_text('{"faults": ["valve:1@2"]}')
    with pytest.raises(ValueError, match="bad.json"):
        load_scenario(bad)
    with pytest.raises(ValueError, match="missing.json"):
        load_scenario(tmp_path / "missing.json")
