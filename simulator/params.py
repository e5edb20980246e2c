"""The engine's parameter set: one validated, immutable pydantic model.

Units are in the field names (``_bar``, ``_k``, ``_kg_m2`` ...) or, where a name would get too
long, in the field's description. Every value and where it comes from (the generic MVEM of
Hendricks, Engler & Fam that the paper cites as [22], or this project's calibration) is
tabulated in docs/engine-model.md.
"""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field, model_validator

from dbc import engine_tables

__all__ = ["EngineParameters", "DEFAULT_PARAMETERS", "AGED_DEFAULT", "aged"]

AGED_DEFAULT = 0.01
"""Sec. 6.3's ageing: displacement +1 %."""


class EngineParameters(BaseModel):
    """Parameters of the mean value engine model of eq. 1-4 (see docs/engine-model.md)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    # --- engine and intake geometry ---
    displacement_l: float = Field(default=1.275, gt=0, description="swept volume V_d [L]")
    cylinders: int = Field(default=4, ge=1, description="number of cylinders")
    manifold_volume_m3: float = Field(
        default=0.002, gt=0, description="manifold + port passage volume V_i [m^3]"
    )
    # --- ambient and gas ---
    ambient_pressure_bar: float = Field(default=1.013, gt=0, description="p_a [bar]")
    ambient_temperature_k: float = Field(default=298.0, gt=0, description="T_a [K]")
    gas_constant: float = Field(
        default=287e-5, gt=0, description="R [bar m^3 / (kg K)] (the paper's 287 x 10^-5)"
    )
    heat_capacity_ratio: float = Field(default=1.4, gt=1, description="kappa, air")
    # --- throttle (Hendricks form) ---
    throttle_flow_coefficient: float = Field(
        default=3.3,
        gt=0,
        description="m_at1 [kg K^0.5 / (s bar)] in m_at = m_at1 p_a/sqrt(T_a) b1 b2",
    )
    throttle_leakage_kg_s: float = Field(
        default=0.0, ge=0, description="m_at0, flow past the closed plate [kg/s]"
    )
    critical_pressure_ratio: float = Field(
        default=0.4125, gt=0, lt=1, description="p_c: below it the throttle is choked"
    )
    # --- port flow (speed-density, volumetric efficiency eta_vol p_i = s_i p_i - y_i) ---
    port_flow_slope: float = Field(default=0.961, gt=0, description="s_i [-]")
    port_flow_offset_bar: float = Field(default=0.07, ge=0, description="y_i [bar]")
    # --- EGR ---
    egr_share_of_inflow: float = Field(
        default=1.0 / 6.0,
        ge=0,
        lt=1,
        description="healthy EGR / total manifold inflow (Sec. 2.2.1)",
    )
    egr_temperature_k: float = Field(default=500.0, gt=0, description="T_EGR [K]")
    # --- combustion ---
    fuel_heating_value_kj_kg: float = Field(default=43_000.0, gt=0, description="H_u [kJ/kg]")
    stoichiometric_air_fuel_ratio: float = Field(default=14.7, gt=0, description="gasoline")
    air_fuel_lambda: float = Field(default=1.0, gt=0.5, le=1.0, description="lambda (the paper: 1)")
    torque_delay_revolutions: float = Field(
        default=1.25,
        ge=0,
        description="injection-torque delay in crank revolutions: dtau_d = 60 r / (1000 n) s",
    )
    # --- crankshaft and load ---
    inertia_kg_m2: float = Field(
        default=0.42,
        gt=0,
        description="J, engine + load inertia [kg m^2] (calibrated: 6 s settling)",
    )
    load_coefficient_kw_krpm3: float = Field(
        default=0.236, ge=0, description="k_b in P_b = k_b n^3 [kW / krpm^3]"
    )

    # --- optional calibration tables (``fdi-service calibrate``, docs/commissioning.md) ---
    # Absent (None), the laws above hold and every number is bit for bit the paper's model's.
    throttle_table_deg: tuple[float, ...] | None = Field(
        default=None, description="breakpoints of the throttle signal [deg], increasing"
    )
    throttle_table_area: tuple[float, ...] | None = Field(
        default=None,
        description="the throttle's effective area at each breakpoint, in place of beta1(alpha)",
    )
    volumetric_efficiency_speed_krpm: tuple[float, ...] | None = Field(
        default=None, description="the correction table's speed breakpoints [krpm]"
    )
    volumetric_efficiency_pressure_bar: tuple[float, ...] | None = Field(
        default=None, description="the correction table's manifold pressure breakpoints [bar]"
    )
    volumetric_efficiency: tuple[tuple[float, ...], ...] | None = Field(
        default=None,
        description="factor on s_i p - y_i, one row per speed, one column per pressure",
    )

    @model_validator(mode="after")
    def _finite(self) -> EngineParameters:
        for name, value in self:
            if isinstance(value, float) and not math.isfinite(value):
                raise ValueError(f"engine parameter {name} must be finite, got {value!r}")
        engine_tables.check_tables(self)
        return self

    @property
    def calibrated(self) -> bool:
        """Whether the engine carries a throttle or volumetric efficiency table."""
        return self.throttle_table_deg is not None or self.volumetric_efficiency is not None

    @property
    def inertia_kw_s_krpm2(self) -> float:
        """I of eq. 3 in the model's units: P [kW] = I n dn/dt with n in krpm.

        I = J (pi/30)^2 * 1000 = 10.966 J for J in kg m^2.
        """
        return self.inertia_kg_m2 * (math.pi / 30.0) ** 2 * 1000.0

    @property
    def displacement_m3(self) -> float:
        return self.displacement_l * 1e-3

    def aged(self, displacement_increase: float = AGED_DEFAULT) -> EngineParameters:
        """A copy with the displacement increased by a fraction (Sec. 6.3: +1 % as ageing)."""
        return self.model_copy(
            update={"displacement_l": self.displacement_l * (1.0 + displacement_increase)}
        )


DEFAULT_PARAMETERS = EngineParameters()
"""The calibrated parameter set of docs/engine-model.md."""


def aged(
    params: EngineParameters | None = None, displacement_increase: float = AGED_DEFAULT
) -> EngineParameters:
    """An aged engine: ``params`` (default: DEFAULT_PARAMETERS) with V_d increased by a
    fraction (Sec. 6.3: + 1 %)."""
    return (params or DEFAULT_PARAMETERS).aged(displacement_increase)
