"""The calibration's report (residual spread by operating region, range covered) and its
refusals (pure: the command writes nothing when :func:`check` refuses).

Regions of a quasi-steady sample (throttle alpha, pressure p, speed n; the closed position is
the lowest quasi-steady throttle signal of the drives):

- ``idle``: throttle within :data:`CLOSED_BAND_DEG` of closed, speed below 1.2 krpm;
- ``closed throttle``: the same throttle at a higher speed (coasting, fuel cut);
- ``part load``: throttle open, p below :data:`HIGH_LOAD_RATIO` of ambient;
- ``high load``: throttle open, p at or above it.

Refusal rules (:func:`check`), each naming what is missing:

- too short: under :data:`MIN_RUNNING_S` of running engine, or under :data:`MIN_STEADY`
  quasi-steady samples, over all drives;
- too little covered: fewer than :data:`MIN_REGION` quasi-steady samples at idle or at part
  load (high load and coasting are reported; the tables hold their edge values there);
- not healthy: the fitted pressure residual's p5-p95 spread wider than :data:`MAX_SPREAD`,
  or the median pressure residual of drives (or, within one drive, of its halves) differing
  by more than :data:`MAX_OFFSET_DRIFT` (a fault that appears, or a sensor that drifts; a
  fault present all along in every drive is absorbed by the fit and cannot be seen here).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from service.calibration.fit import EngineFit
from service.calibration.samples import Drive
from service.features.residuals import ResidualFrontEnd

__all__ = [
    "CLOSED_BAND_DEG",
    "HIGH_LOAD_RATIO",
    "MAX_OFFSET_DRIFT",
    "MAX_SPREAD",
    "MIN_REGION",
    "MIN_RUNNING_S",
    "MIN_STEADY",
    "REGIONS",
    "SPEED_BANDS_KRPM",
    "CalibrationRefused",
    "CalibrationReport",
    "build_report",
    "check_input",
    "regions_of",
]

Array = NDArray[np.float64]

MIN_RUNNING_S = 600.0
MIN_STEADY = 200
MIN_REGION = 40
MAX_SPREAD = 0.25
MAX_OFFSET_DRIFT = 0.08
CLOSED_BAND_DEG = 1.5
HIGH_LOAD_RATIO = 0.7
IDLE_MAX_KRPM = 1.2
REGIONS = ("idle", "closed throttle", "part load", "high load")
REQUIRED_REGIONS = ("idle", "part load")
SPEED_BANDS_KRPM = (0.0, 1.0, 1.5, 2.0, 3.0, 4.0, 9.0)


class CalibrationRefused(ValueError):
    """The drives cannot calibrate an engine; the message says what is missing."""


def regions_of(x_raw: Array, closed_deg: float, ambient_pressure_bar: float) -> list[str]:
    alpha, p, n = x_raw[:, 0], x_raw[:, 1], x_raw[:, 3]
    closed = alpha <= closed_deg + CLOSED_BAND_DEG
    out = np.where(
        closed,
        np.where(n < IDLE_MAX_KRPM, "idle", "closed throttle"),
        np.where(p < HIGH_LOAD_RATIO * ambient_pressure_bar, "part load", "high load"),
    )
    return [str(v) for v in out]


def check_input(drives: Sequence[Drive], steady_x: Array) -> None:
    """Refuse drives too short or covering too little (before any fit)."""
    running = sum(d.running_s for d in drives)
    names = ", ".join(d.name for d in drives)
    if running < MIN_RUNNING_S:
        raise CalibrationRefused(
            f"the drives are too short: {running:.0f} s of running engine in {names}; "
            f"a calibration needs {MIN_RUNNING_S:.0f} s (10 min) of healthy driving"
        )
    if len(steady_x) < MIN_STEADY:
        raise CalibrationRefused(
            f"too few quasi-steady samples: {len(steady_x)} in {names} ({running:.0f} s "
            f"running); a calibration needs {MIN_STEADY}: drive with the throttle held "
            "steady for a few seconds at a time, and idle"
        )
    closed = float(np.min(steady_x[:, 0]))
    ambient = float(np.max(steady_x[:, 1]))
    regions = regions_of(steady_x, closed, max(ambient, 0.9))
    counts = {r: regions.count(r) for r in REGIONS}
    for region in REQUIRED_REGIONS:
        if counts[region] < MIN_REGION:
            raise CalibrationRefused(
                f"the drives cover too little: {counts[region]} quasi-steady samples at "
                f"{region} in {names}; a calibration needs {MIN_REGION} there "
                f"({', '.join(f'{r} {c}' for r, c in counts.items())})"
            )


@dataclass
class CalibrationReport:
    """The fit, as the JSON file and the plot show it."""

    engine: dict[str, Any]
    fit: dict[str, Any]
    drives: list[dict[str, Any]]
    regions: dict[str, dict[str, Any]]
    speed_bands: dict[str, dict[str, Any]]
    covered: dict[str, Any]
    residuals: dict[str, list[float]] = field(default_factory=dict, repr=False)
    training: dict[str, Any] | None = None
    """The classifier's training on the calibrated engine (``fdi-service calibrate``)."""

    def to_dict(self) -> dict[str, Any]:
        out = {
            "engine": self.engine,
            "fit": self.fit,
            "drives": self.drives,
            "regions": self.regions,
            "speed_bands": self.speed_bands,
            "covered": self.covered,
        }
        if self.training is not None:
            out["training"] = self.training
        return out


def _spread(values: Array) -> dict[str, Any]:
    if len(values) == 0:
        return {"samples": 0}
    p5, p50, p95 = np.percentile(values, [5, 50, 95])
    return {
        "samples": len(values),
        "p5_percent": round(100 * float(p5), 2),
        "median_percent": round(100 * float(p50), 2),
        "p95_percent": round(100 * float(p95), 2),
    }


def _group(r: Array, mask: NDArray[np.bool_]) -> dict[str, Any]:
    return {"pressure": _spread(r[mask, 0]), "air_flow": _spread(r[mask, 2])}


def build_report(drives: Sequence[Drive], fit: EngineFit, elapsed_s: float) -> CalibrationReport:
    """Residuals of the fitted engine on every drive's quasi-steady samples, by region and
    speed band, per drive, and the range covered; raises :class:`CalibrationRefused` when
    they do not look healthy (module docstring)."""
    front_end = ResidualFrontEnd(fit.engine)
    engine = fit.engine
    per_drive: list[dict[str, Any]] = []
    all_x: list[Array] = []
    all_r: list[Array] = []
    offsets: list[tuple[str, float]] = []
    for drive in drives:
        x = drive.x_raw[drive.steady]
        r = front_end.static_residuals(x) if len(x) else np.zeros((0, 4))
        all_x.append(x)
        all_r.append(r)
        entry: dict[str, Any] = {
            "path": str(drive.path),
            "running_s": drive.running_s,
            "steady_samples": len(x),
            "pressure": _spread(r[:, 0]),
            "temperature_k": _spread(r[:, 1] * engine.mixing_temperature_k),
        }
        per_drive.append(entry)
        if len(x) >= MIN_REGION:
            offsets.append((drive.name, float(np.median(r[:, 0]))))
            if len(drives) == 1:
                half = len(x) // 2
                offsets.append((f"{drive.name} (first half)", float(np.median(r[:half, 0]))))
                offsets.append((f"{drive.name} (second half)", float(np.median(r[half:, 0]))))
    x_all = np.concatenate(all_x)
    r_all = np.concatenate(all_r)
    closed = float(np.min(x_all[:, 0]))
    labels = np.asarray(regions_of(x_all, closed, engine.ambient_pressure_bar))
    regions = {name: _group(r_all, labels == name) for name in REGIONS}
    bands: dict[str, dict[str, Any]] = {}
    n = x_all[:, 3]
    for low, high in zip(SPEED_BANDS_KRPM, SPEED_BANDS_KRPM[1:], strict=False):
        bands[f"{1000 * low:.0f}-{1000 * high:.0f} rpm"] = _group(r_all, (n >= low) & (n < high))
    p5, p95 = np.percentile(r_all[:, 0], [5, 95])
    names = ", ".join(d.name for d in drives)
    if p95 - p5 > MAX_SPREAD:
        raise CalibrationRefused(
            f"the drives do not look healthy: the fitted manifold pressure residual spreads "
            f"{100 * p5:+.1f} % to {100 * p95:+.1f} % (p5-p95) over {names}, wider than "
            f"{100 * MAX_SPREAD:.0f} %: a fault present part of the time, or signals that "
            "are not the engine's"
        )
    if len(offsets) >= 2:
        low_name, low_value = min(offsets, key=lambda o: o[1])
        high_name, high_value = max(offsets, key=lambda o: o[1])
        if high_value - low_value > MAX_OFFSET_DRIFT:
            raise CalibrationRefused(
                f"the drives do not look healthy: the median manifold pressure residual "
                f"drifts from {100 * low_value:+.1f} % ({low_name}) to "
                f"{100 * high_value:+.1f} % ({high_name}), more than "
                f"{100 * MAX_OFFSET_DRIFT:.0f} points: a fault that comes or goes, or a "
                "sensor drifting"
            )
    covered = {
        "throttle_deg": [round(float(np.min(x_all[:, 0])), 2), round(float(x_all[:, 0].max()), 2)],
        "manifold_pressure_bar": [
            round(float(x_all[:, 1].min()), 3),
            round(float(x_all[:, 1].max()), 3),
        ],
        "engine_speed_krpm": [round(float(n.min()), 3), round(float(n.max()), 3)],
        "intake_temperature_k": [
            round(float(x_all[:, 2].min()), 1),
            round(float(x_all[:, 2].max()), 1),
        ],
        "closed_throttle_deg": round(closed, 2),
        "steady_share": round(
            len(x_all) / max(1, sum(int(np.isfinite(d.x_raw[:, 3]).sum()) for d in drives)), 3
        ),
    }
    fit_info = {
        "samples": fit.samples,
        "cost": fit.cost,
        "evaluations": fit.iterations,
        "ambient_pressure": fit.ambient_pressure_from,
        "ambient_temperature": "fitted: T_mix at the median intake temperature (no ambient signal)",
        "pressure": _spread(r_all[:, 0]),
        "air_flow": _spread(r_all[:, 2]),
        "seconds": round(elapsed_s, 2),
    }
    return CalibrationReport(
        engine.model_dump(),
        fit_info,
        per_drive,
        regions,
        bands,
        covered,
        {
            "throttle_deg": x_all[:, 0].tolist(),
            "engine_speed_krpm": n.tolist(),
            "manifold_pressure_bar": x_all[:, 1].tolist(),
            "pressure": r_all[:, 0].tolist(),
        },
    )
