"""Engines that differ (files, production batches, ageing as a magnitude) and faults that grow."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from dbc.states import Fault, FaultFamily
from simulator.cli import main as engine_sim
from simulator.commands import run as run_cli
from simulator.datasets import build_dataset, load_dataset
from simulator.engines import (
    TOLERANCES,
    load_engine_file,
    production_batch,
    write_engine_file,
)
from simulator.faults import parse_fault
from simulator.modes import load_scenario, parse_mode
from simulator.params import DEFAULT_PARAMETERS as P
from simulator.simulation import EngineSimulation


def _run_args(argv: list[str]) -> tuple[argparse.Namespace, argparse.ArgumentParser]:
    parser = argparse.ArgumentParser(prog="engine-sim")
    run_cli.add_parser(parser.add_subparsers(), "run")
    args = parser.parse_args(["run", *argv])
    return args, args.run_parser


# --- production batches ------------------------------------------------------------------------


def test_production_batch_is_seeded_within_tolerance_and_stable_in_size():
    five = production_batch(5, seed=7)
    assert production_batch(5, seed=7) == five
    assert production_batch(3, seed=7) == five[:3]
    assert production_batch(5, seed=8) != five
    assert len(set(five)) == 5
    many = production_batch(200, seed=1)
    for name, tolerance in TOLERANCES.items():
        nominal = getattr(P, name)
        values = np.array([getattr(e, name) for e in many])
        spread = (values / nominal - 1.0) if tolerance.relative else values - nominal
        assert np.abs(spread).max() <= tolerance.amount
        assert np.abs(spread).max() > 0.8 * tolerance.amount  # uniform: reaches the edges
    untouched = set(type(P).model_fields) - set(TOLERANCES)
    assert all(getattr(e, f) == getattr(P, f) for e in many for f in untouched)


def test_batch_engines_run_at_their_own_steady_states():
    engines = production_batch(3, seed=7)
    speeds = [
        EngineSimulation(e, mode=parse_mode("30")).true_measurement().engine_speed_krpm
        for e in engines
    ]
    assert len(set(speeds)) == 3
    assert all(abs(s / 3.298 - 1.0) < 0.05 for s in speeds)


# --- engine files ------------------------------------------------------------------------------


def test_engine_files_json_and_toml_partial_and_round_trip(tmp_path):
    toml = tmp_path / "engine.toml"
    toml.write_text("displacement_l = 1.3\negr_temperature_k = 520\n")
    engine = load_engine_file(toml)
    assert engine.displacement_l == 1.3 and engine.egr_temperature_k == 520.0
    assert engine.inertia_kg_m2 == P.inertia_kg_m2
    as_json = tmp_path / "engine.json"
    write_engine_file(engine, as_json)
    assert load_engine_file(as_json) == engine
    assert json.loads(as_json.read_text())["displacement_l"] == 1.3


@pytest.mark.parametrize(
    ("name", "text", "message"),
    [
        ("unknown.toml", "displacment_l = 1.3\n", "field displacment_l: Extra inputs"),
        ("negative.json", '{"displacement_l": -1}', "field displacement_l: Input should be"),
        ("text.json", '{"inertia_kg_m2": "heavy"}', "field inertia_kg_m2"),
        ("syntax.toml", "displacement_l = \n", "bad engine file"),
        ("list.json", "[1, 2]", "a table of EngineParameters fields"),
    ],
)
def test_bad_engine_file_names_the_file_and_the_field(tmp_path, name, text, message):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(ValueError, match=message) as exc:
        load_engine_file(path)
    assert str(path) in str(exc.value)
    with pytest.raises(ValueError, match="cannot read engine file"):
        load_engine_file(tmp_path / "missing.toml")


def test_engines_command_writes_files_that_run_takes(tmp_path, capsys):
    assert engine_sim(["engines", "--count", "3", "--seed", "7", "--out", str(tmp_path)]) == 0
    files = sorted(tmp_path.glob("engine-*.json"))
    assert [f.name for f in files] == ["engine-00.json", "engine-01.json", "engine-02.json"]
    assert [load_engine_file(f) for f in files] == production_batch(3, seed=7)
    assert "displacement_l" in capsys.readouterr().out
    args, parser = _run_args(["--engine", str(files[1])])
    assert run_cli.simulation_from_args(args, parser).params == production_batch(3, seed=7)[1]


def test_run_engine_option_error_names_the_file_and_field(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("inertia_kg_m2 = 0\n")
    with pytest.raises(SystemExit):
        _run_args(["--engine", str(bad)])
    err = capsys.readouterr().err
    assert "--engine" in err and str(bad) in err and "inertia_kg_m2" in err


# --- ageing as a magnitude ---------------------------------------------------------------------


@pytest.mark.parametrize(
    ("argv", "increase"),
    [([], 0.0), (["--aged"], 0.01), (["--aged", "0.03"], 0.03), (["--aged", "0"], 0.0)],
)
def test_aged_option_is_a_magnitude_and_bare_is_one_percent(argv, increase):
    args, parser = _run_args(argv)
    params = run_cli.simulation_from_args(args, parser).params
    assert params.displacement_l == pytest.approx(P.displacement_l * (1.0 + increase))


def test_bad_aged_value_is_a_clear_error(capsys):
    with pytest.raises(SystemExit):
        _run_args(["--aged", "3"])
    assert "--aged" in capsys.readouterr().err


def test_scenario_engine_and_aged_fraction_and_options_over_them(tmp_path, capsys):
    path = tmp_path / "scenario.json"
    path.write_text(
        json.dumps(
            {
                "engine": {"displacement_l": 1.3, "inertia_kg_m2": 0.4},
                "aged": 0.02,
                "faults": ["leak:0.20@60s/600s"],
            }
        )
    )
    scenario = load_scenario(path)
    assert scenario.parameters().displacement_l == pytest.approx(1.3 * 1.02)
    assert scenario.parameters().inertia_kg_m2 == 0.4
    assert scenario.fault_list() == [Fault(FaultFamily.LEAK, 0.20, 60.0, 600.0)]
    args, parser = _run_args(["--scenario", str(path)])
    assert run_cli.simulation_from_args(args, parser).params == scenario.parameters()
    args, parser = _run_args(["--scenario", str(path), "--aged"])
    assert run_cli.simulation_from_args(args, parser).params.displacement_l == pytest.approx(
        1.3 * 1.01
    )
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"engine": {"displacement_l": 0}}))
    with pytest.raises(ValueError, match=r"(?s)bad.json.*engine\.displacement_l"):
        load_scenario(bad)
    bad.write_text(json.dumps({"aged": 2.0}))
    with pytest.raises(ValueError, match="aged"):
        load_scenario(bad)


# --- faults that grow --------------------------------------------------------------------------


def test_ramp_syntax_and_magnitude_over_time():
    fault = parse_fault("leak:0.20@60s/600s")
    assert fault == Fault(FaultFamily.LEAK, 0.20, 60.0, 600.0)
    assert [fault.magnitude_at(t) for t in (60.0, 360.0, 660.0, 900.0)] == pytest.approx(
        [0.0, 0.10, 0.20, 0.20]
    )
    sensor = parse_fault("pressure-over-20@10/20")
    assert sensor.magnitude_at(20.0) == pytest.approx(1.1)
    assert parse_fault("egr:0.5@5").ramp_s == 0.0
    with pytest.raises(ValueError, match="bad fault ramp"):
        parse_fault("leak:0.2@60s/soon")
    with pytest.raises(ValueError, match="bad fault ramp"):
        parse_fault("leak:0.2@60s/-5")


def test_growing_leak_in_the_running_engine():
    sim = EngineSimulation(mode=parse_mode("pid:3.0"), faults=[parse_fault("leak:0.20@2s/10s")])
    throttles = []
    for t in (2.0, 4.5, 7.0, 9.5, 12.0, 20.0, 25.0):
        sim.advance_to(t)
        throttles.append(sim.throttle_deg)
    assert sim.magnitudes().leak_fraction == 0.20
    # The PID opens the throttle as the leak grows, then holds it once the leak is complete.
    assert all(b > a for a, b in zip(throttles[:5], throttles[1:5], strict=False))
    assert throttles[6] == pytest.approx(throttles[5], abs=0.02)
    assert throttles[6] > throttles[0] + 1.0


def test_dataset_builder_takes_an_engine_file(tmp_path, capsys):
    engine_file = tmp_path / "engine.toml"
    engine_file.write_text("displacement_l = 1.30\n")
    out = tmp_path / "aged.npz"
    argv = ["dataset", "aged", "--engine", str(engine_file), "--out", str(out), "--quiet"]
    assert engine_sim(argv) == 0
    built = load_dataset(out)
    assert built.meta["parameters"]["displacement_l"] == 1.30
    assert built.meta["aged_displacement_l"] == pytest.approx(1.30 * 1.01)
    nominal = build_dataset("aged", states=[0])
    assert not np.allclose(built.X[:60, 0], nominal.X[:, 0])  # the PID holds another throttle
    bad = tmp_path / "bad.toml"
    bad.write_text("displacement = 1.3\n")
    with pytest.raises(SystemExit):
        engine_sim(["dataset", "aged", "--engine", str(bad), "--out", str(out)])
    err = capsys.readouterr().err
    assert "--engine" in err and "bad.toml" in err and "displacement" in err
