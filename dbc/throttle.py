"""The throttle's flow law, shared by the simulator and the service's nominal engine.

The air mass flow past the throttle plate, m_at of the paper's eq. 1 (also in eq. 2 and 4),
in the form of Hendricks' generic MVEM (the paper's [22]; the paper does not number it):
``m_at = m_at1 p_a / sqrt(T_a) beta1(alpha) beta2(p_i / p_a) + m_at0`` with

- ``beta1(alpha) = 1 - 1.4073 cos(alpha) + 0.4087 cos^2(alpha)``, alpha from closed [deg];
- ``beta2(p_r) = 1`` when choked (p_r <= p_c), else ``sqrt(p_r^0.4404 - p_r^2.3143) / 0.7404``;
  within :data:`LINEAR_BAND` of p_r = 1 the chord to 0 replaces the square root (its slope is
  infinite at 1), and there is no reverse flow (0 for p_r >= 1).

Here so that the simulator (scalar and batch) and the service, which may not import the
simulator, evaluate one law. Each form keeps its own floating-point evaluation: the scalar
one in ``math``, the array one in numpy as the nominal engine has always computed it, and the
batch simulator's in-place form (:func:`root_into`, through exp and log) that its RK4 stage
runs.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "ANGLE_COS",
    "ANGLE_COS2",
    "CHOKED_ROOT",
    "CRITICAL_PRESSURE_RATIO",
    "HIGH_EXPONENT",
    "LINEAR_BAND",
    "LOW_EXPONENT",
    "angle_coefficient",
    "angle_coefficients",
    "pressure_ratio_coefficient",
    "pressure_ratio_coefficients",
    "root_into",
]

ANGLE_COS = 1.4073
"""beta1's coefficient of cos(alpha) (with a minus sign)."""
ANGLE_COS2 = 0.4087
"""beta1's coefficient of cos^2(alpha)."""
LOW_EXPONENT = 0.4404
HIGH_EXPONENT = 2.3143
"""beta2's exponents: sqrt(p_r^LOW - p_r^HIGH)."""
CHOKED_ROOT = 0.7404
"""sqrt(p_r^LOW - p_r^HIGH) near the critical ratio: beta2 is divided by it (beta2(p_c) = 1)."""
CRITICAL_PRESSURE_RATIO = 0.4125
"""p_c, below which the flow is choked (Hendricks; ``EngineParameters``' default)."""
LINEAR_BAND = 0.005
"""Within this distance of p_r = 1 the square root is replaced by its chord to 0, so that the
flow's slope (and a fixed-step integrator's stiffness) stays finite at p_r -> 1."""

_EDGE = 1.0 - LINEAR_BAND


def angle_coefficient(throttle_deg: float) -> float:
    """beta1(alpha) = 1 - 1.4073 cos(alpha) + 0.4087 cos^2(alpha), alpha from closed [deg]."""
    c = math.cos(math.radians(throttle_deg))
    return 1.0 - ANGLE_COS * c + ANGLE_COS2 * c * c


def _root(pressure_ratio: float) -> float:
    return math.sqrt(max(pressure_ratio**LOW_EXPONENT - pressure_ratio**HIGH_EXPONENT, 0.0))


def pressure_ratio_coefficient(
    pressure_ratio: float, critical_ratio: float = CRITICAL_PRESSURE_RATIO
) -> float:
    """beta2(p_r): 1 when choked (p_r <= p_c), else (1/0.7404) sqrt(p_r^0.4404 - p_r^2.3143).

    No reverse flow: 0 for p_r >= 1. Within 0.5 % of p_r = 1 the chord to 0 replaces the
    square root (its slope is infinite at 1).
    """
    if pressure_ratio <= critical_ratio:
        return 1.0
    if pressure_ratio >= 1.0:
        return 0.0
    if pressure_ratio > _EDGE:
        return _root(_EDGE) / CHOKED_ROOT * (1.0 - pressure_ratio) / LINEAR_BAND
    return _root(pressure_ratio) / CHOKED_ROOT


def angle_coefficients(throttle_deg: ArrayLike) -> NDArray[np.float64]:
    """:func:`angle_coefficient` of an array of angles [deg]."""
    c = np.cos(np.radians(np.asarray(throttle_deg, dtype=np.float64)))
    return 1.0 - ANGLE_COS * c + ANGLE_COS2 * c * c


def pressure_ratio_coefficients(
    pressure_ratio: ArrayLike, critical_ratio: float = CRITICAL_PRESSURE_RATIO
) -> NDArray[np.float64]:
    """:func:`pressure_ratio_coefficient` of an array of pressure ratios."""
    ratio = np.asarray(pressure_ratio, dtype=np.float64)
    clipped = np.clip(ratio, critical_ratio, _EDGE)
    beta2 = np.sqrt(np.maximum(clipped**LOW_EXPONENT - clipped**HIGH_EXPONENT, 0.0)) / CHOKED_ROOT
    edge = math.sqrt(_EDGE**LOW_EXPONENT - _EDGE**HIGH_EXPONENT) / CHOKED_ROOT
    beta2 = np.where(ratio > _EDGE, edge * np.clip(1.0 - ratio, 0.0, None) / LINEAR_BAND, beta2)
    return np.where(ratio <= critical_ratio, 1.0, beta2)


def root_into(
    pressure_ratio: NDArray[np.float64],
    critical_ratio: NDArray[np.float64],
    work: tuple[NDArray[np.float64], NDArray[np.float64]],
    highest_critical_ratio: float | None = None,
) -> NDArray[np.float64]:
    """beta2 * 0.7404 of every element, on the two reused ``work`` arrays (the batch
    simulator's form: the 1/0.7404 goes into its throttle coefficient).

    ``critical_ratio`` per element; ``highest_critical_ratio`` (its maximum, if the caller
    holds it) spares a reduction. The result is one of the work arrays or a new array.
    """
    w0, w1 = work
    # the root on the ratio clipped into its band, p^a as exp(a ln p); then the near-ambient
    # chord and the choked value only where an element is there
    np.maximum(pressure_ratio, critical_ratio, out=w0)
    np.minimum(w0, _EDGE, out=w0)
    np.log(w0, out=w0)
    np.multiply(w0, LOW_EXPONENT, out=w1)
    np.exp(w1, out=w1)
    w0 *= HIGH_EXPONENT
    np.exp(w0, out=w0)
    w1 -= w0
    root = np.sqrt(w1, out=w1)
    if pressure_ratio.max() > _EDGE:
        chord = root * (np.maximum(1.0 - pressure_ratio, 0.0) / LINEAR_BAND)
        root = np.where(pressure_ratio > _EDGE, chord, root)
    highest = critical_ratio.max() if highest_critical_ratio is None else highest_critical_ratio
    if pressure_ratio.min() <= highest:
        root = np.where(pressure_ratio <= critical_ratio, CHOKED_ROOT, root)
    return root
