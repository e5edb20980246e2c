"""Fit the nominal engine to a real engine's healthy quasi-steady samples (pure: no I/O).

What is fitted, and from what (docs/commissioning.md):

- **Ambient pressure** p_a: the manifold pressure of the engine-off samples (key on, engine
  stopped, the manifold at barometric pressure), their median; without any, the setting's.
- **Temperature** (eq. 1-2 at equilibrium, T_mix = (T_a + e T_EGR) / (1 + e)): a car that logs
  no ambient temperature gives no way to separate T_a from the charge's heating, so one
  constant is fitted, the T_a that puts T_mix at the median intake temperature of the
  quasi-steady samples; the spread around it (heat soak, weather) is reported, not modelled.
- **The throttle's flow characteristic** over the throttle signal as logged: an effective
  area table (``throttle_table_deg`` / ``throttle_table_area``, in place of Hendricks'
  beta1(alpha) of the inflow term of eq. 1), breakpoints at the throttle levels the
  quasi-steady samples hold (the closed position is the first: no offset to guess), kept
  increasing (each value the previous one plus a positive step) and smooth in log area (a
  prior on the change of its slope), and one extrapolated breakpoint at full travel that
  follows Hendricks' shape from the last one covered.
- **Volumetric efficiency**: a correction factor on the paper's linear port-flow law
  (s_i p - y_i of the speed-density flow in eq. 1), a table over speed and pressure.

Without a mass air flow signal only the ratio of throttle flow to port flow is seen in the
manifold pressure (eq. 1 at equilibrium), so the volumetric efficiency table is held towards
1 (a prior of :data:`VE_PRIOR` per cell) and towards its neighbours (:data:`VE_SMOOTHNESS`):
it takes what depends on speed and pressure at a given throttle, the throttle table the rest.

The least-squares problem (``scipy.optimize.least_squares``, soft-L1 loss against the
quantised, polled samples' outliers) is the output error in the manifold pressure, relative:
for each sample the equilibrium of eq. 1 is approached by one Newton step from the measured
pressure, ``-f(p) / (f'(p) p)`` with f the inflow minus the port flow, which is the residual
``p / p_ss - 1`` to first order and costs two evaluations of the balance instead of a root
search per sample and iteration. The reported residuals use the exact equilibrium
(:meth:`NominalEngine.equilibrium_pressure_bar`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from dbc import throttle
from dbc.engine_tables import bilinear
from service.features.nominal_engine import NominalEngine

__all__ = [
    "THROTTLE_BREAKPOINTS",
    "VE_PRESSURE_BAR",
    "VE_SPEED_KRPM",
    "EngineFit",
    "fit_engine",
]

Array = NDArray[np.float64]

THROTTLE_BREAKPOINTS = 24
"""At most this many throttle table breakpoints covered by data."""
BREAKPOINT_SUPPORT = 5
"""Quasi-steady samples a throttle level needs to be a breakpoint."""
BREAKPOINT_SPACING = 0.1
"""Breakpoints at least this share of the opening apart (one count near closed)."""
AREA_SMOOTHNESS = 0.3
"""The prior spread of the change in log area slope from one throttle interval to the next:
keeps a breakpoint with few samples between its neighbours."""
THROTTLE_MIN_STEP_DEG = 0.35
"""No two breakpoints closer than one count of an 8-bit throttle percentage of 90 deg."""
VE_SPEED_KRPM = (0.6, 0.8, 1.0, 1.3, 1.6, 2.0, 2.5, 3.0, 4.0, 5.5)
VE_PRESSURE_BAR = (0.2, 0.3, 0.4, 0.55, 0.7, 0.85, 1.0)
VE_PRIOR = 0.15
"""The volumetric efficiency correction's prior spread around 1 (15 %)."""
VE_SMOOTHNESS = 0.05
"""Its prior difference between neighbouring cells (5 %)."""
PRESSURE_SCALE = 0.03
"""The soft-L1 loss's scale: a sample's pressure error beyond 3 % counts linearly."""
_RATIO_LIMIT = 0.97
"""Samples above this share of p_a seed no throttle area (beta2 -> 0 there)."""


@dataclass(frozen=True)
class EngineFit:
    """The fitted engine and how the fit went."""

    engine: NominalEngine
    samples: int
    cost: float
    iterations: int
    ambient_pressure_from: str


def fit_engine(
    base: NominalEngine, steady_x_raw: Array, engine_off_pressure_bar: Array
) -> EngineFit:
    """``base`` with its ambient, throttle table and volumetric efficiency fitted to the
    quasi-steady samples ``steady_x_raw`` (rows ``[alpha_deg, p_bar, T_k, n_krpm]``);
    ``engine_off_pressure_bar``: the manifold pressure of engine-off samples (barometric)."""
    x = np.asarray(steady_x_raw, dtype=np.float64)
    if len(x) < 50:
        raise ValueError(f"{len(x)} quasi-steady samples are too few to fit")
    alpha, p, temp, n = x[:, 0], x[:, 1], x[:, 2], x[:, 3]
    off = np.asarray(engine_off_pressure_bar, dtype=np.float64)
    off = off[np.isfinite(off)]
    if len(off) >= 3:
        p_a = float(np.median(off))
        origin = f"median manifold pressure of {len(off)} engine-off samples"
    else:
        p_a = max(base.ambient_pressure_bar, float(np.max(p)))
        origin = "the setting (no engine-off samples)"
    e = base.egr_per_air
    t_mix = float(np.median(temp))
    t_a = t_mix * (1.0 + e) - e * base.egr_temperature_k
    if not t_a > 150.0:
        raise ValueError(
            f"median intake temperature {t_mix:.1f} K cannot be the mixing temperature with "
            f"EGR at {base.egr_temperature_k:g} K ({base.egr_share_of_inflow:.3f} share)"
        )
    ambient = base.model_copy(update={"ambient_pressure_bar": p_a, "ambient_temperature_k": t_a})
    breakpoints = _throttle_breakpoints(alpha)
    seed = _seed_area(ambient, breakpoints, alpha, p, n)
    speeds = np.asarray(VE_SPEED_KRPM)
    pressures = np.asarray(VE_PRESSURE_BAR)
    cells = len(speeds) * len(pressures)
    theta0 = np.concatenate([_to_steps(seed), np.zeros(cells)])
    prior_weight = PRESSURE_SCALE / VE_PRIOR
    smooth_weight = PRESSURE_SCALE / VE_SMOOTHNESS
    area_weight = PRESSURE_SCALE / AREA_SMOOTHNESS
    flow_scale = ambient.throttle_flow_coefficient * p_a / math.sqrt(t_a) * (1.0 + e)
    port_scale = ambient.displacement_l * 1e-3 * 1000.0 / (120.0 * ambient.gas_constant * t_mix)
    beta2_p = throttle.pressure_ratio_coefficients(p / p_a, ambient.critical_pressure_ratio)
    h = 1e-5
    beta2_h = throttle.pressure_ratio_coefficients((p + h) / p_a, ambient.critical_pressure_ratio)

    def charge(q: Array, ve: Array) -> Array:
        linear = np.maximum(ambient.port_flow_slope * q - ambient.port_flow_offset_bar, 0.0)
        return linear * bilinear(speeds, pressures, ve, n, q)

    def residuals(theta: Array) -> Array:
        area = np.interp(alpha, breakpoints, _from_steps(theta[: len(breakpoints)]))
        ve = 1.0 + theta[len(breakpoints) :].reshape(len(speeds), len(pressures))
        f0 = flow_scale * area * beta2_p - port_scale * n * charge(p, ve)
        f1 = flow_scale * area * beta2_h - port_scale * n * charge(p + h, ve)
        slope = np.minimum((f1 - f0) / h, -1e-9)
        pressure_error = -f0 / slope / p
        c = ve - 1.0
        smooth = np.concatenate([np.diff(c, axis=0).ravel(), np.diff(c, axis=1).ravel()])
        log_area = np.log(_from_steps(theta[: len(breakpoints)]))
        bend: Array = np.diff(np.diff(log_area) / np.diff(breakpoints))
        return np.concatenate(
            [
                pressure_error,
                prior_weight * c.ravel(),
                smooth_weight * smooth,
                area_weight * bend,
            ]
        )

    solution = least_squares(
        residuals, theta0, loss="soft_l1", f_scale=PRESSURE_SCALE, x_scale=1.0, max_nfev=200
    )
    area = _from_steps(solution.x[: len(breakpoints)])
    ve = 1.0 + solution.x[len(breakpoints) :].reshape(len(speeds), len(pressures))
    table_deg, table_area = _with_full_travel(breakpoints, area)
    engine = ambient.model_copy(
        update={
            "throttle_table_deg": tuple(float(v) for v in table_deg),
            "throttle_table_area": tuple(float(v) for v in table_area),
            "volumetric_efficiency_speed_krpm": tuple(float(v) for v in speeds),
            "volumetric_efficiency_pressure_bar": tuple(float(v) for v in pressures),
            "volumetric_efficiency": tuple(tuple(float(v) for v in row) for row in ve),
        }
    )
    engine = NominalEngine.model_validate(engine.model_dump())  # checks the tables
    return EngineFit(engine, len(x), float(solution.cost), int(solution.nfev), origin)


def _throttle_breakpoints(alpha: Array) -> Array:
    """Breakpoints where the data are: the distinct throttle levels (the signal comes in
    counts) with at least :data:`BREAKPOINT_SUPPORT` samples, no closer to the previous
    breakpoint than one count or :data:`BREAKPOINT_SPACING` of the opening, and the highest
    level; at most :data:`THROTTLE_BREAKPOINTS`."""
    levels, counts = np.unique(np.round(alpha, 3), return_counts=True)
    closed = float(levels[0])
    points = [closed]
    for level, count in zip(levels[1:], counts[1:], strict=True):
        spacing = max(THROTTLE_MIN_STEP_DEG, BREAKPOINT_SPACING * (level - closed))
        if count >= BREAKPOINT_SUPPORT and level - points[-1] >= spacing:
            points.append(float(level))
    top = float(levels[-1])
    if top - points[-1] >= THROTTLE_MIN_STEP_DEG:
        points.append(top)
    if len(points) < 2:
        points.append(closed + THROTTLE_MIN_STEP_DEG)
    while len(points) > THROTTLE_BREAKPOINTS:  # drop the inner point of the closest pair
        gaps = np.diff(points)
        k = int(np.argmin(gaps[1:])) + 1 if len(gaps) > 1 else 1
        del points[k]
    return np.asarray(points)


def _seed_area(
    engine: NominalEngine, breakpoints: Array, alpha: Array, p: Array, n: Array
) -> Array:
    """The area each sample needs for eq. 1's balance (no correction), median per breakpoint,
    made increasing: the starting point of the fit."""
    p_a = engine.ambient_pressure_bar
    usable = p / p_a < _RATIO_LIMIT
    port = engine.port_flow_kg_s(p, engine.mixing_temperature_k, n)
    unit = engine.throttle_air_kg_s(alpha, p) / engine.throttle_area(alpha)
    needed = port / (1.0 + engine.egr_per_air) / np.maximum(unit, 1e-12)
    nearest = np.abs(alpha[:, None] - breakpoints[None, :]).argmin(axis=1)
    seed = np.empty(len(breakpoints))
    fallback = float(np.median(needed[usable])) if np.any(usable) else 0.05
    for k in range(len(breakpoints)):
        chosen = needed[usable & (nearest == k)]
        seed[k] = float(np.median(chosen)) if len(chosen) else math.nan
    seed = np.where(np.isfinite(seed), seed, fallback)
    seed = np.maximum.accumulate(np.maximum(seed, 1e-4))
    return seed + 1e-4 * np.arange(len(seed))


def _to_steps(area: Array) -> Array:
    steps = np.diff(area, prepend=0.0)
    return np.log(np.maximum(steps, 1e-6))


def _from_steps(theta: Array) -> Array:
    return np.cumsum(np.exp(theta))


def _with_full_travel(breakpoints: Array, area: Array) -> tuple[Array, Array]:
    """The table with a last breakpoint at 90 deg, Hendricks' beta1 shape (the closed
    position at the first breakpoint) scaled to the last covered value."""
    last = float(breakpoints[-1])
    if last >= 89.0:
        return breakpoints, area
    closed = float(breakpoints[0]) - 1.0  # beta1 is not 0 at the closed signal: leakage
    shape_last = throttle.angle_coefficient(last - closed)
    shape_full = throttle.angle_coefficient(90.0 - closed)
    full = area[-1] * max(shape_full / shape_last, 1.0)
    return np.append(breakpoints, 90.0), np.append(area, full)
