"""The live air-path values the service last received, as the OBD server and freeze frames see them.

Units are those of the paper's model (manifold pressure in bar, engine speed in krpm,
manifold temperature in K, throttle angle in degrees); the OBD handlers convert to the
J1979 scalings. Each pair of values arrives in one frame of dbc/engine.dbc, so validity is
held per frame: a stale or never-received frame makes its two values invalid.

The ambient values (barometric pressure, ambient air temperature; PIDs 0x33 and 0x46) are
optional: NaN where the vehicle has no such signal, it is stale, or (baro) nothing is learnt.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

__all__ = ["LiveValues"]


@dataclass(frozen=True)
class LiveValues:
    """A snapshot of the four measurements; ``*_valid`` say whether their frame is fresh."""

    manifold_pressure_bar: float = math.nan
    manifold_temperature_k: float = math.nan
    engine_speed_krpm: float = math.nan
    throttle_deg: float = math.nan
    intake_manifold_valid: bool = False
    """``IntakeManifold`` (0x121): manifold pressure and temperature are fresh."""
    engine_speed_throttle_valid: bool = False
    """``EngineSpeedThrottle`` (0x120): engine speed and throttle angle are fresh."""
    barometric_pressure_bar: float = math.nan
    """The baro sensor's value, or the baro learnt from MAP; NaN: not available."""
    ambient_temperature_k: float = math.nan
    """The ambient air temperature sensor's value; NaN: not available."""

    def __post_init__(self) -> None:
        # A frame that decodes to a non-finite value is not a valid frame.
        if self.intake_manifold_valid and not (
            math.isfinite(self.manifold_pressure_bar) and math.isfinite(self.manifold_temperature_k)
        ):
            raise ValueError("intake manifold values marked valid but not finite")
        if self.engine_speed_throttle_valid and not (
            math.isfinite(self.engine_speed_krpm) and math.isfinite(self.throttle_deg)
        ):
            raise ValueError("engine speed/throttle values marked valid but not finite")

    def to_dict(self) -> dict[str, Any]:
        """JSON-able; invalid values are written as None (JSON has no NaN)."""
        return {
            "manifold_pressure_bar": _finite_or_none(self.manifold_pressure_bar),
            "manifold_temperature_k": _finite_or_none(self.manifold_temperature_k),
            "engine_speed_krpm": _finite_or_none(self.engine_speed_krpm),
            "throttle_deg": _finite_or_none(self.throttle_deg),
            "intake_manifold_valid": self.intake_manifold_valid,
            "engine_speed_throttle_valid": self.engine_speed_throttle_valid,
            "barometric_pressure_bar": _finite_or_none(self.barometric_pressure_bar),
            "ambient_temperature_k": _finite_or_none(self.ambient_temperature_k),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> LiveValues:
        def number(key: str) -> float:
            value = data.get(key)
            if value is None:
                return math.nan
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"live value {key!r} must be a number or null, got {value!r}")
            return float(value)

        def flag(key: str) -> bool:
            value = data.get(key, False)
            if not isinstance(value, bool):
                raise ValueError(f"live value flag {key!r} must be true/false, got {value!r}")
            return value

        return cls(
            manifold_pressure_bar=number("manifold_pressure_bar"),
            manifold_temperature_k=number("manifold_temperature_k"),
            engine_speed_krpm=number("engine_speed_krpm"),
            throttle_deg=number("throttle_deg"),
            intake_manifold_valid=flag("intake_manifold_valid"),
            engine_speed_throttle_valid=flag("engine_speed_throttle_valid"),
            barometric_pressure_bar=number("barometric_pressure_bar"),
            ambient_temperature_k=number("ambient_temperature_k"),
        )


def _finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None
