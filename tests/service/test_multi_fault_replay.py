"""Two faults at once and a fault outside Table 1, end to end (issue 21): the real simulator
(``engine-sim run``, constant 27 deg, 2 % noise, recorded to a candump log) -> ``fdi-service
replay`` -> the DTC memory: both faults' DTCs, and the unidentified fault's P1111."""

from __future__ import annotations

from pathlib import Path

import pytest

from service.replay.run import replay_log
from service.settings import load_settings
from simulator.cli import main as sim_main


def _replayed(tmp_path: Path, *faults: str) -> dict[str, list[str]]:
    log = tmp_path / "drive.log"
    argv = ["run", "-i", "virtual", "--speed", "max", "--duration", "45", "--mode", "27"]
    argv += ["--noise", "0.02", "--seed", "3", "--log", str(log)]
    for fault in faults:
        argv += ["--fault", fault]
    assert sim_main(argv) == 0
    report = replay_log(log, load_settings(state_dir=tmp_path / "state"))
    return report.dtcs


@pytest.mark.parametrize(
    ("faults", "expected"),
    [
        (("leak:0.12@20", "temp-sensor:0.85@20"), ["P0111", "P2279"]),
        (("temp-sensor:1.12@20", "pressure-sensor:0.88@20"), ["P0106", "P0111"]),
    ],
)
def test_two_faults_at_once_set_both_dtcs(
    tmp_path: Path, faults: tuple[str, ...], expected: list[str]
) -> None:
    dtcs = _replayed(tmp_path, *faults)
    assert sorted(dtcs["confirmed"]) == expected


def test_an_engine_speed_sensor_reading_high_sets_the_unidentified_dtc(tmp_path: Path) -> None:
    dtcs = _replayed(tmp_path, "speed-sensor:1.15@20")
    assert dtcs["confirmed"] == ["P1111"]
