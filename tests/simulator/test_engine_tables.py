"""A calibrated engine in the simulator: the throttle area and volumetric efficiency tables
(dbc.engine_tables) in the scalar model, the batch simulator and an engine file."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from dbc import throttle
from service.features.nominal_engine import CALIBRATION_FIELDS, NominalEngine
from simulator import model
from simulator.batch import EngineRun
from simulator.engines import load_engine_file, write_engine_file
from simulator.faults import parse_fault
from simulator.frame_traces import simulate_frames
from simulator.modes import parse_mode
from simulator.params import DEFAULT_PARAMETERS, EngineParameters
from simulator.simulation import Measurement
from tests.simulator.test_batch import worst_disagreement

P = DEFAULT_PARAMETERS
BREAKPOINTS = (2.0, 10.0, 20.0, 30.0, 40.0, 60.0, 90.0)
SPEEDS = (0.6, 1.5, 2.5, 3.5, 5.5)
PRESSURES = (0.2, 0.4, 0.6, 0.8, 1.0)


def _calibrated(throttle_gain: float = 1.2, ve: float = 0.92) -> EngineParameters:
    """An engine whose tables are Hendricks' beta1 x ``throttle_gain`` at the breakpoints and a
    volumetric efficiency ``ve`` varying a little with speed."""
    area = tuple(float(throttle.angle_coefficient(a)) * throttle_gain for a in BREAKPOINTS)
    table = tuple(tuple(ve * (1.0 + 0.02 * (n - 2.5)) for _ in PRESSURES) for n in SPEEDS)
    return P.model_copy(
        update={
            "throttle_table_deg": BREAKPOINTS,
            "throttle_table_area": area,
            "volumetric_efficiency_speed_krpm": SPEEDS,
            "volumetric_efficiency_pressure_bar": PRESSURES,
            "volumetric_efficiency": table,
        }
    )


def test_tables_equal_to_the_laws_give_the_plain_engines_steady_states() -> None:
    """At a breakpoint the table's area is beta1 x gain, and a constant factor on s_i p - y_i
    is the same as scaling s_i and y_i: the steady states must be the plain engine's."""
    gain, ve = 1.2, 0.92
    area = tuple(float(throttle.angle_coefficient(a)) for a in BREAKPOINTS)
    flat = tuple(tuple(ve for _ in PRESSURES) for _ in SPEEDS)
    tabled = P.model_copy(
        update={
            "throttle_table_deg": BREAKPOINTS,
            "throttle_table_area": tuple(a * gain for a in area),
            "volumetric_efficiency_speed_krpm": SPEEDS,
            "volumetric_efficiency_pressure_bar": PRESSURES,
            "volumetric_efficiency": flat,
        }
    )
    plain = P.model_copy(
        update={
            "throttle_flow_coefficient": P.throttle_flow_coefficient * gain,
            "port_flow_slope": P.port_flow_slope * ve,
            "port_flow_offset_bar": P.port_flow_offset_bar * ve,
        }
    )
    for alpha in (20.0, 30.0, 40.0):
        a = model.steady_state(tabled, alpha)
        b = model.steady_state(plain, alpha)
        assert a.state.manifold_pressure_bar == pytest.approx(b.state.manifold_pressure_bar, 1e-9)
        assert a.state.engine_speed_krpm == pytest.approx(b.state.engine_speed_krpm, 1e-9)
    # between breakpoints the table is linear in area, not Hendricks' cosine law
    between = model.throttle_area(tabled, 25.0)
    assert between == pytest.approx(gain * (area[2] + area[3]) / 2, 1e-12)
    assert between != pytest.approx(gain * throttle.angle_coefficient(25.0), 1e-4)


def test_batch_agrees_with_the_single_engine_simulation_on_a_calibrated_engine() -> None:
    engine = _calibrated()
    runs = [
        EngineRun(params=engine, mode=parse_mode("step:12:30@1")),
        EngineRun(
            params=engine,
            mode=parse_mode("pid:sine:1.2:2.4:6", load="saw:0.4:0.8:5"),
            faults=(parse_fault("leak:0.1@2s"),),
            noise_fraction=0.02,
            seed=3,
        ),
        EngineRun(params=P, mode=parse_mode("step:22:38@0")),  # no tables beside tables
        EngineRun(params=_calibrated(0.9, 1.05), mode=parse_mode("saw:8:20:3")),
    ]
    worst = worst_disagreement(runs, seconds=4.0)
    assert max(worst.values()) < 1e-9, worst


def test_an_engine_without_tables_is_bit_for_bit_the_same_beside_a_calibrated_one() -> None:
    plain = EngineRun(params=P, mode=parse_mode("random:20:40:1"), noise_fraction=0.02, seed=7)
    alone = simulate_frames([plain], 2.0)
    beside = simulate_frames([EngineRun(params=_calibrated(), mode=plain.mode), plain], 2.0)
    for column in Measurement.COLUMNS:
        assert np.array_equal(alone.values[column][0], beside.values[column][1]), column
    # and the calibrated engine is another engine: its pressure differs
    assert not np.allclose(beside.values["manifold_pressure_bar"][0], alone.values[
        "manifold_pressure_bar"][0], rtol=1e-3)  # fmt: skip


def test_a_calibrated_nominal_engine_table_is_an_engine_file(tmp_path: Path) -> None:
    """The service's NominalEngine with tables, written as its fields, is read by
    engine-sim's engine-file loader, and both models give the same steady pressure."""
    engine = _calibrated()
    nominal = NominalEngine(
        **{
            name: getattr(engine, name)
            for name in NominalEngine.model_fields
            if name in EngineParameters.model_fields
        }
    )
    path = tmp_path / "engine.json"
    path.write_text(json.dumps(nominal.model_dump()), encoding="utf-8")
    loaded = load_engine_file(path)
    assert all(getattr(loaded, name) is not None for name in CALIBRATION_FIELDS)
    for alpha, n in ((12.0, 1.0), (25.0, 2.0), (35.0, 3.2)):
        temp = model.mixing_temperature_k(loaded)
        steady = model._steady_pressure(loaded, alpha, temp, n, 0.0, 0.0, 1.013, 298.0)
        assert float(nominal.steady_pressure_bar(alpha, n)) == pytest.approx(steady, rel=1e-9)
    # an engine without tables writes no table fields (the files of before)
    write_engine_file(P, tmp_path / "plain.json")
    written = json.loads((tmp_path / "plain.json").read_text(encoding="utf-8"))
    assert not set(CALIBRATION_FIELDS) & set(written)


def test_bad_tables_are_a_clear_error() -> None:
    with pytest.raises(ValueError, match="breakpoints must increase"):
        EngineParameters(throttle_table_deg=(5.0, 3.0), throttle_table_area=(1.0, 2.0))
    with pytest.raises(ValueError, match="_speed_krpm and _pressure_bar"):
        EngineParameters(volumetric_efficiency=((1.0, 1.0), (1.0, 1.0)))
