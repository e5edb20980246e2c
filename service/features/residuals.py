"""The diagnosis front end: residuals of the measurements against the nominal engine.

The raw measurements (Fig. 3) move with the operating point far more than with a fault (30 ->
34 deg moves p by about 5 sigma of the 2 % noise, a 5 % leak by about 1 sigma), so the
paper's classifier is right only where it was trained. These four residuals are close to
zero on a healthy engine at any operating point, and each fault moves them its own way, from
the four measured signals (throttle alpha, pressure p, temperature T, speed n) and the
nominal engine (``service.features.nominal_engine``):

- ``pressure``    r_p = p / p_ss(alpha, n) - 1, the manifold's mass balance at equilibrium
  (eq. 1): a pressure sensor factor k gives k - 1; a leak or a closed EGR valve lowers it;
- ``temperature`` r_T = T / T_mix - 1, against the mixing temperature of air and EGR
  (eq. 1-2 at equilibrium): a temperature sensor factor k gives k - 1; EGR closed cools it;
- ``air_flow``    r_m = 1 - m_port(p, T, n) / ((1 + e) m_at(alpha, p)), the share of the
  modelled inflow that does not reach the cylinders: a leak of fraction l gives l (eq. 4);
- ``speed``       r_n = n / n_model - 1, against the crankshaft model (eq. 3) fed the
  measured throttle from sample to sample: it separates a leak from a pressure sensor reading
  low, and is the one a load change moves.

On a vehicle (``engine_load = "vehicle"``) the speed is set by the gear and the road, not by
the k_b n^3 load law of eq. 3, so the speed residual means nothing there: the front end then
gives 0 for it (a healthy speed, no evidence either way) and runs no speed model.

All four are ratios; what stays of an engine's own offsets the baseline trims remove
(docs/diagnosis.md has the derivations and figures). Each method takes one sample (shape
``(4,)``) or one row per engine (``(N, 4)``).

Ambient pressure p_a and temperature T_a are optional inputs, a scalar or one value per row:
they set p_ss (eq. 1), T_mix (eq. 1-2) and the pumping loss (eq. 3). Omitted, they are the
nominal engine's fields, and the residuals are bit for bit those of the front end before
ambient was an input.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.features.nominal_engine import NominalEngine

__all__ = ["ENGINE_LOADS", "RESIDUALS", "ResidualFrontEnd"]

Array = NDArray[np.float64]

RESIDUALS: tuple[str, ...] = ("pressure", "temperature", "air_flow", "speed")
"""The residual front end's outputs, in the classifier's input order."""

ENGINE_LOADS: tuple[str, ...] = ("paper", "vehicle")
"""What sets the engine speed: the paper's k_b n^3 load (eq. 3) or a vehicle's road."""

_SPEED_RANGE_KRPM = (0.3, 9.0)
_AIR_FLOW_BOUND = 1.0


@dataclass
class ResidualFrontEnd:
    """Residuals of raw measurement vectors ``[alpha_deg, p_bar, T_k, n_krpm]`` (Sec. 5.1's
    inputs) against ``engine``; stateful only through the speed model, one per engine row.

    ``period_s`` is the sample period (the speed model advances by it at each call),
    ``substeps`` the number of Heun steps per period, ``engine_load`` what sets the speed
    (:data:`ENGINE_LOADS`; "vehicle": the speed residual is 0, no speed model runs).
    """

    engine: NominalEngine = field(default_factory=NominalEngine)
    period_s: float = 0.5
    substeps: int = 5
    engine_load: str = "paper"
    _model_speed_krpm: Array | None = field(init=False, default=None, repr=False)

    def __post_init__(self) -> None:
        if self.engine_load not in ENGINE_LOADS:
            raise ValueError(f"engine_load={self.engine_load!r}: one of {', '.join(ENGINE_LOADS)}")
        if not self.period_s > 0:
            raise ValueError(f"period_s={self.period_s} must be > 0")
        if self.substeps < 1:
            raise ValueError(f"substeps={self.substeps} must be >= 1")

    def reset(self) -> None:
        """Restart the speed model at the next sample's measured speed (after a gap)."""
        self._model_speed_krpm = None

    @property
    def model_speed_krpm(self) -> Array | None:
        return self._model_speed_krpm

    def static_residuals(
        self,
        x_raw: ArrayLike,
        ambient_pressure_bar: ArrayLike | None = None,
        ambient_temperature_k: ArrayLike | None = None,
    ) -> Array:
        """r_p, r_T and r_m of ``x_raw`` (no state), columns in :data:`RESIDUALS` order,
        the speed column left at 0.

        ``ambient_pressure_bar`` / ``ambient_temperature_k``: p_a and T_a (a scalar or one per
        row; default the nominal engine's), in p_ss (eq. 1 at equilibrium), T_mix (eq. 1-2)
        and the modelled throttle inflow of r_m.
        """
        x = np.asarray(x_raw, dtype=np.float64)
        alpha, p, temp, n = x[..., 0], x[..., 1], x[..., 2], x[..., 3]
        ambient = _ambient(x, ambient_pressure_bar, ambient_temperature_k)
        p_a, t_a = ambient["ambient_pressure_bar"], ambient["ambient_temperature_k"]
        engine = self.engine
        out = np.zeros(x.shape, dtype=np.float64)
        out[..., 0] = p / engine.equilibrium_pressure_bar(alpha, n, **ambient) - 1.0
        out[..., 1] = temp / engine.mixing_temperature(t_a) - 1.0
        inflow = engine.throttle_air_kg_s(alpha, p, p_a, t_a) * (1.0 + engine.egr_per_air)
        air_flow = 1.0 - engine.port_flow_kg_s(p, temp, n) / np.maximum(inflow, 1e-9)
        # A pressure reading near ambient leaves no modelled inflow: bound the ratio there.
        out[..., 2] = np.clip(air_flow, -_AIR_FLOW_BOUND, _AIR_FLOW_BOUND)
        return out

    def __call__(
        self,
        x_raw: ArrayLike,
        ambient_pressure_bar: ArrayLike | None = None,
        ambient_temperature_k: ArrayLike | None = None,
    ) -> Array:
        """The four residuals of a sample (or of one sample per engine), advancing the speed
        model by one period with the sample's throttle and ambient (eq. 3's pumping loss and
        the manifold's equilibrium at p_a, T_a; default the nominal engine's). With
        ``engine_load`` "vehicle" the speed residual is 0 and no speed model runs."""
        x = np.asarray(x_raw, dtype=np.float64)
        out = self.static_residuals(x, ambient_pressure_bar, ambient_temperature_k)
        if self.engine_load == "vehicle":
            return out
        ambient = _ambient(x, ambient_pressure_bar, ambient_temperature_k)
        out[..., 3] = x[..., 3] / self._advance_speed(x[..., 0], x[..., 3], ambient) - 1.0
        return out

    def _advance_speed(
        self,
        throttle_deg: Array,
        measured_krpm: Array,
        ambient: dict[str, Array | None] | None = None,
    ) -> Array:
        """The speed model's mean over this period (Heun steps, trapezoidal mean)."""
        lo, hi = _SPEED_RANGE_KRPM
        n = self._model_speed_krpm
        if n is None or n.shape != np.shape(measured_krpm):
            n = np.clip(np.asarray(measured_krpm, dtype=np.float64), lo, hi)
        dt = self.period_s / self.substeps
        engine = self.engine
        kw = ambient or {}

        def rate(throttle: Array, speed: Array) -> Array:
            return engine.speed_rate_krpm_s(throttle, speed, **kw)

        total = 0.5 * n
        for k in range(self.substeps):
            k1 = rate(throttle_deg, n)
            k2 = rate(throttle_deg, np.clip(n + dt * k1, lo, hi))
            n = np.clip(n + 0.5 * dt * (k1 + k2), lo, hi)
            total = total + (n if k < self.substeps - 1 else 0.5 * n)
        self._model_speed_krpm = n
        return total / self.substeps


def _ambient(
    x: Array, pressure: ArrayLike | None, temperature: ArrayLike | None
) -> dict[str, Array | None]:
    """The ambient keyword arguments of the nominal engine's methods, checked against the
    rows of ``x``: each a scalar or one value per row (None: the engine's field)."""
    rows = x.shape[:-1]
    out: dict[str, Array | None] = {}
    for name, value in (("ambient_pressure_bar", pressure), ("ambient_temperature_k", temperature)):
        if value is None:
            out[name] = None
            continue
        a = np.asarray(value, dtype=np.float64)
        if a.ndim and a.shape != rows:
            raise ValueError(f"{name} has shape {a.shape}; samples {rows} (or a scalar)")
        if not np.all(np.isfinite(a)) or np.any(a <= 0.0):
            raise ValueError(f"{name} must be finite and > 0")
        out[name] = a
    return out
