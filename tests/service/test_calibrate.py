"""``fdi-service calibrate`` through the real parts: PID logs in the carOBD style written from
a simulated engine unlike the nominal (1.6 L, throttle flow +20 %, port flow -8 %), the fit
recovering its steady pressure, each refusal, and the config round trip into ``replay``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from service.assembly import load_classifier, nominal_engine
from service.cli import main as service_main
from service.features.nominal_engine import NominalEngine
from service.settings import load_settings
from simulator import model
from simulator.cli import main as sim_main
from simulator.engines import load_engine_file
from simulator.faults import parse_fault
from simulator.modes import Constant, OperatingMode, RandomSteps
from simulator.params import EngineParameters
from simulator.simulation import EngineSimulation
from tests.service.test_pid_log import ENGINE_OFF_ROW, polled_rows, write_config, write_log

ENGINE = EngineParameters(
    displacement_l=1.6, throttle_flow_coefficient=3.3 * 1.2, port_flow_slope=0.961 * 0.92
)
PRESSURE_TOLERANCE = 0.04
"""The fitted engine's steady pressure within 4 % of the simulated engine's over 10-44 deg,
median 1 % (measured: 3.6 % at 12 deg, where one throttle count moves p most)."""


def drive_rows(seed: int, minutes: float = 12.0, faults: tuple[str, ...] = ()) -> list[list[str]]:
    """Engine off, 3 min of idle (10 deg), then throttle steps of 15 s between 11 and 45 deg."""
    fault_list = [parse_fault(f) for f in faults]
    idle = EngineSimulation(
        ENGINE,
        mode=OperatingMode(throttle=Constant(value=10.0)),
        faults=fault_list,
        noise_fraction=0.01,
        seed=seed,
    )
    steps = EngineSimulation(
        ENGINE,
        mode=OperatingMode(throttle=RandomSteps(low=11.0, high=45.0, hold_s=15.0, seed=seed)),
        faults=fault_list,
        noise_fraction=0.01,
        seed=seed + 1,
    )
    rows = [list(ENGINE_OFF_ROW) for _ in range(6)]
    rows += polled_rows(idle, 180.0)
    rows += polled_rows(steps, minutes * 60.0 - 180.0, 180.0)
    return rows


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("calibrate")
    return {
        "config": write_config(folder),
        "a": write_log(folder / "a.csv", drive_rows(1)),
        "b": write_log(folder / "b.csv", drive_rows(3, minutes=6.0)),
        "short": write_log(folder / "short.csv", drive_rows(5, minutes=4.0)),
        "idle": write_log(
            folder / "idle.csv",
            [list(ENGINE_OFF_ROW)] * 6
            + polled_rows(
                EngineSimulation(ENGINE, mode=OperatingMode(throttle=Constant(value=10.0)), seed=7),
                700.0,
            ),
        ),
        "map-high": write_log(
            folder / "map-high.csv", drive_rows(9, minutes=6.0, faults=("pressure-sensor:1.15",))
        ),
    }


def calibrate(out: Path, config: Path, *logs: Path, training_sets: int = 0) -> int:
    """The command on the logs; without training (the fit's tests) unless asked."""
    argv = ["calibrate", *map(str, logs), "--config", str(config), "--out", str(out)]
    return service_main([*argv, "--no-plot", "--training-sets", str(training_sets)])


def test_calibration_recovers_the_simulated_engines_steady_pressure(logs, tmp_path):
    out = tmp_path / "out"
    assert calibrate(out, logs["config"], logs["a"], logs["b"]) == 0
    settings = load_settings(out / "fdi.toml", state_dir=tmp_path)
    fitted = nominal_engine(settings)
    assert fitted.throttle_table_deg is not None and fitted.volumetric_efficiency is not None
    report = json.loads((out / "calibration.json").read_text())
    # Steady pressure of the simulated engine over the covered throttle range (10-45 deg).
    throttles = np.linspace(10.0, 44.0, 18)
    truth = np.array([model.steady_state(ENGINE, float(a)) for a in throttles])
    speeds = np.array([s.state.engine_speed_krpm for s in truth])
    pressures = np.array([s.state.manifold_pressure_bar for s in truth])
    predicted = fitted.equilibrium_pressure_bar(throttles, speeds)
    error = predicted / pressures - 1.0
    assert np.max(np.abs(error)) < PRESSURE_TOLERANCE, error
    assert np.median(np.abs(error)) < 0.01, error
    # The uncalibrated nominal engine is far off there: the test means something.
    uncalibrated = NominalEngine().equilibrium_pressure_bar(throttles, speeds)
    off = uncalibrated / pressures - 1.0
    assert np.median(np.abs(off)) > 3 * np.median(np.abs(error)), off
    assert report["regions"]["idle"]["pressure"]["samples"] >= 40


def test_the_written_config_replays(logs, tmp_path):
    out = tmp_path / "out"
    assert calibrate(out, logs["config"], logs["a"], logs["b"]) == 0
    held_out = logs["short"]
    assert (
        service_main(
            [
                "replay",
                str(held_out),
                "--config",
                str(out / "fdi.toml"),
                "--no-plot",
                "--report",
                str(tmp_path / "b.json"),
            ]
        )
        == 0
    )
    report = json.loads((tmp_path / "b.json").read_text())
    assert report["log"]["format"] == "pid-csv"


def test_calibrate_trains_a_model_for_the_engine_and_replay_uses_it(logs, tmp_path):
    """One command from healthy logs to a config with its own model (a small training set:
    3 sets), which ``replay --config`` takes from beside the config, from anywhere."""
    out = tmp_path / "out"
    assert calibrate(out, logs["config"], logs["a"], logs["b"], training_sets=3) == 0
    written = (out / "fdi.toml").read_text()
    assert 'model = "model.npz"' in written and 'trim_start = "commissioned"' in written
    report = json.loads((out / "calibration.json").read_text())
    training = report["training"]
    assert len(training["sets"]) == 3 and training["runs"] == 3 * 17
    # the training points lie in the drives' range, at the load factors that hold them
    covered = report["covered"]
    for point in training["points"]:
        low, high = covered["throttle_deg"]
        assert low - 1e-9 <= point["throttle_deg"] <= high + 1e-9
    classifier, origin = load_classifier(load_settings(out / "fdi.toml", state_dir=tmp_path), None)
    assert Path(origin).resolve() == (out / "model.npz").resolve()
    assert classifier.features == "residual"
    assert classifier.provenance["dataset"] == "commissioning"
    # the calibrated engine, as an engine-sim file, is the fitted nominal engine
    engine = load_engine_file(out / "engine.json")
    fitted = nominal_engine(load_settings(out / "fdi.toml", state_dir=tmp_path))
    assert engine.throttle_table_area is not None and fitted.throttle_table_area is not None
    assert engine.throttle_table_area[1:] == fitted.throttle_table_area
    assert engine.volumetric_efficiency == fitted.volumetric_efficiency
    report_file = tmp_path / "replay.json"
    argv = ["replay", str(logs["short"]), "--config", str(out / "fdi.toml"), "--no-plot"]
    assert service_main([*argv, "--report", str(report_file)]) == 0
    replayed = json.loads(report_file.read_text())
    assert len(replayed["samples"]) > 100


@pytest.mark.parametrize(
    ("case", "message"),
    [
        ("short", "too short"),
        ("idle", "cover too little: 0 quasi-steady samples at part load"),
        ("drift", "do not look healthy"),
    ],
)
def test_refusals_exit_2_and_write_nothing(logs, tmp_path, capsys, case, message):
    chosen = {
        "short": [logs["short"]],
        "idle": [logs["idle"]],
        "drift": [logs["a"], logs["map-high"]],
    }[case]
    out = tmp_path / "out"
    assert calibrate(out, logs["config"], *chosen) == 2
    assert message in capsys.readouterr().err
    assert not out.exists() or not any(out.iterdir())


def test_a_bad_log_is_refused_naming_the_file(logs, tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n")
    assert calibrate(tmp_path / "out", logs["config"], bad) == 2
    assert "bad.csv" in capsys.readouterr().err


def test_a_can_log_calibrates_beside_a_pid_log_with_a_plot(logs, tmp_path):
    engine_file = tmp_path / "engine.json"
    engine_file.write_text(json.dumps(ENGINE.model_dump()))
    can_log = tmp_path / "steps.blf"
    argv = ["run", "-i", "virtual", "--speed", "max", "--duration", "420", "--noise", "0.01"]
    argv += ["--mode", "random:11:45:15", "--engine", str(engine_file), "--seed", "2"]
    assert sim_main([*argv, "--log", str(can_log)]) == 0
    out = tmp_path / "out"
    argv = ["calibrate", str(can_log), str(logs["short"]), "--config", str(logs["config"])]
    assert service_main([*argv, "--out", str(out), "--training-sets", "0"]) == 0
    report = json.loads((out / "calibration.json").read_text())
    assert [Path(d["path"]).name for d in report["drives"]] == ["steps.blf", "short.csv"]
    assert report["drives"][0]["steady_samples"] > 200
    spread = report["fit"]["pressure"]
    assert spread["p95_percent"] - spread["p5_percent"] < 10.0
    assert (out / "calibration.png").read_bytes().startswith(b"\x89PNG")
