"""The residuals each fault, or pair of faults, would give at an operating point (pure).

Structured residuals (Gertler, *Fault Detection and Diagnosis in Engineering Systems*, 1998):
the front end's four residuals (service/features/residuals.py) respond to each fault family
in a direction of its own, and the nominal engine (service/features/nominal_engine.py) can
say how at the measured throttle angle and speed. For a hypothesis theta of a leak l, an EGR
valve stuck c closed and manifold pressure / temperature sensor gains k_p / k_T:

- the true manifold pressure p solves eq. 1 at equilibrium with the leak of eq. 4 and the
  stuck EGR: (1 - l) (1 + e (1 - c)) m_at(alpha, p) = m_ap(p, T, n);
- the true manifold temperature is the mixing temperature with e (1 - c) EGR per unit of
  air (eq. 1-2 at equilibrium; the leak leaves at T_i and changes nothing);
- the sensors read k_p p and k_T T, so r_p = k_p p / p_ss - 1, r_T = k_T T / T_mix - 1 and
  r_m = 1 - m_ap(k_p p, k_T T, n) / ((1 + e) m_at(alpha, k_p p)) (the front end's own
  definitions on the readings);
- the speed residual: the faulty engine runs where its net power of eq. 3 is zero, with the
  fuel (1 - l) m_at(alpha, p) / AFR (the leak's air never burns); the nominal engine's
  parallel speed model at the same throttle settles where the healthy net power is zero.
  Linearised at the measured speed n: r_n = n / (n - dP / D) - 1, with dP the healthy less
  the faulty net power at n and D the healthy net power's slope in n.

The sensor gains act on the readings only, so for each physical hypothesis (l, c) on a grid
the gains that best explain the pressure and temperature residuals are exact quotients
(:meth:`SignatureGrid.errors`). ``tests/service/test_fault_signatures.py`` checks the
signatures against the simulator's steady states, single faults and pairs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.features.nominal_engine import NominalEngine

__all__ = [
    "CLOSED_GRID",
    "LEAK_GRID",
    "PhysicalSignatures",
    "SENSOR_GAIN_RANGE",
    "physical_signatures",
    "sensor_residuals",
]

Array = NDArray[np.float64]

LEAK_GRID = np.round(np.arange(0.0, 0.3001, 0.01), 6)
"""Leak fractions searched (0-30 %, 1 point apart: half a point of grid error)."""

CLOSED_GRID = np.round(np.arange(0.0, 1.0001, 0.025), 6)
"""EGR fractions closed searched (0-100 %, 2.5 points apart)."""

SENSOR_GAIN_RANGE = (0.6, 1.4)
"""Sensor gains a hypothesis may take (+-40 %: twice Table 1's largest)."""

_PRESSURE_ITERATIONS = 6


@dataclass(frozen=True)
class PhysicalSignatures:
    """For each physical hypothesis (leak, closed): what the true plant does at the measured
    throttle and speed (arrays of one shape)."""

    leak: Array
    closed: Array
    pressure_residual: Array
    """True p / p_ss - 1 (what a healthy pressure sensor would give as r_p)."""
    temperature_residual: Array
    """True T / T_mix - 1."""
    speed_residual: Array
    """The speed residual the hypothesis gives (linearised, see the module docstring)."""
    true_pressure_bar: Array
    true_temperature_k: Array


def physical_signatures(
    engine: NominalEngine,
    throttle_deg: float,
    speed_krpm: float,
    leak: ArrayLike,
    closed: ArrayLike,
    *,
    ambient_pressure_bar: float | None = None,
    ambient_temperature_k: float | None = None,
) -> PhysicalSignatures:
    """The plant's pressure, temperature and speed residuals under each (leak, closed)."""
    amb = {
        "ambient_pressure_bar": ambient_pressure_bar,
        "ambient_temperature_k": ambient_temperature_k,
    }
    lk, c = np.broadcast_arrays(
        np.asarray(leak, dtype=np.float64), np.asarray(closed, dtype=np.float64)
    )
    alpha = np.full(lk.shape, float(throttle_deg))
    n = np.full(lk.shape, float(speed_krpm))
    _, t_a = engine.ambient(ambient_pressure_bar, ambient_temperature_k)
    egr = engine.egr_per_air * (1.0 - c)
    t_true = (t_a + egr * engine.egr_temperature_k) / (1.0 + egr)
    p_ss = engine.equilibrium_pressure_bar(alpha[:1], n[:1], **amb)[0]
    t_mix = float(engine.mixing_temperature(ambient_temperature_k))

    def imbalance(p: Array) -> Array:
        inflow = (1.0 - lk) * (1.0 + egr) * engine.throttle_air_kg_s(alpha, p, *amb.values())
        return inflow - engine.port_flow_kg_s(p, t_true, n)

    p = np.full(lk.shape, p_ss)
    h = 1e-6
    for _ in range(_PRESSURE_ITERATIONS):  # Newton on the mass balance from p_ss
        f0 = imbalance(p)
        slope = (imbalance(p + h) - f0) / h
        step = np.where(slope < 0.0, f0 / np.where(slope < 0.0, slope, -1.0), 0.0)
        p = p - np.clip(step, -0.05, 0.05)
    fuel = (1.0 - lk) * engine.throttle_air_kg_s(alpha, p, *amb.values())
    fuel = fuel / engine.stoichiometric_air_fuel_ratio
    pa, ta = ambient_pressure_bar, ambient_temperature_k
    healthy = engine.net_power_kw(
        np.array([p_ss]), n[:1], ambient_pressure_bar=pa, ambient_temperature_k=ta
    )[0]
    dn = 1e-3
    p_up = engine.equilibrium_pressure_bar(alpha[:1], n[:1] + dn, **amb)[0]
    healthy_up = engine.net_power_kw(
        np.array([p_up]), n[:1] + dn, ambient_pressure_bar=pa, ambient_temperature_k=ta
    )[0]
    slope_n = (healthy_up - healthy) / dn
    faulty = engine.net_power_kw(
        p, n, ambient_pressure_bar=pa, ambient_temperature_k=ta, fuel_kg_s=fuel
    )
    lost = healthy - faulty
    model_speed = n - lost / slope_n if slope_n < 0.0 else n
    speed_residual = n / np.maximum(model_speed, 1e-3) - 1.0
    return PhysicalSignatures(
        leak=lk,
        closed=c,
        pressure_residual=p / p_ss - 1.0,
        temperature_residual=t_true / t_mix - 1.0,
        speed_residual=speed_residual,
        true_pressure_bar=p,
        true_temperature_k=t_true,
    )


def sensor_residuals(
    engine: NominalEngine,
    throttle_deg: float,
    speed_krpm: float,
    signatures: PhysicalSignatures,
    pressure_gain: ArrayLike,
    temperature_gain: ArrayLike,
    *,
    ambient_pressure_bar: float | None = None,
    ambient_temperature_k: float | None = None,
) -> Array:
    """The four residuals (..., 4) the plant of ``signatures`` gives when read through
    pressure / temperature sensors of these gains (1 = healthy)."""
    k_p = np.asarray(pressure_gain, dtype=np.float64)
    k_t = np.asarray(temperature_gain, dtype=np.float64)
    p = k_p * signatures.true_pressure_bar
    temp = k_t * signatures.true_temperature_k
    alpha = np.full(p.shape, float(throttle_deg))
    n = np.full(p.shape, float(speed_krpm))
    inflow = engine.throttle_air_kg_s(alpha, p, ambient_pressure_bar, ambient_temperature_k)
    inflow = inflow * (1.0 + engine.egr_per_air)
    air_flow = 1.0 - engine.port_flow_kg_s(p, temp, n) / np.maximum(inflow, 1e-9)
    out = np.empty((*p.shape, 4))
    out[..., 0] = k_p * (1.0 + signatures.pressure_residual) - 1.0
    out[..., 1] = k_t * (1.0 + signatures.temperature_residual) - 1.0
    out[..., 2] = np.clip(air_flow, -1.0, 1.0)
    out[..., 3] = np.broadcast_to(signatures.speed_residual, p.shape)
    return out
