"""bench.sensor_injection: a sensor fault written into a carOBD-style PID log."""

from __future__ import annotations

import pytest

from bench.sensor_injection import SensorFault, inject

LOG = (
    "ENGINE_RUN_TINE (),ENGINE_RPM (),INTAKE_MANIFOLD_PRESSURE (),INTAKE_AIR_TEMP (),\n"
    "0.000000, 0.000000, 101.000000, 30.000000,\n"
    "10.000000, 750.000000, 27.000000, 40.000000,\n"
    "11.000000, 760.000000, , 40.000000,\n"
    "12.000000, 770.000000, 50.000000, 41.000000,\n"
)
COLUMNS = {
    "time_column": "ENGINE_RUN_TINE",
    "map_column": "INTAKE_MANIFOLD_PRESSURE",
    "iat_column": "INTAKE_AIR_TEMP",
}


def _cells(text: str, column: int) -> list[str]:
    return [line.split(",")[column].strip() for line in text.splitlines()[1:]]


def test_map_from_the_onset_in_whole_kpa_other_cells_kept() -> None:
    out = inject(LOG, SensorFault("map", 0.88), 10.0, **COLUMNS)
    assert _cells(out, 2) == ["101.000000", "24.000000", "", "44.000000"]
    assert _cells(out, 3) == _cells(LOG, 3) and _cells(out, 1) == _cells(LOG, 1)
    assert all(line.endswith(",") for line in out.splitlines())  # the trailing commas


def test_iat_in_kelvin_and_the_cut() -> None:
    out = inject(LOG, SensorFault("iat", 1.1), 11.0, **COLUMNS, end_s=11.0)
    assert _cells(out, 3) == ["30.000000", "40.000000", f"{round(313.15 * 1.1 - 273.15):.6f}"]
    assert SensorFault("iat", 0.9).size_percent == pytest.approx(-10.0)


def test_bad_faults_and_columns() -> None:
    with pytest.raises(ValueError, match="sensor"):
        SensorFault("maf", 1.1)
    with pytest.raises(ValueError, match="no column"):
        inject(LOG, SensorFault("map", 1.1), 0.0, **{**COLUMNS, "map_column": "MAP"})
