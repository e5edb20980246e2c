"""Altitude through the real service: the real engine simulation at 2,000 m (p_a 0.80 bar)
sends its frames and an Ambient frame on a python-can ``virtual`` bus (tests/service/
ambient_drive.py), and the real Service diagnoses them.

- with a baro sensor: a healthy engine sets no DTC, a 10 % leak sets P2279; PID 0x33 reads
  80 kPa;
- without one (learnt baro): from a key-on phase (engine stopped, manifold at ambient) the
  service learns 0.80 bar, sets no DTC on a healthy engine and P2279 for a leak; the value is
  kept at key-off and used at the next start (``auto``) or re-learnt first (``learnt``);
  ``learnt`` without any learning condition defers (never ready, no DTC);
- a baro signal that jumps gives P2230 and no air-path DTC; one stuck at the sea-level
  value while the key-on reading says 0.80 bar gives P2227, and the air-path monitors run on
  the learnt baro, with no air-path DTC.
"""

from __future__ import annotations

import json
from pathlib import Path

import can
import numpy as np
import pytest

from service.diagnostics.fault_frame import FaultType
from service.replay.run import replay_log
from simulator.faults import parse_fault
from simulator.modes import Ambient
from simulator.params import EngineParameters
from simulator.simulation import EngineSimulation
from tests.service.ambient_drive import (
    ambient_database,
    engine_has_ambient_frame,
    run_drive,
    run_simulator,
    settings_for,
)

ALTITUDE = EngineParameters(ambient_pressure_bar=0.80)
AIR_PATH = {"P2279", "P0401", "P0106", "P0111", "P1110"}
LEAK_ONSET_S = 20.0


def _air_path_codes(drive) -> set[str]:
    return (drive.codes("pending") | drive.codes("confirmed")) & AIR_PATH


def test_healthy_at_2000_m_with_a_baro_sensor_sets_no_dtc(tmp_path: Path) -> None:
    database, path = ambient_database(tmp_path)
    settings = settings_for(tmp_path, path, with_ambient_frame=True)
    drive = run_drive(settings, database, ALTITUDE, 60.0, baro=lambda t: 0.80)
    assert drive.events == []
    live = drive.service.live_values()
    assert live.barometric_pressure_bar == pytest.approx(0.80)
    assert live.ambient_temperature_k == pytest.approx(298.0)
    # The monitors ran: the trims' learning phase only was unknown.
    assert drive.service.counters.unknown_inputs == 20


def test_a_noisy_baro_sensor_is_filtered_for_the_front_end(tmp_path: Path) -> None:
    # 2 % of p_a per frame (the simulator's noise fraction), 10x a real sensor's: the
    # period means' 0.7 % would break the quasi-steady enable condition, the 5 s mean not.
    rng = np.random.default_rng(5)
    database, path = ambient_database(tmp_path)
    settings = settings_for(tmp_path, path, with_ambient_frame=True)
    drive = run_drive(
        settings, database, ALTITUDE, 120.0, baro=lambda t: 0.80 * (1 + 0.02 * rng.normal())
    )
    assert drive.events == []
    assert drive.service.counters.unknown_inputs <= 22


def test_leak_at_2000_m_with_a_baro_sensor_sets_p2279(tmp_path: Path) -> None:
    database, path = ambient_database(tmp_path)
    settings = settings_for(tmp_path, path, with_ambient_frame=True)
    leak = parse_fault(f"leak:0.1@{LEAK_ONSET_S}")
    drive = run_drive(settings, database, ALTITUDE, 40.0, baro=lambda t: 0.80, faults=(leak,))
    confirmed = drive.first("confirmed", "P2279")
    assert confirmed is not None and confirmed - LEAK_ONSET_S <= 10.0
    assert _air_path_codes(drive) == {"P2279"}
    frame = drive.service.memory.freeze_frame
    assert frame is not None and frame.live.barometric_pressure_bar == pytest.approx(0.80)


def test_the_replay_of_a_drive_at_altitude_gives_the_live_dtcs(tmp_path: Path) -> None:
    """The same parts (service/assembly.py): ``fdi-service replay`` of the recorded frames
    gives the live service's DTC events, with the baro learnt at key-on."""
    database, path = ambient_database(tmp_path)
    settings = settings_for(tmp_path, path, with_ambient_frame=False)
    logged = tmp_path / "drive.log"
    leak = parse_fault(f"leak:0.1@{LEAK_ONSET_S}")
    live = run_drive(
        settings,
        database,
        ALTITUDE,
        35.0,
        key_on_s=4.0,
        faults=(leak,),
        recorders=(can.Logger(str(logged)),),
    )
    report = replay_log(logged, settings)
    assert [(e.kind, e.code) for e in report.events if e.code] == [
        (kind, code) for _, kind, code in live.events
    ]
    assert report.dtcs["confirmed"] == ["P2279"]


def test_learnt_baro_from_key_on_at_2000_m(tmp_path: Path) -> None:
    database, path = ambient_database(tmp_path)
    settings = settings_for(tmp_path, path, with_ambient_frame=False)
    drive = run_drive(settings, database, ALTITUDE, 60.0, key_on_s=4.0)
    assert drive.events == []
    # The 8 samples of the stopped engine are diagnosed by nothing; then the trims' phase.
    assert drive.service.counters.diagnoses == drive.service.counters.samples - 8
    assert drive.service.counters.unknown_inputs == 20
    assert drive.service.live_values().barometric_pressure_bar == pytest.approx(0.80, abs=1e-3)
    state = json.loads((settings.state_dir / "ambient.json").read_text())
    assert state["baro_bar"] == pytest.approx(0.80, abs=1e-3)

    leak = parse_fault(f"leak:0.1@{LEAK_ONSET_S}")
    leaky = run_drive(
        settings_for(tmp_path / "leak", path, with_ambient_frame=False),
        database,
        ALTITUDE,
        40.0,
        key_on_s=4.0,
        faults=(leak,),
    )
    confirmed = leaky.first("confirmed", "P2279")
    assert confirmed is not None and confirmed - (4.0 + LEAK_ONSET_S) <= 10.0
    assert _air_path_codes(leaky) == {"P2279"}


def test_stored_baro_at_the_next_start_auto_uses_it_learnt_defers(tmp_path: Path) -> None:
    database, path = ambient_database(tmp_path)
    settings = settings_for(tmp_path / "a", path, with_ambient_frame=False)
    run_drive(settings, database, ALTITUDE, 15.0, key_on_s=4.0)  # trims learnt too
    # Restarted with the engine running (no key-on phase): auto starts from the stored 0.80.
    again = run_drive(settings, database, ALTITUDE, 30.0)
    assert again.events == []
    # Only the enable condition's first samples (no previous sample to be steady with).
    assert again.service.counters.unknown_inputs <= 2
    # 'learnt' trusts no stored value (the car may have been carried): it defers.
    learnt = settings_for(tmp_path / "b", path, with_ambient_frame=False, baro_source="learnt")
    (learnt.state_dir).mkdir(parents=True, exist_ok=True)
    (learnt.state_dir / "ambient.json").write_text(
        (settings.state_dir / "ambient.json").read_text()
    )
    deferred = run_drive(learnt, database, ALTITUDE, 30.0)
    assert deferred.events == []
    assert deferred.service.counters.unknown_inputs == deferred.service.counters.samples


def test_a_jumping_baro_signal_sets_p2230_and_no_air_path_dtc(tmp_path: Path) -> None:
    database, path = ambient_database(tmp_path)
    settings = settings_for(tmp_path, path, with_ambient_frame=True)
    drive = run_drive(settings, database, ALTITUDE, 60.0, baro=lambda t: 0.80 if t < 20 else 0.90)
    assert "P2230" in drive.codes("confirmed")
    assert _air_path_codes(drive) == set()
    # Still suspended at the end: the jumped reading is steady again, the DTC remembers it.
    step = drive.service.recorder.last_step
    assert step is not None and not step.ready
    assert step.ambient is not None and step.ambient.reason == "baro sensor implausible"
    assert drive.service.recorder.fault_status().fault_type is FaultType.NOT_READY


def test_a_baro_stuck_at_sea_level_sets_p2227_and_the_learnt_baro_is_used(
    tmp_path: Path,
) -> None:
    database, path = ambient_database(tmp_path)
    settings = settings_for(tmp_path, path, with_ambient_frame=True)
    drive = run_drive(settings, database, ALTITUDE, 60.0, key_on_s=8.0, baro=lambda t: 1.013)
    assert "P2227" in drive.codes("confirmed")
    assert _air_path_codes(drive) == set()
    # The monitors ran on the learnt 0.80 bar after the key-on phase and the trims' phase.
    assert drive.service.counters.unknown_inputs == 20


def test_winter_with_an_ambient_temperature_sensor(tmp_path: Path) -> None:
    cold = EngineParameters(ambient_temperature_k=253.15)  # -20 degC at sea level
    database, path = ambient_database(tmp_path)
    settings = settings_for(tmp_path, path, with_ambient_frame=True)
    drive = run_drive(settings, database, cold, 60.0, ambient_temperature=lambda t: 253.15)
    assert drive.events == []
    assert drive.service.live_values().ambient_temperature_k == pytest.approx(253.15)
    egr = parse_fault(f"egr:0.5@{LEAK_ONSET_S}")
    closed = run_drive(
        settings_for(tmp_path / "egr", path, with_ambient_frame=True),
        database,
        cold,
        40.0,
        ambient_temperature=lambda t: 253.15,
        faults=(egr,),
    )
    assert _air_path_codes(closed) == {"P0401"}
    record = closed.service.memory.record_of(closed.service.memory.confirmed_dtcs()[0])
    assert record.test_value_percent == pytest.approx(50.0, abs=5.0)


def test_a_shorted_ambient_temperature_sensor_sets_p0072_and_no_air_path_dtc(
    tmp_path: Path,
) -> None:
    database, path = ambient_database(tmp_path)
    settings = settings_for(tmp_path, path, with_ambient_frame=True)
    drive = run_drive(
        settings,
        database,
        ALTITUDE,
        60.0,
        baro=lambda t: 0.80,
        ambient_temperature=lambda t: 298.0 if t < 20 else 353.15,  # +80 degC: shorted
    )
    assert "P0072" in drive.codes("confirmed")
    assert _air_path_codes(drive) == set()


# --- the simulator's own Ambient frame (0x122, engine.dbc) ------------------------------------

needs_frame = pytest.mark.skipif(
    not engine_has_ambient_frame(), reason="engine.dbc has no Ambient frame yet"
)


@needs_frame
def test_the_simulators_frames_at_2000_m_healthy_and_with_a_leak(tmp_path: Path) -> None:
    settings = settings_for(tmp_path / "healthy", None, with_ambient_frame=True)
    healthy = EngineSimulation(ALTITUDE, noise_fraction=0.02, seed=11)
    drive = run_simulator(settings, healthy, 60.0)
    assert drive.events == []
    assert drive.service.counters.unknown_inputs == 20  # the trims' phase only
    assert drive.service.live_values().barometric_pressure_bar == pytest.approx(0.80, abs=0.05)
    leak = parse_fault(f"leak:0.1@{LEAK_ONSET_S}")
    leaky = EngineSimulation(ALTITUDE, faults=[leak], noise_fraction=0.02, seed=12)
    drive = run_simulator(
        settings_for(tmp_path / "leak", None, with_ambient_frame=True), leaky, 40.0
    )
    confirmed = drive.first("confirmed", "P2279")
    assert confirmed is not None and confirmed - LEAK_ONSET_S <= 10.0
    assert _air_path_codes(drive) == {"P2279"}


@needs_frame
def test_the_simulators_frames_on_a_climb_and_a_hot_day(tmp_path: Path) -> None:
    # 1.013 -> 0.80 bar in 5 min (3x the steepest climb), at +40 degC.
    ambient = Ambient(pressure="ramp:1.013:0.80:30:300", temperature=313.15)
    simulation = EngineSimulation(ambient=ambient, noise_fraction=0.02, seed=13)
    settings = settings_for(tmp_path, None, with_ambient_frame=True)
    drive = run_simulator(settings, simulation, 360.0)
    assert drive.events == []
    assert drive.service.counters.unknown_inputs <= 22
    live = drive.service.live_values()
    assert live.barometric_pressure_bar == pytest.approx(0.80, abs=0.05)
    assert live.ambient_temperature_k == pytest.approx(313.15, abs=15.0)
