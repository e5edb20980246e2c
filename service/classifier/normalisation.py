"""Input normalisation of Sec. 5.1: x_nor = (x - x_ss) / x_ss, with x_ss the steady state at
the middle operating point (throttle 30 deg), so that no input dominates the training."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["MEASUREMENTS", "SteadyStateNormaliser"]

MEASUREMENTS: tuple[str, ...] = (
    "throttle_deg",
    "manifold_pressure_bar",
    "manifold_temperature_k",
    "engine_speed_krpm",
)
"""The classifier's raw inputs, in order (Fig. 3)."""


@dataclass(frozen=True)
class SteadyStateNormaliser:
    """Normalise raw measurement vectors by the steady state ``steady_state`` (Sec. 5.1)."""

    steady_state: tuple[float, ...]
    names: tuple[str, ...] = MEASUREMENTS

    def __post_init__(self) -> None:
        values = np.asarray(self.steady_state, dtype=np.float64)
        if values.shape != (len(self.names),):
            raise ValueError(
                f"steady state needs {len(self.names)} values ({', '.join(self.names)}), "
                f"got {values.shape}"
            )
        if not np.all(np.isfinite(values)) or np.any(values == 0.0):
            raise ValueError(f"steady state values must be finite and non-zero: {values.tolist()}")
        object.__setattr__(self, "steady_state", tuple(float(v) for v in values))

    @classmethod
    def from_values(cls, values: Sequence[float] | ArrayLike) -> SteadyStateNormaliser:
        return cls(tuple(float(v) for v in np.asarray(values, dtype=np.float64).ravel()))

    def normalise(self, x_raw: ArrayLike) -> NDArray[np.float64]:
        """(x - x_ss) / x_ss for one vector or a batch (rows)."""
        x_ss = np.asarray(self.steady_state)
        return (np.asarray(x_raw, dtype=np.float64) - x_ss) / x_ss

    def denormalise(self, x_nor: ArrayLike) -> NDArray[np.float64]:
        x_ss = np.asarray(self.steady_state)
        return np.asarray(x_nor, dtype=np.float64) * x_ss + x_ss
