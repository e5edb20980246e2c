"""Faults outside Table 1 and several faults at once (issue 21): parsing, the rules of a
combination, each new fault's steady-state effect, pairs against the equations, and the batch
against the single engine."""

from __future__ import annotations

import argparse
import math

import numpy as np
import pytest

from dbc.states import (
    STATES,
    Fault,
    FaultFamily,
    UntrainedFamily,
    UntrainedFault,
)
from simulator import model, options
from simulator.batch import ALL_FAMILIES, FAMILY_CODES, BatchSimulation, EngineRun
from simulator.faults import check_faults, parse_any_fault, parse_fault
from simulator.frame_traces import simulate_frames
from simulator.modes import Ambient, Constant, OperatingMode, parse_mode
from simulator.params import DEFAULT_PARAMETERS
from simulator.simulation import EngineSimulation
from tests.simulator.test_batch import worst_disagreement

P = DEFAULT_PARAMETERS
U = UntrainedFamily


def _open_loop(deg: float) -> OperatingMode:
    return OperatingMode(throttle=Constant(value=deg))


# --- representation and syntax -----------------------------------------------------------------


def test_table1_is_unchanged():
    assert [f.value for f in FaultFamily] == [
        "none",
        "leak",
        "egr",
        "temp-sensor",
        "pressure-sensor",
    ]
    assert len(STATES) == 17
    codes = {f.truth_code for f in UntrainedFamily}
    assert len(codes) == len(UntrainedFamily)
    # never a DBC FaultType (4 bits), a state index or a Table 1 family code
    assert min(codes) > 16 and not codes & set(FAMILY_CODES.values())


@pytest.mark.parametrize(
    ("text", "family", "magnitude", "onset", "ramp"),
    [
        ("egr-open:1.5@30s", U.EGR_OPEN, 1.5, 30.0, 0.0),
        ("tps:+2.0", U.TPS_OFFSET, 2.0, 0.0, 0.0),
        ("tps:-1.5@3/2", U.TPS_OFFSET, -1.5, 3.0, 2.0),
        ("tps-gain:1.05@10s", U.TPS_GAIN, 1.05, 10.0, 0.0),
        ("speed-sensor:0.95", U.SPEED_SENSOR, 0.95, 0.0, 0.0),
        ("air-filter:0.05@20s/60s", U.AIR_FILTER, 0.05, 20.0, 60.0),
    ],
)
def test_parse_untrained(text, family, magnitude, onset, ramp):
    fault = parse_any_fault(text)
    assert fault == UntrainedFault(family, magnitude, onset, ramp)
    assert isinstance(options.fault(text), UntrainedFault)


def test_parse_fault_keeps_to_table1():
    assert parse_fault("leak:0.1@2") == Fault(FaultFamily.LEAK, 0.1, 2.0)
    with pytest.raises(ValueError, match="outside Table 1"):
        parse_fault("tps:+2")


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("tps:two", "bad fault size 'two'.*'tps:two'"),
        ("egr-open:0.5", "egr-open fault magnitude 0.5 outside.*'egr-open:0.5'"),
        ("air-filter:0.7@1", "air-filter fault magnitude 0.7 outside.*'air-filter:0.7@1'"),
        ("speed-sensr:0.9", "unknown fault family 'speed-sensr'.*'speed-sensr:0.9'"),
        ("tps:+2@soon", "bad fault onset time 'soon'.*'tps:\\+2@soon'"),
    ],
)
def test_bad_syntax_names_itself(text, says):
    with pytest.raises(ValueError, match=says):
        parse_any_fault(text)
    with pytest.raises(argparse.ArgumentTypeError):
        options.fault(text)


def test_size_percent():
    assert UntrainedFault(U.EGR_OPEN, 1.5).size_percent == pytest.approx(50.0)
    assert UntrainedFault(U.TPS_OFFSET, 2.0).size_percent == pytest.approx(2.0 / 90.0 * 100.0)
    assert UntrainedFault(U.TPS_GAIN, 0.95).size_percent == pytest.approx(-5.0)
    assert UntrainedFault(U.AIR_FILTER, 0.05).size_percent == pytest.approx(5.0)
    ramp = UntrainedFault(U.TPS_OFFSET, 2.0, 10.0, 4.0)
    assert ramp.magnitude_at(12.0) == pytest.approx(1.0)


def test_combination_rules():
    check_faults([parse_any_fault(t) for t in ("leak:0.1@30", "pressure-sensor:1.15@30")])
    check_faults([parse_any_fault(t) for t in ("leak:0.1@30", "leak:0.2@60")])  # replaces
    with pytest.raises(ValueError, match="two leak faults at 30 s"):
        check_faults([parse_any_fault(t) for t in ("leak:0.1@30", "leak:0.2@30")])
    with pytest.raises(ValueError, match="same valve"):
        check_faults([parse_any_fault(t) for t in ("egr:0.5@10", "egr-open:1.5@30")])
    with pytest.raises(ValueError, match="same valve"):
        EngineRun(faults=(parse_fault("egr:0.5"), parse_any_fault("egr-open:1.5")))
    sim = EngineSimulation(faults=[parse_any_fault("tps:+2@1")])
    with pytest.raises(ValueError, match="two tps faults"):
        sim.add_fault(parse_any_fault("tps:+1@1"))
    assert len(sim.faults) == 1


# --- each new fault's steady-state effect -------------------------------------------------------


def _settled(faults: list, deg: float = 30.0, seconds: float = 0.0) -> EngineSimulation:
    sim = EngineSimulation(mode=_open_loop(deg), faults=faults)
    sim.advance_to(seconds)
    return sim


def test_tps_offset_and_gain_move_the_reading_not_the_flow():
    healthy = _settled([], seconds=2.0)
    for text, reading in (
        ("tps:+2.0@1", 32.0),
        ("tps-gain:1.05@1", 31.5),
        ("tps:-1.0@1", 29.0),
    ):
        sim = _settled([parse_any_fault(text)], seconds=2.0)
        assert sim.measure().throttle_deg == pytest.approx(reading, abs=1e-12)
        assert sim.state == healthy.state  # the physics untouched, bit for bit
        assert sim.flows() == healthy.flows()
    # both at once: g theta + o
    both = _settled([parse_any_fault("tps-gain:1.05@1"), parse_any_fault("tps:+2@1")], seconds=2)
    assert both.measure().throttle_deg == pytest.approx(30.0 * 1.05 + 2.0, abs=1e-12)


def test_speed_sensor_gain_reads_k_times_the_true_speed():
    healthy = _settled([], seconds=2.0)
    sim = _settled([parse_any_fault("speed-sensor:0.95@1")], seconds=2.0)
    assert sim.state == healthy.state
    assert sim.measure().engine_speed_krpm == pytest.approx(
        0.95 * healthy.state.engine_speed_krpm, rel=1e-15
    )


def test_egr_stuck_open_recirculates_more():
    healthy = model.steady_state(P, 30.0)
    stuck = model.steady_state(P, 30.0, egr_open_factor=1.5)
    e = model.healthy_egr_ratio(P)
    assert stuck.flows.egr_kg_s / stuck.flows.throttle_kg_s == pytest.approx(1.5 * e)
    # hotter mixing temperature (T_EGR > T_a), more manifold gas, less fresh air and speed
    t_mix = (P.ambient_temperature_k + 1.5 * e * P.egr_temperature_k) / (1.0 + 1.5 * e)
    assert stuck.state.manifold_temperature_k == pytest.approx(t_mix, rel=1e-12)
    assert stuck.state.manifold_temperature_k > healthy.state.manifold_temperature_k
    assert stuck.state.manifold_pressure_bar > healthy.state.manifold_pressure_bar
    assert stuck.flows.fresh_air_fraction == pytest.approx(1.0 / (1.0 + 1.5 * e))
    assert stuck.state.engine_speed_krpm < healthy.state.engine_speed_krpm


@pytest.mark.parametrize("deg", [60.0, 85.0])
def test_air_filter_restriction_lowers_the_manifold_pressure_at_wide_open_throttle(deg):
    healthy = model.steady_state(P, deg)
    clogged = model.steady_state(P, deg, air_filter_drop=0.05)
    ratio = clogged.state.manifold_pressure_bar / healthy.state.manifold_pressure_bar
    # near WOT p_i follows the throttle's upstream pressure: about the 5 % drop
    assert (0.94 if deg > 80 else 0.93) < ratio < 0.97
    assert clogged.state.engine_speed_krpm < healthy.state.engine_speed_krpm
    # the throttle sees p_a (1 - d): its flow is the one of that upstream pressure
    upstream = P.ambient_pressure_bar * 0.95
    assert clogged.flows.throttle_kg_s == pytest.approx(
        model.throttle_flow_kg_s(
            P, deg, clogged.state.manifold_pressure_bar, ambient_pressure_bar=upstream
        ),
        rel=1e-14,
    )
    # the temperature is untouched (an isenthalpic drop)
    assert clogged.state.manifold_temperature_k == healthy.state.manifold_temperature_k


# --- pairs: what the equations give -------------------------------------------------------------


def _direct_balance(state: model.AirPathState, deg: float, m: dict[str, float]) -> tuple:
    """Eq. 1's mass balance and the mixing temperature written out from the sub-models:
    (inflow - outflow) / inflow, and T_i's mixing temperature, for the faults ``m``."""
    e = model.healthy_egr_ratio(P) * (1.0 - m["egr"]) * m["open"]
    upstream = P.ambient_pressure_bar * (1.0 - m["filter"])
    air = model.throttle_flow_kg_s(
        P, deg, state.manifold_pressure_bar, ambient_pressure_bar=upstream
    )
    inflow = air * (1.0 + e)
    outflow = inflow * m["leak"] + model.port_flow_kg_s(
        P, state.manifold_pressure_bar, state.manifold_temperature_k, state.engine_speed_krpm
    )
    t_mix = (P.ambient_temperature_k + e * P.egr_temperature_k) / (1.0 + e)
    return (inflow - outflow) / inflow, t_mix


PAIRS = [
    # (faults, component magnitudes, pressure factor)
    (["leak:0.12@1", "pressure-sensor:1.15@1"], {"leak": 0.12}, 1.15),
    (["leak:0.10@1", "egr:0.5@1"], {"leak": 0.10, "egr": 0.5}, 1.0),
    (["leak:0.10@1", "egr-open:1.6@1"], {"leak": 0.10, "open": 1.6}, 1.0),
    (["air-filter:0.08@1", "leak:0.05@1"], {"filter": 0.08, "leak": 0.05}, 1.0),
    (["egr:0.6@1", "pressure-sensor:1.15@1", "tps:+2@1"], {"egr": 0.6}, 1.15),
    (["egr-open:1.4@1", "air-filter:0.05@1", "speed-sensor:1.1@1"],
     {"open": 1.4, "filter": 0.05}, 1.0),
]  # fmt: skip


@pytest.mark.parametrize(("texts", "component", "pressure_factor"), PAIRS)
def test_combinations_settle_where_the_equations_say(texts, component, pressure_factor):
    m = {"leak": 0.0, "egr": 0.0, "open": 1.0, "filter": 0.0, **component}
    faults = [parse_any_fault(t) for t in texts]
    sim = _settled(faults, seconds=40.0)
    imbalance, t_mix = _direct_balance(sim.state, 30.0, m)
    assert abs(imbalance) < 1e-7
    assert sim.state.manifold_temperature_k == pytest.approx(t_mix, rel=1e-7)
    # the steady-state solver with the same faults: the same equilibrium
    ss = model.steady_state(
        P,
        30.0,
        leak_fraction=m["leak"],
        egr_closed_fraction=m["egr"],
        egr_open_factor=m["open"],
        air_filter_drop=m["filter"],
    )
    assert sim.state.manifold_pressure_bar == pytest.approx(
        ss.state.manifold_pressure_bar, rel=1e-7
    )
    assert sim.state.engine_speed_krpm == pytest.approx(ss.state.engine_speed_krpm, rel=1e-7)
    # sensors read the faulty physics: k times the (leaky, EGR-changed) true pressure
    measured = sim.measure()
    assert measured.manifold_pressure_bar == pytest.approx(
        pressure_factor * sim.state.manifold_pressure_bar, rel=1e-15
    )
    speed = 1.1 if "speed-sensor:1.1@1" in texts else 1.0
    assert measured.engine_speed_krpm == pytest.approx(speed * sim.state.engine_speed_krpm)
    throttle = 32.0 if "tps:+2@1" in texts else 30.0
    assert measured.throttle_deg == pytest.approx(throttle, abs=1e-12)


def test_a_leak_and_a_pressure_sensor_gain_read_k_times_the_leaky_pressure():
    leaky = model.steady_state(P, 30.0, leak_fraction=0.12)
    sim = EngineSimulation(
        mode=_open_loop(30.0),
        faults=[parse_fault("leak:0.12"), parse_fault("pressure-sensor:1.15")],
    )
    assert sim.measure().manifold_pressure_bar == 1.15 * leaky.state.manifold_pressure_bar


# --- the batch agrees with the single engine ---------------------------------------------------

_NEW = [
    "egr-open:1.5@1",
    "egr-open:2.0@0.5/2",
    "tps:+2.0@1",
    "tps:-3.0@0.5/2",
    "tps-gain:1.05@1",
    "speed-sensor:0.95@1/1",
    "air-filter:0.05@1",
    "air-filter:0.2@0.5/3",
]
_COMBINED = [
    ("leak:0.12@1", "pressure-sensor:1.15@1"),
    ("leak:0.10@1", "egr:0.5@1"),
    ("leak:0.10@1", "egr-open:1.5@2"),
    ("temp-sensor:1.12@1", "pressure-sensor:0.88@1"),
    ("air-filter:0.05@1", "leak:0.1@1.5", "tps-gain:0.9@2"),
    ("tps:+2@1", "tps-gain:1.05@1.5", "speed-sensor:1.1@2"),
    ("egr-open:1.5@1", "air-filter:0.1@0/2", "temp-sensor:0.9@1"),
    ("leak:0.05@0", "leak:0.15@2", "air-filter:0.05@1"),
    # present at the starting steady state (open loop, then under the PID)
    ("egr-open:1.5@0", "tps-gain:0.95@0", "pressure-sensor:1.1@2"),
    ("air-filter:0.05@0", "speed-sensor:1.05@0"),
]


def _runs() -> list[EngineRun]:
    modes = ["step:25:35@2", "pid:sine:2.5:3.5:4", "random:20:40:1.5", "pid:3.0"]
    runs = []  # engine k: modes[k % 4]
    for k, faults in enumerate([(t,) for t in _NEW] + _COMBINED):
        runs.append(
            EngineRun(
                mode=parse_mode(modes[k % 4]),
                faults=tuple(parse_any_fault(t) for t in faults),
                noise_fraction=0.02 if k % 2 else 0.0,
                seed=k,
                ambient=Ambient(pressure="ramp:1.013:0.8:0:4") if k % 3 == 0 else Ambient(),
            )
        )
    return runs


def test_batch_agrees_with_the_single_engine_with_every_new_fault_and_pairs():
    worst = worst_disagreement(_runs(), seconds=4.0)
    assert max(worst.values()) < 1e-9, worst


def test_frame_traces_record_untrained_faults_truthfully():
    runs = [
        EngineRun(faults=(parse_any_fault("tps:+2@1"),)),
        EngineRun(faults=(parse_fault("leak:0.1@1"), parse_any_fault("air-filter:0.05@2"))),
        EngineRun(faults=(parse_fault("leak:0.1@1"), parse_fault("pressure-sensor:1.15@1"))),
        EngineRun(),
    ]
    traces = simulate_frames(runs, 3.0, fault_magnitudes=True)
    t = traces.tick_times_s
    assert traces.fault_mask is not None
    bit = {f: 1 << i for i, f in enumerate(ALL_FAMILIES)}
    assert set(traces.fault_family[0][t >= 1.0]) == {U.TPS_OFFSET.truth_code}
    assert traces.fault_size_percent[0][-1] == pytest.approx(2.0 / 90.0 * 100.0)
    assert set(traces.fault_mask[0][t >= 1.0]) == {bit[U.TPS_OFFSET]}
    assert set(traces.fault_family[1][(t >= 1.0) & (t < 2.0)]) == {FAMILY_CODES[FaultFamily.LEAK]}
    assert set(traces.fault_family[1][t >= 2.0]) == {U.AIR_FILTER.truth_code}  # latest onset
    assert set(traces.fault_mask[1][t >= 2.0]) == {bit[FaultFamily.LEAK] | bit[U.AIR_FILTER]}
    both = bit[FaultFamily.LEAK] | bit[FaultFamily.PRESSURE_SENSOR]
    assert set(traces.fault_mask[2][t >= 1.0]) == {both}
    assert traces.fault_mask[3].max() == 0 and traces.fault_family[3].max() == 0
    assert set(traces.untrained_magnitudes) == set(UntrainedFamily)
    assert traces.untrained_magnitudes[U.AIR_FILTER][1][-1] == 0.05
    assert set(traces.magnitudes) == set(FaultFamily) - {FaultFamily.NONE}
    # the TPS offset is in the frames' throttle, the batch's physics is the healthy one
    throttle = traces.values["throttle_deg"]
    times = traces.times_s["throttle_deg"]
    assert np.allclose(throttle[0][times >= 1.0], 32.0, atol=1e-12)
    assert np.allclose(throttle[3], 30.0, atol=1e-12)


def test_a_batch_without_new_faults_is_untouched_by_them():
    """A run's trace is the same whatever the batch around it, new faults or not."""
    plain = EngineRun(mode=parse_mode("pid:sine:2.5:3.5:4"), faults=(parse_fault("leak:0.1@1"),))
    alone = BatchSimulation([plain])
    mixed = BatchSimulation([plain, *_runs()])
    for t in np.arange(1, 301) * 0.01:
        alone.advance_to(t)
        mixed.advance_to(t)
        assert np.array_equal(alone.states()[0], mixed.states()[0])
        assert np.array_equal(alone.measure()[0], mixed.measure()[0])
    assert math.isfinite(float(mixed.states().sum()))


# --- the command line ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("faults", "message"),
    [
        (
            ["tps:two@1"],
            "argument --fault: bad fault size 'two': expected a number (in fault 'tps:two@1')",
        ),
        (["egr-open:0.9"], "argument --fault: egr-open fault magnitude 0.9 outside [1.0, 3.0]"),
        (["leak:0.1@30s", "leak:0.2@30s"], "--fault: two leak faults at 30 s (0.1 and 0.2)"),
        (["egr:0.5@30s", "egr-open:1.5@60s"], "--fault: egr (stuck closed) and egr-open"),
    ],
)
def test_cli_refuses_bad_faults_and_combinations(faults, message, capsys, monkeypatch, tmp_path):
    from simulator.cli import main as engine_sim

    monkeypatch.chdir(tmp_path)
    options = [x for f in faults for x in ("--fault", f)]
    with pytest.raises(SystemExit) as exit_info:
        engine_sim(["run", "-i", "virtual", "--duration", "1", *options])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_cli_help_names_the_new_faults(capsys):
    from simulator.cli import main as engine_sim

    with pytest.raises(SystemExit):
        engine_sim(["run", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for example in ("egr-open:1.5@30s", "tps:+2.0", "speed-sensor:0.95", "air-filter:0.05"):
        assert example in text


def test_describe_fault_gives_the_tps_offset_in_deg():
    from simulator.broadcast import describe_fault

    text = describe_fault(parse_any_fault("tps:+2@30/2"))
    assert text == "tps +2 deg (+2.2 % of the travel) from t=30.000 s, reached over 2 s"


def test_a_scenario_takes_untrained_faults_by_the_same_rules():
    from simulator.modes import Scenario

    scenario = Scenario(faults=("leak:0.1@30", "tps:+2@30", "air-filter:0.05@30/10"))
    assert scenario.fault_list()[1] == UntrainedFault(U.TPS_OFFSET, 2.0, 30.0)
    with pytest.raises(ValueError, match="same valve"):
        Scenario(faults=("egr:0.5@1", "egr-open:1.5@2"))
