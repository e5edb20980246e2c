"""The service's own nominal engine: what the air path *should* do, from the measured signals.

The diagnosis front end (``service.features.residuals``) compares the measurements with this
model. It is the quasi-static part of the paper's mean value model (Sec. 2), evaluated on
numpy arrays (one element per engine, so that training and benchmarks run many engines at
once through the same code the service runs with one):

- the manifold's mass balance of eq. 1 at equilibrium: throttle flow plus healthy EGR equals
  the speed-density port flow, solved for the manifold pressure (tabulated once over throttle
  angle and speed, then interpolated: the ECU-style map keeps each sample cheap);
- the steady manifold temperature of eq. 1-2: the mixing temperature of air and EGR;
- the crankshaft's power balance of eq. 3, with the manifold at its equilibrium (its filling
  takes milliseconds, the speed seconds) and no torque delay.

Ambient pressure p_a and temperature T_a enter the throttle flow (p_a/sqrt(T_a) and the ratio
p/p_a), the mixing temperature (T_a) and the pumping loss of eq. 3 (p_a - p). They are the
engine's fields by default; every method that uses them also takes them per sample (or per
engine row) as the keyword arguments ``ambient_pressure_bar`` / ``ambient_temperature_k``, for
an engine driven at altitude or in other weather. Omitted, or equal to the fields, the result
is bit for bit the one at the fields' values (the sea-level residuals the shipped model was
trained on).

It is deliberately *not* the simulator's model: no manifold dynamics, no torque delay, no
fault terms, and the parameters are the service's settings (a user describes their engine;
the defaults are the nominal engine of docs/engine-model.md). The plant the service watches
differs from it by production spread, ageing and structure; the front end's baseline trims
(``service.features.baseline``) absorb what remains.

Field names and units are those of ``engine-sim run --engine FILE`` so that one JSON file can
describe the simulated engine and the service's nominal engine alike.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field, model_validator

from dbc import engine_tables, throttle
from dbc.engine_tables import TABLE_FIELDS

__all__ = ["CALIBRATION_FIELDS", "NominalEngine", "PressureMap"]

Array = NDArray[np.float64]
Ambient = float | Array
"""An ambient value: the engine's own field (a float) or one value per sample or engine row."""

_ETA_LAMBDA_STOICHIOMETRIC = -1.299 + 3.599 - 1.332  # lambda = 1, as the paper's engine

CALIBRATION_FIELDS = TABLE_FIELDS
"""The optional tables of a calibrated engine (``fdi-service calibrate``): the same fields
as the simulator's ``EngineParameters`` has (:mod:`dbc.engine_tables`), so that a calibrated
``nominal_engine`` table is an ``engine-sim run --engine`` file."""

AMBIENT_NEWTON_STEPS = 2
"""Newton steps after the map's similarity guess where the ambient is not the engine's own."""


class NominalEngine(BaseModel):
    """Parameters of the service's nominal engine (defaults: docs/engine-model.md)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    displacement_l: float = Field(default=1.275, gt=0)
    ambient_pressure_bar: float = Field(default=1.013, gt=0)
    ambient_temperature_k: float = Field(default=298.0, gt=0)
    gas_constant: float = Field(default=287e-5, gt=0)
    throttle_flow_coefficient: float = Field(default=3.3, gt=0)
    throttle_leakage_kg_s: float = Field(default=0.0, ge=0)
    critical_pressure_ratio: float = Field(default=0.4125, gt=0, lt=1)
    port_flow_slope: float = Field(default=0.961, gt=0)
    port_flow_offset_bar: float = Field(default=0.07, ge=0)
    egr_share_of_inflow: float = Field(default=1.0 / 6.0, ge=0, lt=1)
    egr_temperature_k: float = Field(default=500.0, gt=0)
    fuel_heating_value_kj_kg: float = Field(default=43_000.0, gt=0)
    stoichiometric_air_fuel_ratio: float = Field(default=14.7, gt=0)
    inertia_kg_m2: float = Field(default=0.42, gt=0)
    load_coefficient_kw_krpm3: float = Field(default=0.236, ge=0)

    # --- optional calibration tables (``fdi-service calibrate``, docs/commissioning.md) ---
    # Absent (None), the laws above hold and every result is bit for bit the paper's.
    throttle_table_deg: tuple[float, ...] | None = None
    """Breakpoints of the throttle signal as logged, in the classifier's degrees (a sensor
    percentage times ``throttle_full_travel_deg``/100), increasing."""
    throttle_table_area: tuple[float, ...] | None = None
    """The throttle's effective flow area at each breakpoint, in place of Hendricks'
    beta1(alpha) (linear in between, the edge values held outside)."""
    volumetric_efficiency_speed_krpm: tuple[float, ...] | None = None
    volumetric_efficiency_pressure_bar: tuple[float, ...] | None = None
    volumetric_efficiency: tuple[tuple[float, ...], ...] | None = None
    """A correction factor on the linear port-flow law (s_i p - y_i), one row per speed
    breakpoint and one column per pressure breakpoint, bilinear in between, edges held: the
    volumetric efficiency map a production ECU carries, relative to the paper's law."""

    @model_validator(mode="after")
    def _check_tables(self) -> NominalEngine:
        engine_tables.check_tables(self)
        return self

    def throttle_area(self, throttle_deg: ArrayLike) -> Array:
        """The throttle's effective area: the table's, else Hendricks' beta1(alpha)."""
        area = engine_tables.throttle_area(self, throttle_deg)
        return throttle.angle_coefficients(throttle_deg) if area is None else area

    def volumetric_correction(
        self, engine_speed_krpm: ArrayLike, manifold_pressure_bar: ArrayLike
    ) -> Array | None:
        """The volumetric efficiency table's factor (bilinear, edges held); None without one."""
        return engine_tables.volumetric_correction(self, engine_speed_krpm, manifold_pressure_bar)

    # --- the manifold ---

    @property
    def egr_per_air(self) -> float:
        """Healthy EGR flow per unit of throttle air: a share s of the inflow is s/(1-s)."""
        return self.egr_share_of_inflow / (1.0 - self.egr_share_of_inflow)

    def ambient(
        self,
        ambient_pressure_bar: ArrayLike | None = None,
        ambient_temperature_k: ArrayLike | None = None,
    ) -> tuple[Ambient, Ambient]:
        """(p_a, T_a): the arguments as float64 arrays, the engine's fields where omitted."""
        p_a = (
            self.ambient_pressure_bar
            if ambient_pressure_bar is None
            else np.asarray(ambient_pressure_bar, dtype=np.float64)
        )
        t_a = (
            self.ambient_temperature_k
            if ambient_temperature_k is None
            else np.asarray(ambient_temperature_k, dtype=np.float64)
        )
        return p_a, t_a

    @property
    def mixing_temperature_k(self) -> float:
        """Steady T_i of eq. 1-2 for the healthy engine: air and EGR mixed."""
        return float(self.mixing_temperature(None))

    def mixing_temperature(self, ambient_temperature_k: ArrayLike | None = None) -> Ambient:
        """Steady T_i of eq. 1-2 at equilibrium, (T_a + e T_EGR) / (1 + e), for the healthy
        engine at the ambient temperature ``T_a`` (default: the engine's field)."""
        _, t_a = self.ambient(None, ambient_temperature_k)
        egr = self.egr_per_air
        return (t_a + egr * self.egr_temperature_k) / (1.0 + egr)

    def throttle_air_kg_s(
        self,
        throttle_deg: ArrayLike,
        manifold_pressure_bar: ArrayLike,
        ambient_pressure_bar: ArrayLike | None = None,
        ambient_temperature_k: ArrayLike | None = None,
    ) -> Array:
        """Air past the throttle (:mod:`dbc.throttle`): m_at1 p_a/sqrt(T_a) beta1 beta2(p/p_a)
        + m_at0 (the inflow term of eq. 1), at the given ambient (default: the fields)."""
        p_a, t_a = self.ambient(ambient_pressure_bar, ambient_temperature_k)
        beta1 = self.throttle_area(throttle_deg)
        ratio = np.asarray(manifold_pressure_bar, dtype=np.float64) / p_a
        beta2 = throttle.pressure_ratio_coefficients(ratio, self.critical_pressure_ratio)
        scale = self.throttle_flow_coefficient * p_a
        return scale / np.sqrt(t_a) * beta1 * beta2 + self.throttle_leakage_kg_s

    def port_flow_kg_s(
        self,
        manifold_pressure_bar: ArrayLike,
        manifold_temperature_k: ArrayLike,
        engine_speed_krpm: ArrayLike,
    ) -> Array:
        """Speed-density flow into the cylinders: V_d n 1000/(120 R T_i) (s_i p_i - y_i),
        times the volumetric efficiency table's factor where there is one."""
        p = np.asarray(manifold_pressure_bar, dtype=np.float64)
        charge = np.maximum(self.port_flow_slope * p - self.port_flow_offset_bar, 0.0)
        n = np.maximum(np.asarray(engine_speed_krpm, dtype=np.float64), 0.0)
        correction = self.volumetric_correction(n, p)
        if correction is not None:
            charge = charge * correction
        temp = np.asarray(manifold_temperature_k, dtype=np.float64)
        return self.displacement_l * 1e-3 * n * 1000.0 / (120.0 * self.gas_constant * temp) * charge

    def _imbalance(
        self,
        throttle_deg: Array,
        p: Array,
        n: Array,
        p_a: Ambient | None = None,
        t_a: Ambient | None = None,
    ) -> Array:
        """Inflow minus port flow of eq. 1 at equilibrium (healthy EGR, T_i = T_mix)."""
        inflow = self.throttle_air_kg_s(throttle_deg, p, p_a, t_a) * (1.0 + self.egr_per_air)
        return inflow - self.port_flow_kg_s(p, self.mixing_temperature(t_a), n)

    def steady_pressure_bar(
        self,
        throttle_deg: ArrayLike,
        engine_speed_krpm: ArrayLike,
        *,
        ambient_pressure_bar: ArrayLike | None = None,
        ambient_temperature_k: ArrayLike | None = None,
    ) -> Array:
        """p_i closing the healthy mass balance (eq. 1 at equilibrium), by bisection.

        Inflow falls and port flow rises with p, so the root between the port flow's zero
        and ambient pressure is unique (but for beta2's 1e-4 step at the critical ratio, see
        :meth:`equilibrium_pressure_bar`).
        """
        p_a, t_a = self.ambient(ambient_pressure_bar, ambient_temperature_k)
        alpha = np.asarray(throttle_deg, dtype=np.float64)
        n = np.asarray(engine_speed_krpm, dtype=np.float64)
        shape = np.broadcast(alpha, n, p_a, t_a).shape
        low = np.full(shape, self.port_flow_offset_bar / self.port_flow_slope)
        high = np.broadcast_to(p_a, shape).astype(np.float64)
        for _ in range(48):  # the bracket shrinks below 1e-14 bar
            mid = 0.5 * (low + high)
            above = self._imbalance(alpha, mid, n, p_a, t_a) < 0.0  # too much port flow
            high = np.where(above, mid, high)
            low = np.where(above, low, mid)
        return 0.5 * (low + high)

    @property
    def pressure_map(self) -> PressureMap:
        """The steady pressure tabulated over the engine's range (built once per parameter
        set, on first use: about 0.5 s)."""
        return _pressure_map(self)

    # --- the crankshaft (eq. 3) ---

    @property
    def inertia_kw_s_krpm2(self) -> float:
        """I of eq. 3 with P in kW and n in krpm: J (pi/30)^2 1000."""
        return self.inertia_kg_m2 * (math.pi / 30.0) ** 2 * 1000.0

    def net_power_kw(
        self,
        manifold_pressure_bar: ArrayLike,
        engine_speed_krpm: ArrayLike,
        load_factor: float = 1.0,
        *,
        ambient_pressure_bar: ArrayLike | None = None,
        ambient_temperature_k: ArrayLike | None = None,
        fuel_kg_s: ArrayLike | None = None,
    ) -> Array:
        """H_u eta_i m_f - (P_f + P_p + P_b) of eq. 3 at the nominal load, no torque delay.

        Ambient enters through the charge's temperature (T_mix of eq. 1-2 in the port flow,
        hence the fuel) and the pumping loss P_p = V_d (p_a - p_i) n / 1.2. ``fuel_kg_s``:
        the fuel flow m_f where it is not the healthy engine's (a fault's, for the fault
        signatures of ``service.features.fault_signatures``).
        """
        p_a, t_a = self.ambient(ambient_pressure_bar, ambient_temperature_k)
        p = np.asarray(manifold_pressure_bar, dtype=np.float64)
        n = np.asarray(engine_speed_krpm, dtype=np.float64)
        if fuel_kg_s is None:
            port = self.port_flow_kg_s(p, self.mixing_temperature(t_a), n)
            fuel = port / (1.0 + self.egr_per_air) / self.stoichiometric_air_fuel_ratio
        else:
            fuel = np.asarray(fuel_kg_s, dtype=np.float64)
        n_eff = np.maximum(n, 0.05)
        # Hendricks' eta_n eta_p eta_lambda, with eta_lambda(1) = -1.299 + 3.599 - 1.332.
        eta_p = 0.9301 + 0.2154 * p - 0.1657 * p * p
        eta = 0.558 * (1.0 - 0.392 * n_eff**-0.36) * eta_p * _ETA_LAMBDA_STOICHIOMETRIC
        v_l = self.displacement_l
        friction = n * (1.673 + 0.272 * n + 0.0135 * n * n) * v_l / 1.27
        pumping = v_l * (p_a - p) * n / 1.2
        load = load_factor * self.load_coefficient_kw_krpm3 * n**3
        return self.fuel_heating_value_kj_kg * eta * fuel - friction - pumping - load

    def equilibrium_pressure_bar(
        self,
        throttle_deg: ArrayLike,
        engine_speed_krpm: ArrayLike,
        *,
        ambient_pressure_bar: ArrayLike | None = None,
        ambient_temperature_k: ArrayLike | None = None,
    ) -> Array:
        """:meth:`steady_pressure_bar` at a fraction of the cost: the map's value, refined by
        one secant step on the mass balance (relative error below 1e-8 inside the map).

        At another ambient (p_a, T_a) the map, tabulated at the engine's own (p_a0, T_a0), is
        entered by similarity. Eq. 1 at equilibrium reads, with p_r = p / p_a and
        g(T_a) = sqrt(T_a) / T_mix(T_a),
        (1 + e) m_at1 beta1 beta2(p_r) = V_d n / (120 R) g(T_a) (s_i p_r - y_i / p_a):
        without the port flow's offset y_i it holds the same p_r at the speed n g / g0, so
        the guess is p_a / p_a0 times the map at that speed. Where the throttle is choked the
        inflow does not depend on p and s_i p - y_i scales with (p_a / p_a0) (g0 / g) at the
        same speed, exactly. The guess gets the same secant step as at sea level, then
        :data:`AMBIENT_NEWTON_STEPS` Newton steps on the exact balance (the offset y_i / p_a
        is what the similarity misses, a few % of p at 0.7 bar).

        Measured against the bisection (:meth:`steady_pressure_bar`) over p_a 0.70-1.05 bar,
        T_a 240-320 K, 2-90 deg and 0.3-9 krpm (``tests/service/test_ambient_residuals.py``):
        median 3e-15, below 3e-7 everywhere (the largest at the kink where the sqrt law meets
        its linear band, p/p_a = 0.995), except within 5e-4 of the critical pressure ratio:
        there beta2's rounded normalisation (0.7404) leaves a 1e-4 step in the throttle flow,
        the balance has two roots 4.5e-5 apart and this method may take either (2 % noise on
        p is 400 times larger). The cost is about 2.3 times the sea-level path's. At the
        engine's own ambient, or with it omitted, the result is bit for bit the sea-level
        one (no Newton steps are taken there).
        """
        p_a, t_a = self.ambient(ambient_pressure_bar, ambient_temperature_k)
        alpha = np.asarray(throttle_deg, dtype=np.float64)
        n = np.asarray(engine_speed_krpm, dtype=np.float64)
        # Exactly 1.0 (the same operations on the same numbers) at the engine's own ambient.
        speed_scale = self._similarity(t_a) / self._similarity(self.ambient_temperature_k)
        p = self.pressure_map(alpha, n * speed_scale) * (p_a / self.ambient_pressure_bar)
        off = (np.asarray(p_a) != self.ambient_pressure_bar) | (
            np.asarray(t_a) != self.ambient_temperature_k
        )
        if np.any(off):
            # Choked (p_r below the critical ratio) the inflow does not depend on p, and
            # s_i p - y_i scales with p_a T_mix/sqrt(T_a) at the same speed: exact there,
            # and never below the port flow's zero, where the balance has no slope.
            floor = self.port_flow_offset_bar / self.port_flow_slope
            tabulated = self.pressure_map(alpha, n)
            choked = floor + (tabulated - floor) * (p_a / self.ambient_pressure_bar) / speed_scale
            use_choked = off & (choked < self.critical_pressure_ratio * p_a)
            p = np.where(use_choked, choked, p)
        p = p - self._newton_step(alpha, p, n, p_a, t_a, limit=0.01)
        if not np.any(off):
            return p
        refined = p
        for _ in range(AMBIENT_NEWTON_STEPS):
            refined = refined - self._newton_step(alpha, refined, n, p_a, t_a, limit=0.05)
        return np.where(off, refined, p)

    def _similarity(self, t_a: Ambient) -> Ambient:
        """sqrt(T_a) / T_mix(T_a): how ambient temperature scales throttle against port flow."""
        return np.sqrt(t_a) / self.mixing_temperature(t_a)

    def _newton_step(
        self, alpha: Array, p: Array, n: Array, p_a: Ambient, t_a: Ambient, limit: float
    ) -> Array:
        """f/f' of the mass balance at p (forward difference), 0 where f' >= 0, clipped."""
        h = 1e-6
        f0 = self._imbalance(alpha, p, n, p_a, t_a)
        slope = (self._imbalance(alpha, p + h, n, p_a, t_a) - f0) / h
        step = np.where(slope < 0.0, f0 / np.where(slope < 0.0, slope, -1.0), 0.0)
        return np.clip(step, -limit, limit)

    def speed_rate_krpm_s(
        self,
        throttle_deg: ArrayLike,
        engine_speed_krpm: ArrayLike,
        *,
        ambient_pressure_bar: ArrayLike | None = None,
        ambient_temperature_k: ArrayLike | None = None,
    ) -> Array:
        """dn/dt of eq. 3 with the manifold at its equilibrium for the throttle, speed and
        ambient."""
        n = np.asarray(engine_speed_krpm, dtype=np.float64)
        p_a, t_a = ambient_pressure_bar, ambient_temperature_k
        p = self.equilibrium_pressure_bar(
            throttle_deg, n, ambient_pressure_bar=p_a, ambient_temperature_k=t_a
        )
        power = self.net_power_kw(p, n, ambient_pressure_bar=p_a, ambient_temperature_k=t_a)
        return power / (self.inertia_kw_s_krpm2 * np.maximum(n, 0.05))


@functools.lru_cache(maxsize=16)
def _pressure_map(engine: NominalEngine) -> PressureMap:
    return PressureMap.build(engine)


class PressureMap:
    """Steady manifold pressure over a (throttle, speed) grid, bilinear in between.

    0.25 deg by 0.025 krpm: the interpolation error is below 1.2e-4 of the value inside the
    range (:meth:`NominalEngine.equilibrium_pressure_bar` refines it). Outside the range the
    edge values hold (such
    inputs are unlike anything trained and come out as unknown anyway).
    """

    THROTTLE_DEG = (2.0, 90.0, 0.25)
    SPEED_KRPM = (0.3, 9.0, 0.025)

    def __init__(self, throttle_deg: Array, speed_krpm: Array, pressure_bar: Array) -> None:
        self.throttle_deg = throttle_deg
        self.speed_krpm = speed_krpm
        self.pressure_bar = pressure_bar

    @classmethod
    def build(cls, engine: NominalEngine) -> PressureMap:
        alpha = np.arange(cls.THROTTLE_DEG[0], cls.THROTTLE_DEG[1] + 1e-9, cls.THROTTLE_DEG[2])
        n = np.arange(cls.SPEED_KRPM[0], cls.SPEED_KRPM[1] + 1e-9, cls.SPEED_KRPM[2])
        grid = engine.steady_pressure_bar(alpha[:, None], n[None, :])
        return cls(alpha, n, grid)

    def __call__(self, throttle_deg: ArrayLike, engine_speed_krpm: ArrayLike) -> Array:
        a0, _, da = self.THROTTLE_DEG
        n0, _, dn = self.SPEED_KRPM
        fa = (np.asarray(throttle_deg, dtype=np.float64) - a0) / da
        fn = (np.asarray(engine_speed_krpm, dtype=np.float64) - n0) / dn
        fa = np.clip(fa, 0.0, len(self.throttle_deg) - 1.000001)
        fn = np.clip(fn, 0.0, len(self.speed_krpm) - 1.000001)
        i = fa.astype(np.intp)
        j = fn.astype(np.intp)
        u = fa - i
        v = fn - j
        g = self.pressure_bar
        return (
            g[i, j] * (1 - u) * (1 - v)
            + g[i + 1, j] * u * (1 - v)
            + g[i, j + 1] * (1 - u) * v
            + g[i + 1, j + 1] * u * v
        )
