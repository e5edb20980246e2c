"""The mean value engine model of the paper, Sec. 2 (eq. 1-4): pure physics, no I/O.

States: manifold pressure p_i [bar], manifold temperature T_i [K] (adiabatic manifold,
eq. 1-2, with the leak of eq. 4) and crankshaft speed n [krpm] (eq. 3). Sub-models follow the
generic MVEM of Hendricks et al. (the paper's [22]): throttle flow, speed-density port flow,
indicated efficiency, friction, pumping and load power. EGR is 1/6 of the total manifold
inflow when healthy; a stuck valve passes (1 - fraction closed) of that. lambda = 1 with ideal
fuelling (no fuel film, see docs/engine-model.md). Everything is scalar float arithmetic so a
fixed-step integrator can call it cheaply.

Ambient pressure p_a and temperature T_a are the engine's ``ambient_pressure_bar`` /
``ambient_temperature_k`` unless a call gives them (``ambient_pressure_bar=``,
``ambient_temperature_k=``: the ambient of that instant, for a run whose ambient follows a
profile). They enter the throttle flow of eq. 1 (p_a / sqrt(T_a) and the pressure ratio
p_i / p_a), the enthalpy the fresh air brings in eq. 1-2 (m_at T_a, hence the mixing
temperature), the pumping loss of eq. 3 ((p_a - p_i) V_d) and the steady-state solver (p_i
below p_a). Given as the engine's own values, every result is bit for bit what it is without.

Two faults outside Table 1 act here too (issue 21; docs/engine-model.md has the table of which
fault enters which equation): ``egr_open_factor`` (the EGR valve stuck open, its flow that
factor >= 1 of the nominal: eq. 1-2, the mixing temperature and the fuel's fresh-air share) and
``air_filter_drop`` (a clogged air filter: the throttle's upstream pressure is p_a (1 - d), in
both the p_a / sqrt(T_a) density and the pressure ratio of the throttle flow; the pumping loss
keeps the exhaust at p_a). At their healthy values (1.0, 0.0) the arithmetic is unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from scipy.optimize import brentq

from dbc import engine_tables
from dbc.throttle import angle_coefficient as throttle_angle_coefficient
from dbc.throttle import pressure_ratio_coefficient
from simulator.params import EngineParameters

__all__ = [
    "AirPathState",
    "Flows",
    "Derivatives",
    "SteadyState",
    "throttle_angle_coefficient",
    "pressure_ratio_coefficient",
    "throttle_flow_kg_s",
    "throttle_area",
    "port_flow_kg_s",
    "healthy_egr_ratio",
    "egr_flow_kg_s",
    "leak_flow_kg_s",
    "fuel_flow_kg_s",
    "indicated_efficiency",
    "friction_power_kw",
    "pumping_power_kw",
    "load_power_kw",
    "torque_delay_s",
    "mixing_temperature_k",
    "ambient_or_engine",
    "throttle_upstream_bar",
    "flows",
    "derivatives",
    "steady_state",
    "steady_throttle_for_speed",
]


@dataclass(frozen=True, slots=True)
class AirPathState:
    """The model's three states."""

    manifold_pressure_bar: float
    manifold_temperature_k: float
    engine_speed_krpm: float


@dataclass(frozen=True, slots=True)
class Flows:
    """Mass flows [kg/s] at one instant, and the fresh-air fraction of the manifold gas."""

    throttle_kg_s: float
    egr_kg_s: float
    leak_kg_s: float
    port_kg_s: float
    fresh_air_fraction: float

    @property
    def inflow_kg_s(self) -> float:
        return self.throttle_kg_s + self.egr_kg_s


@dataclass(frozen=True, slots=True)
class Derivatives:
    manifold_pressure_bar_s: float
    manifold_temperature_k_s: float
    engine_speed_krpm_s: float


@dataclass(frozen=True, slots=True)
class SteadyState:
    """An equilibrium of eq. 1-3 and the flows and inputs that hold it."""

    state: AirPathState
    throttle_deg: float
    flows: Flows


def ambient_or_engine(
    params: EngineParameters,
    ambient_pressure_bar: float | None,
    ambient_temperature_k: float | None,
) -> tuple[float, float]:
    """(p_a [bar], T_a [K]): the ones given, else the engine's own parameters."""
    return (
        params.ambient_pressure_bar if ambient_pressure_bar is None else ambient_pressure_bar,
        params.ambient_temperature_k if ambient_temperature_k is None else ambient_temperature_k,
    )


def throttle_upstream_bar(ambient_pressure_bar: float, air_filter_drop: float) -> float:
    """The pressure before the throttle plate: p_a, or p_a (1 - d) behind a clogged filter.

    A fixed fractional drop d (the filter's loss at the operating point it is sized at); a
    real filter's loss grows with the square of the flow, which this form leaves out
    (docs/engine-model.md).
    """
    if air_filter_drop == 0.0:
        return ambient_pressure_bar
    return ambient_pressure_bar * (1.0 - air_filter_drop)


def throttle_flow_kg_s(
    params: EngineParameters,
    throttle_deg: float,
    manifold_pressure_bar: float,
    *,
    ambient_pressure_bar: float | None = None,
    ambient_temperature_k: float | None = None,
) -> float:
    """Air mass flow past the throttle plate (Hendricks): m_at1 p_a/sqrt(T_a) b1 b2 + m_at0.

    The inflow m_at of eq. 1: the ambient density upstream of the plate (p_a / sqrt(T_a)) and
    the pressure ratio p_i / p_a across it (beta2) set it.
    """
    pa, ta = ambient_or_engine(params, ambient_pressure_bar, ambient_temperature_k)
    ratio = manifold_pressure_bar / pa
    return (
        params.throttle_flow_coefficient
        * pa
        / math.sqrt(ta)
        * throttle_area(params, throttle_deg)
        * pressure_ratio_coefficient(ratio, params.critical_pressure_ratio)
        + params.throttle_leakage_kg_s
    )


def throttle_area(params: EngineParameters, throttle_deg: float) -> float:
    """beta1(alpha) of the throttle flow (Hendricks), or the calibrated engine's effective-area
    table at the throttle signal (:mod:`dbc.engine_tables`, docs/commissioning.md)."""
    if params.throttle_table_deg is None:
        return throttle_angle_coefficient(throttle_deg)
    return float(engine_tables.throttle_area(params, throttle_deg))  # type: ignore[arg-type]


def port_flow_kg_s(
    params: EngineParameters,
    manifold_pressure_bar: float,
    manifold_temperature_k: float,
    engine_speed_krpm: float,
) -> float:
    """Speed-density port flow: V_d n 1000 / (120 R T_i) * (s_i p_i - y_i), never negative,
    times the calibrated engine's volumetric efficiency correction where it has one."""
    charge_bar = max(
        params.port_flow_slope * manifold_pressure_bar - params.port_flow_offset_bar, 0.0
    )
    if params.volumetric_efficiency is not None:
        charge_bar *= float(
            engine_tables.volumetric_correction(  # type: ignore[arg-type]
                params, max(engine_speed_krpm, 0.0), manifold_pressure_bar
            )
        )
    return (
        params.displacement_m3
        * max(engine_speed_krpm, 0.0)
        * 1000.0
        / (120.0 * params.gas_constant * manifold_temperature_k)
        * charge_bar
    )


def healthy_egr_ratio(params: EngineParameters) -> float:
    """EGR / throttle flow when healthy: a share s of the total inflow is s / (1 - s) of air."""
    share = params.egr_share_of_inflow
    return share / (1.0 - share)


def egr_flow_kg_s(
    params: EngineParameters,
    throttle_kg_s: float,
    egr_closed_fraction: float = 0.0,
    egr_open_factor: float = 1.0,
) -> float:
    """EGR flow (Sec. 2.2.1/2.2.3): 1/6 of the inflow, times (1 - fraction closed) when stuck
    closed, times the factor (>= 1) when stuck open (issue 21)."""
    return throttle_kg_s * healthy_egr_ratio(params) * (1.0 - egr_closed_fraction) * egr_open_factor


def leak_flow_kg_s(inflow_kg_s: float, leak_fraction: float = 0.0) -> float:
    """The leak Delta_l of eq. 4: a fraction of the total manifold inflow, leaving at T_i."""
    return leak_fraction * inflow_kg_s


def fuel_flow_kg_s(params: EngineParameters, flows: Flows) -> float:
    """Ideal lambda fuelling of the fresh air the ports take in (no fuel film)."""
    fresh_air = flows.port_kg_s * flows.fresh_air_fraction
    return fresh_air / (params.stoichiometric_air_fuel_ratio * params.air_fuel_lambda)


def indicated_efficiency(
    manifold_pressure_bar: float, engine_speed_krpm: float, air_fuel_lambda: float = 1.0
) -> float:
    """eta_i = eta_n eta_p eta_lambda (Hendricks' regressions; n in krpm, p_i in bar)."""
    n = max(engine_speed_krpm, 0.05)
    p = manifold_pressure_bar
    eta_n = 0.558 * (1.0 - 0.392 * n**-0.36)
    eta_p = 0.9301 + 0.2154 * p - 0.1657 * p * p
    lam = min(air_fuel_lambda, 1.0)
    eta_lambda = -1.299 + 3.599 * lam - 1.332 * lam * lam
    return eta_n * eta_p * eta_lambda


def friction_power_kw(params: EngineParameters, engine_speed_krpm: float) -> float:
    """P_f = n (1.673 + 0.272 n + 0.0135 n^2) V_d[L] / 1.27 [kW] (form used with [22])."""
    n = engine_speed_krpm
    return n * (1.673 + 0.272 * n + 0.0135 * n * n) * params.displacement_l / 1.27


def pumping_power_kw(
    params: EngineParameters,
    manifold_pressure_bar: float,
    engine_speed_krpm: float,
    *,
    ambient_pressure_bar: float | None = None,
) -> float:
    """P_p of eq. 3: the pumping loop's work, (p_a - p_i) V_d per two revolutions [kW].

    V_d[L] 1e-3 * dp[bar] 1e5 * n[krpm] 1000/120 / 1000 = V_d dp n / 1.2; an exhaust back
    pressure of p_a (the ambient, at altitude lower) is assumed.
    """
    pa = params.ambient_pressure_bar if ambient_pressure_bar is None else ambient_pressure_bar
    return params.displacement_l * (pa - manifold_pressure_bar) * engine_speed_krpm / 1.2


def load_power_kw(
    params: EngineParameters, engine_speed_krpm: float, load_factor: float = 1.0
) -> float:
    """P_b = load_factor k_b n^3 [kW] (a fan-/road-like load; load_factor is the profile)."""
    return load_factor * params.load_coefficient_kw_krpm3 * engine_speed_krpm**3


def torque_delay_s(params: EngineParameters, engine_speed_krpm: float) -> float:
    """Injection-torque delay Delta_tau_d of eq. 3: a fixed number of crank revolutions."""
    return 60.0 * params.torque_delay_revolutions / (1000.0 * max(engine_speed_krpm, 0.3))


def mixing_temperature_k(
    params: EngineParameters,
    egr_closed_fraction: float = 0.0,
    *,
    ambient_temperature_k: float | None = None,
    egr_open_factor: float = 1.0,
) -> float:
    """Steady T_i: the inflows' mixing temperature (what eq. 1-2 give at equilibrium).

    The fresh air enters at the ambient T_a (m_at T_a of eq. 1, kappa T_a of eq. 2), the EGR
    at T_EGR: (T_a + e T_EGR) / (1 + e) with e the EGR per air.
    """
    ta = params.ambient_temperature_k if ambient_temperature_k is None else ambient_temperature_k
    egr = healthy_egr_ratio(params) * (1.0 - egr_closed_fraction) * egr_open_factor
    return (ta + egr * params.egr_temperature_k) / (1.0 + egr)


def flows(
    params: EngineParameters,
    state: AirPathState,
    throttle_deg: float,
    *,
    leak_fraction: float = 0.0,
    egr_closed_fraction: float = 0.0,
    ambient_pressure_bar: float | None = None,
    ambient_temperature_k: float | None = None,
    egr_open_factor: float = 1.0,
    air_filter_drop: float = 0.0,
) -> Flows:
    """The manifold's mass flows at ``state`` (at the ambient given, else the engine's).

    The fresh-air fraction of the gas the ports take in is taken quasi-statically as that of
    the inflow (the manifold's mixing is much faster than the speed dynamics).
    """
    upstream = ambient_pressure_bar
    if air_filter_drop != 0.0:
        pa, _ = ambient_or_engine(params, ambient_pressure_bar, None)
        upstream = throttle_upstream_bar(pa, air_filter_drop)
    m_at = throttle_flow_kg_s(
        params,
        throttle_deg,
        state.manifold_pressure_bar,
        ambient_pressure_bar=upstream,
        ambient_temperature_k=ambient_temperature_k,
    )
    m_egr = egr_flow_kg_s(params, m_at, egr_closed_fraction, egr_open_factor)
    inflow = m_at + m_egr
    return Flows(
        throttle_kg_s=m_at,
        egr_kg_s=m_egr,
        leak_kg_s=leak_flow_kg_s(inflow, leak_fraction),
        port_kg_s=port_flow_kg_s(
            params,
            state.manifold_pressure_bar,
            state.manifold_temperature_k,
            state.engine_speed_krpm,
        ),
        fresh_air_fraction=m_at / inflow if inflow > 0.0 else 1.0,
    )


def derivatives(
    params: EngineParameters,
    state: AirPathState,
    throttle_deg: float,
    *,
    leak_fraction: float = 0.0,
    egr_closed_fraction: float = 0.0,
    load_factor: float = 1.0,
    delayed_fuel_kg_s: float | None = None,
    ambient_pressure_bar: float | None = None,
    ambient_temperature_k: float | None = None,
    egr_open_factor: float = 1.0,
    air_filter_drop: float = 0.0,
) -> Derivatives:
    """dp_i/dt (eq. 1, with the leak of eq. 4), dT_i/dt (eq. 2), dn/dt (eq. 3).

    ``delayed_fuel_kg_s`` is m_f(t - Delta_tau_d); without it the present fuel flow is used
    (no delay, as at a steady state). The ambient (given, else the engine's) sets the throttle
    flow and the fresh air's enthalpy m_at T_a of eq. 1-2, and the pumping loss of eq. 3.
    """
    pa, t_a = ambient_or_engine(params, ambient_pressure_bar, ambient_temperature_k)
    f = flows(
        params,
        state,
        throttle_deg,
        leak_fraction=leak_fraction,
        egr_closed_fraction=egr_closed_fraction,
        ambient_pressure_bar=pa,
        ambient_temperature_k=t_a,
        egr_open_factor=egr_open_factor,
        air_filter_drop=air_filter_drop,
    )
    p = state.manifold_pressure_bar
    temp = state.manifold_temperature_k
    n = state.engine_speed_krpm
    kappa = params.heat_capacity_ratio
    r = params.gas_constant
    v = params.manifold_volume_m3
    t_egr = params.egr_temperature_k
    outflow = f.port_kg_s + f.leak_kg_s
    # eq. 1 / eq. 4: the leak leaves at T_i like the port flow.
    dp = kappa * r / v * (-outflow * temp + f.throttle_kg_s * t_a + f.egr_kg_s * t_egr)
    # eq. 2: energy balance of the adiabatic manifold; the leak is an outflow at T_i.
    dtemp = (
        r
        * temp
        / (p * v)
        * (
            -outflow * (kappa - 1.0) * temp
            + f.throttle_kg_s * (kappa * t_a - temp)
            + f.egr_kg_s * (kappa * t_egr - temp)
        )
    )
    fuel = fuel_flow_kg_s(params, f) if delayed_fuel_kg_s is None else delayed_fuel_kg_s
    indicated_kw = (
        params.fuel_heating_value_kj_kg * indicated_efficiency(p, n, params.air_fuel_lambda) * fuel
    )
    loss_kw = (
        friction_power_kw(params, n)
        + pumping_power_kw(params, p, n, ambient_pressure_bar=pa)
        + load_power_kw(params, n, load_factor)
    )
    # eq. 3: I n dn/dt = H_u eta_i m_f(t - dtau) - (P_f + P_p + P_b).
    dn = (indicated_kw - loss_kw) / (params.inertia_kw_s_krpm2 * max(n, 0.05))
    return Derivatives(dp, dtemp, dn)


def _steady_pressure(
    params: EngineParameters,
    throttle_deg: float,
    temp: float,
    n: float,
    leak_fraction: float,
    egr_closed_fraction: float,
    ambient_pressure_bar: float,
    ambient_temperature_k: float,
    egr_open_factor: float = 1.0,
    air_filter_drop: float = 0.0,
) -> float:
    """p_i at which throttle + EGR in = port + leak out (mass balance), for given T_i and n
    (the root lies below the throttle's upstream pressure)."""
    inflow_per_air = 1.0 + healthy_egr_ratio(params) * (1.0 - egr_closed_fraction) * egr_open_factor
    upstream = throttle_upstream_bar(ambient_pressure_bar, air_filter_drop)

    def imbalance(p: float) -> float:
        m_at = throttle_flow_kg_s(
            params,
            throttle_deg,
            p,
            ambient_pressure_bar=upstream,
            ambient_temperature_k=ambient_temperature_k,
        )
        return m_at * inflow_per_air * (1.0 - leak_fraction) - port_flow_kg_s(params, p, temp, n)

    top = upstream
    bottom = params.port_flow_offset_bar / params.port_flow_slope
    return float(brentq(imbalance, bottom, top, xtol=1e-12))


def _balanced_state(
    params: EngineParameters,
    throttle_deg: float,
    temp: float,
    engine_speed_krpm: float,
    leak_fraction: float,
    egr_closed_fraction: float,
    conditions: dict[str, float],
) -> AirPathState:
    """The manifold at its mass balance (eq. 1 at equilibrium) for a throttle, T_i and n;
    ``conditions``: the ambient, EGR-open factor and air-filter drop as keywords."""
    p = _steady_pressure(
        params,
        throttle_deg,
        temp,
        engine_speed_krpm,
        leak_fraction,
        egr_closed_fraction,
        conditions["ambient_pressure_bar"],
        conditions["ambient_temperature_k"],
        conditions["egr_open_factor"],
        conditions["air_filter_drop"],
    )
    return AirPathState(p, temp, engine_speed_krpm)


def _speed_rate(
    params: EngineParameters,
    state: AirPathState,
    throttle_deg: float,
    leak_fraction: float,
    egr_closed_fraction: float,
    load_factor: float,
    conditions: dict[str, float],
) -> float:
    """dn/dt of eq. 3 at ``state``: what the steady-state searches drive to zero."""
    return derivatives(
        params,
        state,
        throttle_deg,
        leak_fraction=leak_fraction,
        egr_closed_fraction=egr_closed_fraction,
        load_factor=load_factor,
        **conditions,
    ).engine_speed_krpm_s


def steady_state(
    params: EngineParameters,
    throttle_deg: float,
    *,
    leak_fraction: float = 0.0,
    egr_closed_fraction: float = 0.0,
    load_factor: float = 1.0,
    ambient_pressure_bar: float | None = None,
    ambient_temperature_k: float | None = None,
    egr_open_factor: float = 1.0,
    air_filter_drop: float = 0.0,
) -> SteadyState:
    """The equilibrium of eq. 1-3 at a throttle angle (the torque delay does not matter there),
    at the ambient given (else the engine's).

    T_i is the inflows' mixing temperature, p_i closes the mass balance at each speed, and the
    speed is the root of the power balance of eq. 3 (nested Brent searches).
    """
    pa, ta = ambient_or_engine(params, ambient_pressure_bar, ambient_temperature_k)
    ambient = {
        "ambient_pressure_bar": pa,
        "ambient_temperature_k": ta,
        "egr_open_factor": egr_open_factor,
        "air_filter_drop": air_filter_drop,
    }
    temp = mixing_temperature_k(
        params, egr_closed_fraction, ambient_temperature_k=ta, egr_open_factor=egr_open_factor
    )

    def state_at(n: float) -> AirPathState:
        return _balanced_state(
            params, throttle_deg, temp, n, leak_fraction, egr_closed_fraction, ambient
        )

    def speed_rate(n: float) -> float:
        return _speed_rate(
            params,
            state_at(n),
            throttle_deg,
            leak_fraction,
            egr_closed_fraction,
            load_factor,
            ambient,
        )

    low, high = 0.2, 12.0
    if speed_rate(low) <= 0.0 or speed_rate(high) >= 0.0:
        raise ValueError(
            f"no steady state in {low}-{high} krpm at throttle {throttle_deg} deg "
            f"(load factor {load_factor}, ambient {pa:g} bar, {ta:g} K)"
        )
    n = float(brentq(speed_rate, low, high, xtol=1e-12))
    state = state_at(n)
    return SteadyState(
        state,
        throttle_deg,
        flows(
            params,
            state,
            throttle_deg,
            leak_fraction=leak_fraction,
            egr_closed_fraction=egr_closed_fraction,
            **ambient,
        ),
    )


def steady_throttle_for_speed(
    params: EngineParameters,
    engine_speed_krpm: float,
    *,
    leak_fraction: float = 0.0,
    egr_closed_fraction: float = 0.0,
    load_factor: float = 1.0,
    throttle_range_deg: tuple[float, float] = (5.0, 85.0),
    ambient_pressure_bar: float | None = None,
    ambient_temperature_k: float | None = None,
    egr_open_factor: float = 1.0,
    air_filter_drop: float = 0.0,
) -> SteadyState:
    """The steady state whose speed is ``engine_speed_krpm`` (the PID's equilibrium), at the
    ambient given (else the engine's)."""
    ambient = {
        "ambient_pressure_bar": ambient_pressure_bar,
        "ambient_temperature_k": ambient_temperature_k,
    }

    def speed_error(throttle: float) -> float:
        try:
            ss = steady_state(
                params,
                throttle,
                leak_fraction=leak_fraction,
                egr_closed_fraction=egr_closed_fraction,
                load_factor=load_factor,
                **ambient,
                egr_open_factor=egr_open_factor,
                air_filter_drop=air_filter_drop,
            )
        except ValueError:  # no equilibrium: the engine stalls at this throttle
            return -engine_speed_krpm
        return ss.state.engine_speed_krpm - engine_speed_krpm

    low, high = throttle_range_deg
    if speed_error(low) > 0.0 or speed_error(high) < 0.0:
        held = _throttle_holding_speed(
            params,
            engine_speed_krpm,
            leak_fraction=leak_fraction,
            egr_closed_fraction=egr_closed_fraction,
            load_factor=load_factor,
            throttle_range_deg=throttle_range_deg,
            ambient_pressure_bar=ambient_pressure_bar,
            ambient_temperature_k=ambient_temperature_k,
            egr_open_factor=egr_open_factor,
            air_filter_drop=air_filter_drop,
        )
        if held is not None:
            return held
        pa, ta = ambient_or_engine(params, ambient_pressure_bar, ambient_temperature_k)
        raise ValueError(
            f"engine speed {engine_speed_krpm} krpm is not reachable with the throttle "
            f"in {low}-{high} deg (load factor {load_factor}, ambient {pa:g} bar, {ta:g} K)"
        )
    throttle = float(brentq(speed_error, low, high, xtol=1e-10))
    return steady_state(
        params,
        throttle,
        leak_fraction=leak_fraction,
        egr_closed_fraction=egr_closed_fraction,
        load_factor=load_factor,
        **ambient,
        egr_open_factor=egr_open_factor,
        air_filter_drop=air_filter_drop,
    )


def _throttle_holding_speed(
    params: EngineParameters,
    engine_speed_krpm: float,
    *,
    leak_fraction: float,
    egr_closed_fraction: float,
    load_factor: float,
    throttle_range_deg: tuple[float, float],
    ambient_pressure_bar: float | None,
    ambient_temperature_k: float | None,
    egr_open_factor: float,
    air_filter_drop: float,
) -> SteadyState | None:
    """The equilibrium of eq. 1-3 at ``engine_speed_krpm`` found at that speed directly: the
    throttle at which the power balance of eq. 3 closes with the manifold at its balance
    (None if none in the range). It holds where :func:`steady_throttle_for_speed`'s search
    over the open-loop steady states finds none: an equilibrium that is unstable without the
    speed controller, as under a motoring load (a negative load factor: the road driving the
    engine, a calibrated car engine idling on less air than the model's friction needs)."""
    pa, ta = ambient_or_engine(params, ambient_pressure_bar, ambient_temperature_k)
    conditions = {
        "ambient_pressure_bar": pa,
        "ambient_temperature_k": ta,
        "egr_open_factor": egr_open_factor,
        "air_filter_drop": air_filter_drop,
    }
    temp = mixing_temperature_k(
        params, egr_closed_fraction, ambient_temperature_k=ta, egr_open_factor=egr_open_factor
    )
    n = engine_speed_krpm

    def state_at(throttle: float) -> AirPathState:
        return _balanced_state(
            params, throttle, temp, n, leak_fraction, egr_closed_fraction, conditions
        )

    def speed_rate(throttle: float) -> float:
        return _speed_rate(
            params,
            state_at(throttle),
            throttle,
            leak_fraction,
            egr_closed_fraction,
            load_factor,
            conditions,
        )

    low, high = throttle_range_deg
    try:
        if speed_rate(low) > 0.0 or speed_rate(high) < 0.0:
            return None
    except ValueError:  # no manifold balance at an end of the range
        return None
    throttle = float(brentq(speed_rate, low, high, xtol=1e-10))
    state = state_at(throttle)
    return SteadyState(
        state,
        throttle,
        flows(
            params,
            state,
            throttle,
            leak_fraction=leak_fraction,
            egr_closed_fraction=egr_closed_fraction,
            **conditions,
        ),
    )
