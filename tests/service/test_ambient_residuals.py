"""Ambient pressure and temperature as inputs of the nominal engine and the residual front end.

Three claims: (1) with ambient omitted, or equal to the nominal engine's own values, every
residual is bit for bit what the front end gave before ambient was an input (digests recorded
on main at 58e809e, this machine's x86-64 numpy); (2) the cheap equilibrium pressure off the
engine's ambient is as accurate as its docstring says against the bisection; (3) the
simulator's healthy steady states at other ambient give residuals at zero (and its faults their
sea-level signatures) once the front end is told the ambient.
"""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from service.features.nominal_engine import NominalEngine
from service.features.residuals import ResidualFrontEnd
from simulator import model
from simulator.params import EngineParameters

# sha256 of the float64 bytes, computed with the code of main (58e809e) by the same recipe as
# _digests below: static residuals / three calls of a batch front end / three calls of a
# single-row one / the engine's speed rate, equilibrium pressure, throttle air and net power.
MAIN_DIGESTS = (
    "e8464e4ca08efc2a969fe5e914fc2f00c5e52ccccd7cb5f572ac666f8d75c50e",
    "f0b5f85e3007d81329b2ce20ca2e01c59cee3ba2177c753f3bebf2826a708b02",
    "16708f82d71ceb2c4301cb619d0fee7d4a6ddd2bb3a649eeaee3c331d4797f44",
    "e7d8bd59eed6d2020096cb7a5b36bc8dc9c1f048d06b6f2c44749bb7de87292e",
)
# Two of the values behind them, readable: row 5's static residuals and its third call.
MAIN_ROW5_STATIC = [-0.13033560492033713, -0.08387096774193548, 1.0, 0.0]
MAIN_ROW5_THIRD_CALL = [-0.12855174606180897, -0.08203870967741922, 1.0, 0.7233756794464834]

ANGLES = (20.0, 25.0, 30.0, 35.0, 40.0)
P0, T0 = 1.013, 298.0


def _inputs() -> np.ndarray:
    """65 rows over the map, off the healthy steady state, with two edge cases (the exact
    expressions the digests were recorded with)."""
    a = np.linspace(3.0, 85.0, 9)
    n = np.linspace(0.5, 7.5, 7)
    a_grid, n_grid = np.meshgrid(a, n, indexing="ij")
    eng = NominalEngine()
    p = eng.steady_pressure_bar(a_grid, n_grid)
    size, shape = a_grid.size, a_grid.shape
    k = np.linspace(0.85, 1.12, size).reshape(shape)
    temp = eng.mixing_temperature_k * np.linspace(0.9, 1.1, size).reshape(shape)
    speed = n_grid * np.linspace(0.97, 1.03, size).reshape(shape)
    x = np.stack([a_grid, p * k, temp, speed], axis=-1).reshape(-1, 4)
    return np.concatenate([x, [[30.0, 1.05, 331.7, 3.3], [10.0, 0.2, 300.0, 0.8]]])


def _digest(arrays: list[np.ndarray]) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return h.hexdigest()


def _digests(**ambient: float) -> tuple[list[np.ndarray], tuple[str, ...]]:
    """The recipe of MAIN_DIGESTS, ambient passed (per row where an array) to every call."""
    x = _inputs()
    rows = len(x)

    def per_row(value: float | None) -> np.ndarray | None:
        return None if value is None else np.broadcast_to(value, (rows,))

    pa, ta = ambient.get("pressure"), ambient.get("temperature")
    pa_rows, ta_rows = per_row(pa), per_row(ta)
    fe = ResidualFrontEnd()
    static = fe.static_residuals(x, pa_rows, ta_rows)
    calls = [fe(x * (1 + 0.001 * i), pa_rows, ta_rows) for i in range(3)]
    single = ResidualFrontEnd()
    one = [single(x[5], pa, ta) for _ in range(3)]
    eng = NominalEngine()
    alpha, p, n = x[:, 0], x[:, 1], x[:, 3]
    ambient_kw = {"ambient_pressure_bar": pa_rows, "ambient_temperature_k": ta_rows}
    extra = [
        eng.speed_rate_krpm_s(alpha, n, **ambient_kw),
        eng.equilibrium_pressure_bar(alpha, n, **ambient_kw),
        eng.throttle_air_kg_s(alpha, p, pa_rows, ta_rows),
        eng.net_power_kw(p, n, ambient_pressure_bar=pa_rows, ambient_temperature_k=ta_rows),
    ]
    digests = (_digest([static]), _digest(calls), _digest(one), _digest(extra))
    return [static, *calls, *one, *extra], digests


# --- (1) bit for bit at the nominal ambient --------------------------------------------------


def test_without_ambient_the_residuals_are_bit_for_bit_mains() -> None:
    values, digests = _digests()
    assert values[0][5].tolist() == MAIN_ROW5_STATIC
    assert values[3][5].tolist() == MAIN_ROW5_THIRD_CALL
    assert digests == MAIN_DIGESTS


@pytest.mark.parametrize(
    "ambient",
    [{"pressure": P0, "temperature": T0}, {"pressure": P0}, {"temperature": T0}],
    ids=["both", "pressure", "temperature"],
)
def test_at_the_engines_own_ambient_the_residuals_are_bit_for_bit_mains(
    ambient: dict[str, float],
) -> None:
    """Passed as per-row arrays (and as scalars to the single-row front end)."""
    assert _digests(**ambient)[1] == MAIN_DIGESTS


def test_rows_at_the_nominal_ambient_stay_bit_for_bit_in_a_mixed_batch() -> None:
    x = _inputs()
    pa = np.where(np.arange(len(x)) % 3 == 0, 0.8, P0)
    ta = np.where(np.arange(len(x)) % 3 == 0, 253.0, T0)
    plain, mixed = ResidualFrontEnd(), ResidualFrontEnd()
    for _ in range(3):
        expected = plain(x)
        got = mixed(x, pa, ta)
    nominal = pa == P0
    np.testing.assert_array_equal(got[nominal], expected[nominal])
    assert np.all(np.abs(got[~nominal] - expected[~nominal]).max(axis=-1) > 1e-3)


def test_ambient_must_be_a_scalar_or_one_value_per_row() -> None:
    x = _inputs()[:4]
    fe = ResidualFrontEnd()
    with pytest.raises(ValueError, match="shape"):
        fe(x, np.full(3, 0.9))
    with pytest.raises(ValueError, match="> 0"):
        fe.static_residuals(x, ambient_temperature_k=np.array([298.0, 0.0, 298.0, 298.0]))


# --- (2) accuracy of the cheap equilibrium off the engine's ambient ---------------------------


def test_equilibrium_pressure_off_nominal_ambient_against_the_bisection() -> None:
    """The docstring's figures: 0.70-1.05 bar x 240-320 K x 2-90 deg x 0.3-9 krpm."""
    eng = NominalEngine()
    alpha, n = np.meshgrid(np.arange(2.0, 90.01, 2.0), np.arange(0.3, 9.001, 0.2), indexing="ij")
    pa, ta = np.meshgrid(np.linspace(0.70, 1.05, 8), np.linspace(240.0, 320.0, 9), indexing="ij")
    shape = pa.shape + alpha.shape
    kw = {
        "ambient_pressure_bar": np.broadcast_to(pa[..., None, None], shape),
        "ambient_temperature_k": np.broadcast_to(ta[..., None, None], shape),
    }
    exact = eng.steady_pressure_bar(alpha, n, **kw)
    cheap = eng.equilibrium_pressure_bar(alpha, n, **kw)
    rel = np.abs(cheap / exact - 1.0)
    ratio = exact / kw["ambient_pressure_bar"]
    at_step = np.abs(ratio / eng.critical_pressure_ratio - 1.0) < 5e-4
    assert np.median(rel) < 1e-13
    assert rel[~at_step].max() < 3e-7
    assert rel.max() < 5e-5  # the two roots at beta2's step
    assert at_step.sum() < 1e-3 * rel.size


# --- (3) the simulator's engine at other ambient ---------------------------------------------

AMBIENTS = [(pa, ta) for pa in (0.75, 0.80, 0.91, 1.013) for ta in (253.0, 268.0, 298.0, 318.0)]


def _steady_sample(params: EngineParameters, throttle_deg: float, **fault: float) -> np.ndarray:
    s = model.steady_state(params, throttle_deg, **fault).state
    return np.array(
        [throttle_deg, s.manifold_pressure_bar, s.manifold_temperature_k, s.engine_speed_krpm]
    )


def _settled(fe: ResidualFrontEnd, x: np.ndarray, pa: float, ta: float) -> np.ndarray:
    out = fe(x, pa, ta)
    for _ in range(40):
        out = fe(x, pa, ta)
    return out


@pytest.mark.parametrize(("pa", "ta"), AMBIENTS)
def test_healthy_engine_at_other_ambient_has_zero_residuals(pa: float, ta: float) -> None:
    """At equilibrium the nominal engine is the simulator's eq. 1-3 (no manifold dynamics or
    torque delay matter there), so what is left is numerical: the simulator's Brent searches
    (xtol 1e-12), the cheap equilibrium (below 3e-7, see above) and the speed model's
    settling. Measured: 3e-9 at most; the bound 1e-7 leaves room. Without the ambient the
    same samples are up to 26 % (r_p), 11 % (r_T), 46 % (r_m) and 20 % (r_n) off."""
    params = EngineParameters(ambient_pressure_bar=pa, ambient_temperature_k=ta)
    rows = np.stack([_steady_sample(params, a) for a in ANGLES])
    r = _settled(ResidualFrontEnd(), rows, pa, ta)
    assert np.max(np.abs(r)) < 1e-7, r
    if (pa, ta) != (P0, T0):
        assert np.max(np.abs(_settled(ResidualFrontEnd(), rows, P0, T0))) > 0.01


@pytest.mark.parametrize(("pa", "ta"), [(0.75, 253.0), (0.80, 318.0), (0.91, 268.0)])
def test_faults_at_altitude_keep_their_sea_level_signatures(pa: float, ta: float) -> None:
    """A leak of l is r_m = l (eq. 4) and a fully closed EGR valve r_m = s, at any ambient."""
    params = EngineParameters(ambient_pressure_bar=pa, ambient_temperature_k=ta)
    leak = np.stack([_steady_sample(params, a, leak_fraction=0.1) for a in ANGLES])
    r = _settled(ResidualFrontEnd(), leak, pa, ta)
    np.testing.assert_allclose(r[:, 2], 0.10, atol=1e-6)
    assert np.all(r[:, 0] < -0.02) and np.all(r[:, 3] < -0.02)
    egr = np.stack([_steady_sample(params, a, egr_closed_fraction=1.0) for a in ANGLES])
    r = _settled(ResidualFrontEnd(), egr, pa, ta)
    np.testing.assert_allclose(r[:, 2], params.egr_share_of_inflow, atol=1e-6)
    t_mix = NominalEngine().mixing_temperature(ta)
    np.testing.assert_allclose(r[:, 1], ta / t_mix - 1.0, atol=1e-9)
