"""Input normalisation of Sec. 5.1: x_nor = (x - x_ss) / x_ss, with x_ss the steady state at
the middle operating point (throttle 30 deg), so that no input dominates the training.

Residual inputs (``service.features.residuals``) are already relative and zero when healthy;
:class:`ResidualScaler` only divides them by a scale each, so that the k-means clustering and
the P-nearest widths see comparable spreads (a departure from Sec. 5.1, docs/classifier.md)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["MEASUREMENTS", "FEATURES", "Normaliser", "ResidualScaler", "SteadyStateNormaliser"]

FEATURES = ("raw", "residual")
"""What a classifier's inputs are: the four raw measurements (the paper) or their residuals."""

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


RESIDUAL_NAMES: tuple[str, ...] = ("pressure", "temperature", "air_flow", "speed")
"""The residual front end's outputs (``service.features.residuals.RESIDUALS``)."""

DEFAULT_RESIDUAL_SCALES: tuple[float, ...] = (0.05, 0.05, 0.05, 0.10)
"""5 % on the manifold residuals (the smallest Table 1 faults move them by 2-5 %); 10 % on
the speed residual, which load changes move by up to 6 % on a healthy engine."""


@dataclass(frozen=True)
class ResidualScaler:
    """Divide residual vectors by ``scales`` (one per residual)."""

    scales: tuple[float, ...] = DEFAULT_RESIDUAL_SCALES
    names: tuple[str, ...] = RESIDUAL_NAMES

    def __post_init__(self) -> None:
        values = np.asarray(self.scales, dtype=np.float64)
        if values.shape != (len(self.names),):
            raise ValueError(f"need {len(self.names)} residual scales, got {values.shape}")
        if not np.all(np.isfinite(values)) or np.any(values <= 0.0):
            raise ValueError(f"residual scales must be finite and > 0: {values.tolist()}")
        object.__setattr__(self, "scales", tuple(float(v) for v in values))

    def normalise(self, x: ArrayLike) -> NDArray[np.float64]:
        return np.asarray(x, dtype=np.float64) / np.asarray(self.scales)

    def denormalise(self, x_nor: ArrayLike) -> NDArray[np.float64]:
        return np.asarray(x_nor, dtype=np.float64) * np.asarray(self.scales)


Normaliser = SteadyStateNormaliser | ResidualScaler
