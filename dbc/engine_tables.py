"""A calibrated engine's tables, shared by the simulator and the service's nominal engine.

``fdi-service calibrate`` (docs/commissioning.md) fits two tables in place of laws of the
paper's mean value model:

- a throttle effective-area table over the throttle signal, in place of Hendricks'
  beta1(alpha) in the inflow of eq. 1 (linear in between, the edge values held);
- a volumetric efficiency correction over speed x manifold pressure, a factor on the linear
  port-flow law s_i p - y_i of eq. 1's speed-density flow (bilinear, the edges held).

The simulator's ``EngineParameters`` and the service's ``NominalEngine`` carry them as the
same optional fields (:data:`TABLE_FIELDS`), so that a calibrated ``nominal_engine`` table is
an ``engine-sim run --engine`` file; absent, neither evaluates anything new. Here, beside
:mod:`dbc.throttle`, because the service may not import the simulator.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["TABLE_FIELDS", "bilinear", "check_tables", "throttle_area", "volumetric_correction"]

Array = NDArray[np.float64]

TABLE_FIELDS = (
    "throttle_table_deg",
    "throttle_table_area",
    "volumetric_efficiency_speed_krpm",
    "volumetric_efficiency_pressure_bar",
    "volumetric_efficiency",
)
"""The optional fields of a calibrated engine, in both parameter models."""


def _check_table(name: str, breakpoints: Any, values: Any, *, positive: bool = False) -> None:
    if breakpoints is None and values is None:
        return
    if breakpoints is None or values is None:
        raise ValueError(f"{name}: needs both its breakpoints and its values")
    points = list(breakpoints)
    numbers = list(values)
    if len(points) < 2 or len(points) != len(numbers):
        raise ValueError(f"{name}: at least 2 breakpoints, one value each")
    if any(b <= a for a, b in zip(points, points[1:], strict=False)):
        raise ValueError(f"{name}: the breakpoints must increase")
    if positive and not all(v > 0 for v in numbers):
        raise ValueError(f"{name}: the values must be > 0")


def check_tables(engine: Any) -> None:
    """ValueError unless the :data:`TABLE_FIELDS` of ``engine`` are absent or consistent."""
    _check_table(
        "throttle_table", engine.throttle_table_deg, engine.throttle_table_area, positive=True
    )
    speeds = engine.volumetric_efficiency_speed_krpm
    pressures = engine.volumetric_efficiency_pressure_bar
    table = engine.volumetric_efficiency
    given = [x is not None for x in (speeds, pressures, table)]
    if any(given) and not all(given):
        raise ValueError(
            "volumetric_efficiency needs its _speed_krpm and _pressure_bar breakpoints"
        )
    if speeds is not None and pressures is not None and table is not None:
        _check_table("volumetric_efficiency_speed_krpm", speeds, [0.0] * len(table))
        _check_table("volumetric_efficiency_pressure_bar", pressures, table[0])
        if any(len(row) != len(pressures) for row in table):
            raise ValueError("volumetric_efficiency: each row needs one value per pressure")
        if not all(v > 0 for row in table for v in row):
            raise ValueError("volumetric_efficiency: the factors must be > 0")


def throttle_area(engine: Any, throttle_deg: ArrayLike) -> Array | None:
    """The throttle table's effective area at ``throttle_deg``; None without a table."""
    if engine.throttle_table_deg is None or engine.throttle_table_area is None:
        return None
    return np.interp(
        np.asarray(throttle_deg, dtype=np.float64),
        engine.throttle_table_deg,
        engine.throttle_table_area,
    )


def volumetric_correction(
    engine: Any, engine_speed_krpm: ArrayLike, manifold_pressure_bar: ArrayLike
) -> Array | None:
    """The volumetric efficiency table's factor (bilinear, edges held); None without one."""
    speeds = engine.volumetric_efficiency_speed_krpm
    pressures = engine.volumetric_efficiency_pressure_bar
    if speeds is None or pressures is None or engine.volumetric_efficiency is None:
        return None
    return bilinear(
        np.asarray(speeds, dtype=np.float64),
        np.asarray(pressures, dtype=np.float64),
        np.asarray(engine.volumetric_efficiency, dtype=np.float64),
        engine_speed_krpm,
        manifold_pressure_bar,
    )


def bilinear(
    rows: Array, columns: Array, table: Array, row_value: ArrayLike, column_value: ArrayLike
) -> Array:
    """``table`` (rows x columns) at the given points: bilinear, the edge values held."""
    r = np.clip(np.asarray(row_value, dtype=np.float64), rows[0], rows[-1])
    c = np.clip(np.asarray(column_value, dtype=np.float64), columns[0], columns[-1])
    i = np.clip(np.searchsorted(rows, r, side="right") - 1, 0, len(rows) - 2)
    j = np.clip(np.searchsorted(columns, c, side="right") - 1, 0, len(columns) - 2)
    u = (r - rows[i]) / (rows[i + 1] - rows[i])
    v = (c - columns[j]) / (columns[j + 1] - columns[j])
    return (
        table[i, j] * (1 - u) * (1 - v)
        + table[i + 1, j] * u * (1 - v)
        + table[i, j + 1] * (1 - u) * v
        + table[i + 1, j + 1] * u * v
    )
