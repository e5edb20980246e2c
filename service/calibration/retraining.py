"""The classifier for a calibrated engine: trained on simulated data over its drives' range.

The second half of ``fdi-service calibrate`` (docs/commissioning.md, "Training on the
calibrated engine"): the fitted nominal engine in the simulator
(:func:`~service.calibration.training_set.simulated_engine`), the training sets chosen over
the drives' quasi-steady (throttle, speed) samples, the batch simulator, then the training of
``fdi-service train --features residual`` through the residual front end that the settings
give (so that whatever the settings make of the residuals, the training data get too).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from service.assembly import nominal_engine, residual_front_end
from service.calibration.training_set import (
    build_training_data,
    operating_points,
    simulated_engine,
    training_spec,
)
from service.classifier.online import OnlineClassifier
from service.classifier.training import train_classifier
from service.settings import ServiceSettings
from simulator.datasets import ENVELOPE_SETTLE_S

__all__ = ["Retraining", "retrain", "training_runs"]


@dataclass
class Retraining:
    """The trained classifier and what the report says of its training."""

    classifier: OnlineClassifier
    info: dict[str, Any]


def training_runs(sets: int) -> int:
    """Engine runs of a training data set of ``sets`` sets (one per Table 1 state)."""
    return sets * 17


def retrain(
    settings: ServiceSettings,
    throttle_deg: ArrayLike,
    speed_krpm: ArrayLike,
    closed_deg: float,
    *,
    max_sets: int | None = None,
    seed: int = 0,
    hidden: int = 60,
    progress: Callable[[int], object] | None = None,
    on_spec: Callable[[int], object] | None = None,
) -> Retraining:
    """Train the residual classifier for the engine of ``settings`` (their nominal engine:
    the fitted one) over the quasi-steady samples' (throttle, speed) region.
    ``on_spec(runs)`` is told how many runs will be simulated, ``progress(k)`` as k end."""
    started = time.perf_counter()
    engine = nominal_engine(settings)
    params = simulated_engine(engine)
    points = operating_points(params, throttle_deg, speed_krpm)
    spec = training_spec(points, closed_deg, max_sets=max_sets, sample_s=settings.sample_period_s)
    if on_spec is not None:
        on_spec(training_runs(len(spec.sets)))
    data = build_training_data(params, spec, seed=seed, progress=progress)
    simulated = time.perf_counter()
    classifier = train_classifier(
        data,
        (),
        n_hidden=hidden,
        seed=seed,
        features="residual",
        engine=engine,
        settle_s=ENVELOPE_SETTLE_S,
        front_end=lambda: residual_front_end(settings),
    )
    classifier.provenance["dataset_description"] = spec.description
    info = {
        "points": [
            {
                "throttle_deg": p.throttle_deg,
                "engine_speed_krpm": p.speed_krpm,
                "load_factor": round(p.load_factor, 3),
            }
            for p in points
        ],
        "sets": [s.description for s in spec.sets],
        "runs": training_runs(len(spec.sets)),
        "rows": len(data.X),
        "training_rows": classifier.provenance["training_rows"],
        "throttle_deg": [
            round(float(np.min(data.X[:, 0])), 2),
            round(float(np.max(data.X[:, 0])), 2),
        ],
        "engine_speed_krpm": [
            round(float(np.min(data.X[:, 3])), 3),
            round(float(np.max(data.X[:, 3])), 3),
        ],
        "manifold_pressure_bar": [
            round(float(np.min(data.X[:, 1])), 3),
            round(float(np.max(data.X[:, 1])), 3),
        ],
        "simulation_s": round(simulated - started, 1),
        "training_s": round(time.perf_counter() - simulated, 1),
        "hidden_nodes": hidden,
        "seed": seed,
    }
    return Retraining(classifier, info)
