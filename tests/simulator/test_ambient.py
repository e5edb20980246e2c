"""Ambient pressure and temperature as time profiles (issue 19): the physics, the batch against
the single engine, the ambient sensors, the profiles and their bounds."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from simulator import model
from simulator.batch import EngineRun
from simulator.faults import parse_fault
from simulator.frame_traces import simulate_frames
from simulator.modes import (
    Ambient,
    Constant,
    Ramp,
    RoundTrip,
    Scenario,
    parse_ambient_pressure,
    parse_ambient_temperature,
    parse_mode,
    parse_profile,
)
from simulator.params import DEFAULT_PARAMETERS
from simulator.simulation import EngineSimulation, Measurement
from tests.simulator.test_batch import _single, _varied_runs, worst_disagreement

P = DEFAULT_PARAMETERS

AMBIENTS = (
    Ambient(pressure="ramp:1.013:0.75:0:8"),
    Ambient(pressure="roundtrip:1.0:0.8:1:3:2", temperature="sine:260:300:5"),
    Ambient(temperature="ramp:298:240:2:4"),
    Ambient(pressure=0.8, temperature=268),
    Ambient(pressure="step:1.0:0.7@3", temperature="random:250:320:1.5"),
    Ambient(),
    Ambient(pressure="saw:0.7:1.05:4", temperature="roundtrip:320:235:0.5:3"),
)


def _ambient_runs() -> list[EngineRun]:
    """test_batch's varied runs (every kind of input and fault), each with its own ambient."""
    runs = [
        dataclasses.replace(run, ambient=ambient)
        for run, ambient in zip(_varied_runs(), AMBIENTS, strict=False)
    ]
    return [
        *runs,
        EngineRun(
            mode=parse_mode("pid:3.0"),
            ambient=AMBIENTS[-1],
            faults=(parse_fault("leak:0.1@4"),),
            noise_fraction=0.02,
            seed=9,
        ),
    ]


# --- the batch against the single engine ------------------------------------------------------


def test_batch_agrees_with_the_single_engine_under_ambient_profiles():
    worst = worst_disagreement(_ambient_runs())
    assert max(worst.values()) < 1e-9, worst


def test_a_constant_ambient_at_the_engines_values_is_bit_for_bit_no_ambient():
    base = [r for r in _varied_runs() if r.noise_fraction > 0]
    same = [
        dataclasses.replace(
            r,
            ambient=Ambient(
                pressure=r.params.ambient_pressure_bar,
                temperature=r.params.ambient_temperature_k,
            ),
        )
        for r in base
    ]
    a = simulate_frames(base, 3.0, true_values=True)
    b = simulate_frames(same, 3.0, true_values=True)
    for column in a.values:
        assert np.array_equal(a.values[column], b.values[column]), column
    assert np.array_equal(a.true_values, b.true_values)
    one, other = _single(base[0]), _single(same[0])
    times = np.arange(1, 301) * 0.01
    assert np.array_equal(one.sample(times), other.sample(times))


def test_engine_trace_is_the_same_alone_in_a_batch_and_in_processes_with_ambient():
    runs = _ambient_runs()
    together = simulate_frames(runs, 2.0, chunk=3, true_values=True)
    in_processes = simulate_frames(runs, 2.0, chunk=2, workers=2, true_values=True)
    for column in together.values:
        assert np.array_equal(in_processes.values[column], together.values[column]), column
    assert np.array_equal(in_processes.true_ambient, together.true_ambient)
    for k in (1, 4, len(runs) - 1):
        alone = simulate_frames([runs[k]], 2.0, true_values=True)
        for column in together.values:
            assert np.array_equal(alone.values[column][0], together.values[column][k]), column
        assert alone.true_ambient is not None and together.true_ambient is not None
        assert np.array_equal(alone.true_ambient[0], together.true_ambient[k])


# --- physics -------------------------------------------------------------------------------


@pytest.mark.parametrize(("pa", "ta"), [(0.80, 298.0), (0.91, 268.0), (1.013, 318.0)])
def test_the_steady_state_at_another_ambient_is_the_engine_with_those_parameters(pa, ta):
    """Passing the ambient is the same physics as an engine whose parameters hold it."""
    there = P.model_copy(update={"ambient_pressure_bar": pa, "ambient_temperature_k": ta})
    given = model.steady_state(P, 30.0, ambient_pressure_bar=pa, ambient_temperature_k=ta)
    own = model.steady_state(there, 30.0)
    assert given.state == own.state
    assert given.flows == own.flows
    # eq. 1-2 at equilibrium: T_i is the mixing temperature of air at T_a and EGR at T_EGR
    assert given.state.manifold_temperature_k == pytest.approx((ta + 500.0 / 5.0) / 1.2)


def test_thinner_air_lowers_manifold_pressure_and_speed_at_a_fixed_throttle():
    sea = model.steady_state(P, 30.0)
    high = model.steady_state(P, 30.0, ambient_pressure_bar=0.80)
    assert high.state.manifold_pressure_bar < sea.state.manifold_pressure_bar - 0.05
    assert high.state.engine_speed_krpm < sea.state.engine_speed_krpm - 0.2
    # pumping loss of eq. 3 follows p_a - p_i
    assert model.pumping_power_kw(P, 0.5, 3.0, ambient_pressure_bar=0.8) == pytest.approx(
        P.displacement_l * 0.3 * 3.0 / 1.2
    )
    # throttle flow of eq. 1: p_a / sqrt(T_a) at a choked ratio
    choked = model.throttle_flow_kg_s(P, 30.0, 0.3)
    cold = model.throttle_flow_kg_s(P, 30.0, 0.3, ambient_temperature_k=268.0)
    assert cold / choked == pytest.approx(math.sqrt(298.0 / 268.0))


def test_a_climb_ends_at_the_steady_state_of_the_summit():
    """1.013 -> 0.80 bar and 298 -> 283 K in 60 s at a constant throttle: after the climb the
    engine settles where the steady state at the summit's ambient is."""
    ambient = Ambient(pressure="ramp:1.013:0.80:5:60", temperature="ramp:298:283:5:60")
    sim = EngineSimulation(mode=parse_mode("30"), ambient=ambient)
    sim.advance_to(90.0)
    summit = model.steady_state(P, 30.0, ambient_pressure_bar=0.80, ambient_temperature_k=283.0)
    s = sim.state
    assert s.manifold_pressure_bar == pytest.approx(summit.state.manifold_pressure_bar, rel=1e-6)
    assert s.manifold_temperature_k == pytest.approx(summit.state.manifold_temperature_k, rel=1e-6)
    assert s.engine_speed_krpm == pytest.approx(summit.state.engine_speed_krpm, rel=1e-6)
    assert sim.ambient_at(90.0) == (0.80, 283.0)


def test_a_run_starts_at_the_steady_state_of_its_starting_ambient():
    sim = EngineSimulation(mode=parse_mode("pid:3.0"), ambient=Ambient(pressure=0.75))
    start = model.steady_throttle_for_speed(
        P, 3.0, throttle_range_deg=(5.0, 70.0), ambient_pressure_bar=0.75
    )
    assert sim.state == start.state
    sim.advance_to(5.0)
    assert sim.state.engine_speed_krpm == pytest.approx(3.0, abs=1e-6)
    # the load does not change with ambient: high speeds run out of throttle up there
    with pytest.raises(ValueError, match=r"3.5 krpm is not reachable .* ambient 0.6 bar, 298 K"):
        EngineSimulation(mode=parse_mode("pid:3.5"), ambient=Ambient(pressure=0.6))


# --- the ambient sensors -------------------------------------------------------------------


def test_ambient_sensors_read_the_profiles_with_their_own_noise():
    ambient = Ambient(pressure="ramp:1.0:0.8:0:10", temperature=268)
    quiet = EngineSimulation(ambient=ambient)
    noisy = EngineSimulation(ambient=ambient, noise_fraction=0.02, seed=1)
    plain = EngineSimulation(noise_fraction=0.02, seed=1)
    errors = []
    for t in np.arange(1, 1001) * 0.01:
        for sim in (quiet, noisy, plain):
            sim.advance_to(t)
        exact = quiet.measure()
        assert exact.barometric_pressure_bar == pytest.approx(1.0 - 0.02 * t, abs=1e-12)
        assert exact.ambient_temperature_k == 268.0
        m = noisy.measure()
        errors.append([m.barometric_pressure_bar - exact.barometric_pressure_bar,
                       m.ambient_temperature_k - 268.0])  # fmt: skip
        # the air-path sensors draw the noise they drew before the ambient sensors existed
        drawn = m.as_array() - noisy.true_measurement().as_array()
        before = plain.measure().as_array() - plain.true_measurement().as_array()
        assert drawn == pytest.approx(before, abs=1e-9)
    std = np.std(errors, axis=0)
    # the ambient sensors' own noise (a production baro sensor, a thermal mass), not 2 % of
    # the ambient as the air-path sensors'
    assert std[0] == pytest.approx(0.0005, rel=0.1)
    assert std[1] == pytest.approx(0.1, rel=0.1)
    assert abs(np.corrcoef(np.array(errors).T)[0, 1]) < 0.1


def test_batch_ambient_sensor_noise_is_their_own_and_scales_with_the_noise_fraction():
    ambient = Ambient(pressure=0.80, temperature=253.15)
    fractions = (0.0, 0.02, 0.04)
    runs = [EngineRun(noise_fraction=f, seed=3, ambient=ambient) for f in fractions]
    traces = simulate_frames(runs, 20.0)
    baro = traces.values["barometric_pressure_bar"]
    temperature = traces.values["ambient_temperature_k"]
    assert np.all(baro[0] == 0.80) and np.all(temperature[0] == 253.15)
    # 0.05 kPa and 0.1 K at the paper's 2 %, twice that at 4 %; independent of the ambient
    assert np.std(baro[1]) == pytest.approx(0.0005, rel=0.15)
    assert np.std(temperature[1]) == pytest.approx(0.1, rel=0.15)
    assert np.std(baro[2]) == pytest.approx(2 * np.std(baro[1]), rel=0.15)
    assert np.std(temperature[2]) == pytest.approx(2 * np.std(temperature[1]), rel=0.15)
    # the air-path sensors keep the paper's 2 % of their reference values
    pressure = traces.values["manifold_pressure_bar"][1]
    assert np.std(pressure) > 10 * np.std(baro[1])


def test_true_measurement_carries_the_ambient():
    sim = EngineSimulation(ambient=Ambient(pressure=0.9, temperature=250))
    truth = sim.true_measurement()
    assert (truth.barometric_pressure_bar, truth.ambient_temperature_k) == (0.9, 250.0)
    assert truth.as_array().shape == (4,)  # the classifier's four columns, as before
    assert Measurement.AMBIENT_COLUMNS == ("barometric_pressure_bar", "ambient_temperature_k")


# --- profiles and bounds -------------------------------------------------------------------


def test_ramp_and_round_trip_profiles():
    ramp = parse_profile("ramp:1.013:0.75:0:1200")
    assert ramp == Ramp(start=1.013, end=0.75, at_s=0.0, duration_s=1200.0)
    assert ramp(0.0) == 1.013 and ramp(1200.0) == 0.75 and ramp(5000.0) == 0.75
    assert ramp(600.0) == pytest.approx(0.8815)
    trip = parse_profile("roundtrip:1.013:0.75:60:1200:300")
    assert trip == RoundTrip(start=1.013, end=0.75, at_s=60.0, ramp_s=1200.0, hold_s=300.0)
    assert trip(0.0) == 1.013 and trip(60.0) == 1.013
    assert trip(660.0) == pytest.approx(0.8815)
    assert trip(1260.0) == pytest.approx(0.75) and trip(1560.0) == pytest.approx(0.75)
    assert trip(2160.0) == pytest.approx(0.8815)
    assert trip(2760.0) == pytest.approx(1.013) and trip(9000.0) == pytest.approx(1.013)
    assert parse_profile("roundtrip:1:0.8:0:10") == RoundTrip(start=1, end=0.8, ramp_s=10)
    assert trip.bounds == (0.75, 1.013) and parse_profile("step:3:1@2").bounds == (1.0, 3.0)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("ramp:1:0.8:0", "ramp takes 4 numbers"),
        ("ramp:1:0.8:0:0", "duration_s: Input should be greater than 0"),
        ("roundtrip:1:0.8", "roundtrip takes 4 numbers"),
    ],
)
def test_bad_ramp_texts_say_what_is_wrong(text, message):
    with pytest.raises(ValueError, match=message):
        parse_profile(text)


def test_ambient_bounds():
    assert parse_ambient_pressure("0.5") == Constant(value=0.5)
    assert parse_ambient_temperature("ramp:230:330:0:10").bounds == (230.0, 330.0)
    with pytest.raises(ValueError, match=r"ambient pressure 101.3 bar is outside 0.5-1.1 bar"):
        parse_ambient_pressure("101.3")
    with pytest.raises(ValueError, match=r"ambient pressure 0.4-1.013 bar is outside"):
        parse_ambient_pressure("ramp:1.013:0.4:0:60")
    with pytest.raises(ValueError, match=r"ambient temperature 25 K is outside 230-330 K"):
        parse_ambient_temperature("25")
    with pytest.raises(ValueError, match=r"ambient temperature 220-300 K"):
        Ambient(temperature="sine:220:300:60")
    with pytest.raises(ValueError, match="bad profile"):
        Ambient(pressure="ramp:x")


def test_scenario_ambient_from_json_texts_or_objects():
    scenario = Scenario.model_validate_json(
        '{"ambient_pressure": "roundtrip:1.013:0.75:60:1200:300",'
        ' "ambient_temperature": {"kind": "ramp", "start": 288, "end": 276,'
        ' "at_s": 60, "duration_s": 1200}}'
    )
    ambient = scenario.ambient()
    assert ambient.pressure == parse_profile("roundtrip:1.013:0.75:60:1200:300")
    assert ambient.temperature == Ramp(start=288, end=276, at_s=60, duration_s=1200)
    assert Scenario().ambient() == Ambient() and not Ambient().given
    assert Ambient().pressure_profile(P) == Constant(value=1.013)
    with pytest.raises(ValueError, match="ambient_pressure"):
        Scenario.model_validate_json('{"ambient_pressure": 1.3}')
