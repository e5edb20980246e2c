"""After the classifier: one fault, two at once, or one unlike every known state (pure).

The paper's classifier (eq. 5-11) decides first. This step then tests the trimmed residuals
against the fault signatures the nominal engine predicts at the sample's operating point
(service/features/fault_signatures.py; structured residuals, Gertler 1998): for every set of
at most two of the four families, the sizes that fit best and the fit's error

    chi2 = sum_i ((r_i - rho_i(theta)) / sigma_i)^2

over the four residuals, with :data:`IsolationConfig.sigma` the spread that the model's own
errors leave on a healthy engine. The decision (docs/diagnosis.md, two faults and unknown):

- the classifier names family A and A's chi2 is within ``novelty_limit``: A, as before
  (single faults stay the classifier's: a tighter limit let a pair replace a pressure sensor
  fault of a PID log, tests/service/test_pid_log.py);
- else a pair fits (chi2 <= ``fit_limit``; the pairs with A are tried first, then the
  others) and better than every single family by at least
  ``pair_gain`` (half that while the same pair was already found in the sample before:
  hysteresis, so that its DTCs' debouncing streaks do not restart on one noisy sample), with
  each size at least the family's :data:`MIN_SIZE_PERCENT`: both families of the pair (on a
  single fault the best pair never gains that much: its second size fits to about 0);
- the classifier says no fault: a pair that fits as above (and better than no fault by
  ``pair_gain``), where the manifold's residuals alone (pressure, temperature, air flow) are
  beyond ``fit_limit`` of zero: both; else no fault while the residuals are within
  ``novelty_limit`` of zero;
- otherwise the sample is *unidentified*: unlike every single and double fault; its DTC is
  the unidentified air-path fault's (service/diagnostics/dtc_table.py).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dbc.states import FaultFamily
from service.features.fault_signatures import (
    CLOSED_GRID,
    LEAK_GRID,
    SENSOR_GAIN_RANGE,
    physical_signatures,
    sensor_residuals,
)
from service.features.nominal_engine import NominalEngine

__all__ = [
    "FAMILIES",
    "MIN_SIZE_PERCENT",
    "Fit",
    "Isolation",
    "IsolationConfig",
    "fits",
    "isolate",
    "isolate_sample",
]

Array = NDArray[np.float64]

FAMILIES = (
    FaultFamily.LEAK,
    FaultFamily.EGR,
    FaultFamily.PRESSURE_SENSOR,
    FaultFamily.TEMP_SENSOR,
)

MIN_SIZE_PERCENT = {
    FaultFamily.LEAK: 2.5,
    FaultFamily.EGR: 12.5,
    FaultFamily.PRESSURE_SENSOR: 5.0,
    FaultFamily.TEMP_SENSOR: 5.0,
}
"""The least |size| a family of a pair must have: the mode 06 limits (half the smallest
Table 1 fault), below which its monitor passes."""


@dataclass(frozen=True)
class IsolationConfig:
    """Thresholds of :func:`isolate` (docs/diagnosis.md gives the measurements behind them)."""

    sigma: tuple[float, float, float, float] = (0.01, 0.01, 0.015, 0.02)
    """Pressure, temperature, air flow, speed: the residual spread a fit may leave."""
    fit_limit: float = 9.0
    """chi2 below which a hypothesis explains the sample."""
    pair_gain: float = 6.0
    """How much lower a pair's chi2 must be than the best single family's."""
    novelty_limit: float = 36.0
    """chi2 of the classifier's own decision (or of no fault) beyond which it is unknown."""

    def __post_init__(self) -> None:
        if len(self.sigma) != 4 or not all(s > 0 for s in self.sigma):
            raise ValueError(f"isolation sigma {self.sigma!r}: four values > 0 needed")
        if not 0 < self.fit_limit <= self.novelty_limit:
            raise ValueError("isolation limits: need 0 < fit_limit <= novelty_limit")
        if self.pair_gain < 0:
            raise ValueError(f"isolation pair_gain {self.pair_gain!r} must be >= 0")


@dataclass(frozen=True)
class Fit:
    """The best fit of one set of families: its chi2 and each family's size (percent)."""

    families: frozenset[FaultFamily]
    chi2: float
    sizes: dict[FaultFamily, float]


@dataclass(frozen=True)
class Isolation:
    """What the sample shows: the faults present (family, size %; empty for no fault) or
    ``unidentified``."""

    faults: tuple[tuple[FaultFamily, float], ...]
    unidentified: bool = False
    chi2: float = 0.0
    """The chi2 of the hypothesis decided (of the classifier's when unidentified)."""

    @property
    def families(self) -> tuple[FaultFamily, ...]:
        return tuple(f for f, _ in self.faults)


def _grid() -> tuple[Array, Array]:
    leak = [0.0]
    closed = [0.0]
    leak += LEAK_GRID[1:].tolist()
    closed += [0.0] * (len(LEAK_GRID) - 1)
    leak += [0.0] * (len(CLOSED_GRID) - 1)
    closed += CLOSED_GRID[1:].tolist()
    for a, b in itertools.product(LEAK_GRID[1:], CLOSED_GRID[1:]):
        leak.append(float(a))
        closed.append(float(b))
    return np.array(leak), np.array(closed)


_LEAK, _CLOSED = _grid()
_PHYSICAL = {
    frozenset(): (_LEAK == 0) & (_CLOSED == 0),
    frozenset({FaultFamily.LEAK}): (_LEAK > 0) & (_CLOSED == 0),
    frozenset({FaultFamily.EGR}): (_LEAK == 0) & (_CLOSED > 0),
    frozenset({FaultFamily.LEAK, FaultFamily.EGR}): (_LEAK > 0) & (_CLOSED > 0),
}


_SENSORS = frozenset({FaultFamily.PRESSURE_SENSOR, FaultFamily.TEMP_SENSOR})


def fits(
    engine: NominalEngine,
    x_raw: ArrayLike,
    trimmed: ArrayLike,
    sigma: tuple[float, float, float, float],
    *,
    ambient_pressure_bar: float | None = None,
    ambient_temperature_k: float | None = None,
    only: frozenset[FaultFamily] | None = None,
) -> dict[frozenset[FaultFamily], Fit]:
    """The best fit of no fault, of each family and of each pair to the trimmed residuals of
    the raw sample ``[alpha, p, T, n]``; ``only``: that one set of families, from the grid
    rows it needs alone (the rows are independent: the same fit, at a fraction of the cost)."""
    x = np.asarray(x_raw, dtype=np.float64)
    r = np.asarray(trimmed, dtype=np.float64)
    alpha, n = float(x[0]), float(x[3])
    amb = {
        "ambient_pressure_bar": ambient_pressure_bar,
        "ambient_temperature_k": ambient_temperature_k,
    }
    rows = (
        np.ones(len(_LEAK), dtype=bool)
        if only is None
        else _PHYSICAL[only & frozenset({FaultFamily.LEAK, FaultFamily.EGR})]
    )
    leak, closed = _LEAK[rows], _CLOSED[rows]
    sig = physical_signatures(engine, alpha, n, leak, closed, **amb)
    lo, hi = SENSOR_GAIN_RANGE
    k_p = np.clip((1.0 + r[0]) / (1.0 + sig.pressure_residual), lo, hi)
    k_t = np.clip((1.0 + r[1]) / (1.0 + sig.temperature_residual), lo, hi)
    ones = np.ones_like(k_p)
    scale = np.asarray(sigma)
    out: dict[frozenset[FaultFamily], Fit] = {}
    for sensors, (gain_p, gain_t) in (
        (frozenset(), (ones, ones)),
        (frozenset({FaultFamily.PRESSURE_SENSOR}), (k_p, ones)),
        (frozenset({FaultFamily.TEMP_SENSOR}), (ones, k_t)),
        (frozenset({FaultFamily.PRESSURE_SENSOR, FaultFamily.TEMP_SENSOR}), (k_p, k_t)),
    ):
        if only is not None and sensors != only & _SENSORS:
            continue
        rho = sensor_residuals(engine, alpha, n, sig, gain_p, gain_t, **amb)
        chi2 = np.sum(((r - rho) / scale) ** 2, axis=-1)
        for physical, physical_rows in _PHYSICAL.items():
            families = physical | sensors
            if len(families) > 2 or (only is not None and families != only):
                continue
            subset = physical_rows[rows]
            index = np.flatnonzero(subset)[int(np.argmin(chi2[subset]))]
            sizes: dict[FaultFamily, float] = {}
            if FaultFamily.LEAK in families:
                sizes[FaultFamily.LEAK] = 100.0 * float(leak[index])
            if FaultFamily.EGR in families:
                sizes[FaultFamily.EGR] = 100.0 * float(closed[index])
            if FaultFamily.PRESSURE_SENSOR in families:
                sizes[FaultFamily.PRESSURE_SENSOR] = 100.0 * (float(gain_p[index]) - 1.0)
            if FaultFamily.TEMP_SENSOR in families:
                sizes[FaultFamily.TEMP_SENSOR] = 100.0 * (float(gain_t[index]) - 1.0)
            out[families] = Fit(families, float(chi2[index]), sizes)
    return out


def _significant(fit: Fit) -> bool:
    return all(abs(size) >= MIN_SIZE_PERCENT[f] for f, size in fit.sizes.items())


def isolate(
    classified: FaultFamily | None,
    all_fits: dict[frozenset[FaultFamily], Fit],
    config: IsolationConfig,
    previous_pair: frozenset[FaultFamily] | None = None,
    manifold_chi2: float | None = None,
) -> Isolation:
    """The decision of the module docstring; ``classified`` is the classifier's family (None:
    its input was unknown), ``previous_pair`` the pair found in the sample before (if any),
    ``manifold_chi2`` no fault's chi2 over the pressure, temperature and air-flow residuals
    alone (None: not checked)."""
    singles = [all_fits[frozenset({f})] for f in FAMILIES]
    pairs = [fit for fit in all_fits.values() if len(fit.families) == 2 and _significant(fit)]
    best_single = min(fit.chi2 for fit in singles)
    none_chi2 = all_fits[frozenset()].chi2

    def pair_found() -> Fit | None:
        # The pairs with the classifier's family first: it stays the first decision.
        preferred = [fit for fit in pairs if classified in fit.families]
        for candidates in (preferred, pairs):
            if not candidates:
                continue
            best = min(candidates, key=lambda fit: fit.chi2)
            gain = config.pair_gain * (0.5 if best.families == previous_pair else 1.0)
            if best.chi2 <= config.fit_limit and best.chi2 + gain <= min(best_single, none_chi2):
                return best
        return None

    def report(fit: Fit) -> Isolation:
        faults = tuple((f, fit.sizes[f]) for f in FAMILIES if f in fit.families)
        return Isolation(faults, chi2=fit.chi2)

    # Where the classifier saw no fault, a pair must show in the manifold's residuals: a load
    # change moves the speed residual alone, and a leak with a pressure sensor reading high
    # explains that too (measured on the fault-free drives of bench.fault_pair_cells).
    quiet = manifold_chi2 is not None and manifold_chi2 < config.fit_limit
    if classified is FaultFamily.NONE:
        pair = None if quiet else pair_found()
        if pair is not None:
            return report(pair)
        if none_chi2 <= config.novelty_limit:
            return Isolation((), chi2=none_chi2)
        return Isolation((), True, none_chi2)
    if classified is None:
        pair = None if quiet else pair_found()
        if pair is not None:
            return report(pair)
        best = min(singles, key=lambda fit: fit.chi2)
        if best.chi2 <= config.fit_limit and _significant(best):
            return report(best)
        if none_chi2 <= config.fit_limit:
            return Isolation((), chi2=none_chi2)
        return Isolation((), True, min(best.chi2, none_chi2))
    own = all_fits[frozenset({classified})]
    if own.chi2 <= config.novelty_limit:
        return report(own)
    pair = pair_found()
    if pair is not None:
        return report(pair)
    return Isolation((), True, own.chi2)


def isolate_sample(
    engine: NominalEngine,
    x_raw: ArrayLike,
    trimmed: ArrayLike,
    classified: FaultFamily | None,
    config: IsolationConfig,
    previous_pair: frozenset[FaultFamily] | None = None,
    *,
    ambient_pressure_bar: float | None = None,
    ambient_temperature_k: float | None = None,
) -> Isolation:
    """:func:`isolate` on one sample; the grid search (about 5 ms) is skipped where the
    classifier says no fault and the residuals' chi2 is below ``pair_gain`` (no pair can then
    beat no fault by that much), and narrowed to the classified family's own fit where that
    fit is within ``novelty_limit`` (then it alone decides)."""
    r = np.asarray(trimmed, dtype=np.float64)
    terms = (r / np.asarray(config.sigma)) ** 2
    none_chi2 = float(np.sum(terms))
    if classified is FaultFamily.NONE and none_chi2 < config.pair_gain:  # no pair can beat it
        return Isolation((), chi2=none_chi2)

    def fit(only: frozenset[FaultFamily] | None = None) -> dict[frozenset[FaultFamily], Fit]:
        return fits(
            engine,
            x_raw,
            r,
            config.sigma,
            ambient_pressure_bar=ambient_pressure_bar,
            ambient_temperature_k=ambient_temperature_k,
            only=only,
        )

    if classified is not None and classified is not FaultFamily.NONE:
        # The classifier's family stands while its own fit is within the novelty limit
        # (isolate): that one fit decides, from its own grid rows (a fault's every sample).
        hypothesis = frozenset({classified})
        own = fit(hypothesis)[hypothesis]
        if own.chi2 <= config.novelty_limit:
            return Isolation(((classified, own.sizes[classified]),), chi2=own.chi2)
    all_fits = fit()
    return isolate(classified, all_fits, config, previous_pair, float(np.sum(terms[:3])))
