"""Off-line training of the RBF classifier on a labelled data set (pure: no I/O).

The data set is anything shaped like the simulator's ``Dataset`` (rows of the four
measurements, their Table 1 state, the set each row belongs to, the no-fault reference): the
classifier does not depend on the simulator, so a data set recorded on a real engine trains it
the same way.

``features="residual"`` trains on the residual front end's outputs instead
(``service.features.residuals``): each run of the data set (a set and state, rows in time
order) goes through a fresh front end as the service would run it, and the first
``settle_s`` seconds of each run, where the front end's speed model is still settling from
the run's first sample, are left out.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Protocol

import numpy as np

from service.classifier.normalisation import (
    FEATURES,
    Normaliser,
    ResidualScaler,
    SteadyStateNormaliser,
)
from service.classifier.online import OnlineClassifier
from service.classifier.rbf import RBFClassifier
from service.features.nominal_engine import NominalEngine
from service.features.residuals import ResidualFrontEnd

__all__ = ["FrontEndFactory", "TrainingData", "residual_rows", "train_classifier"]

FrontEndFactory = Callable[[], ResidualFrontEnd]
"""Makes a fresh residual front end (for the runs of one length)."""


class TrainingData(Protocol):
    """What training reads of a data set (``simulator.datasets.Dataset`` is one)."""

    @property
    def name(self) -> str: ...

    @property
    def meta(self) -> Mapping[str, Any]: ...

    @property
    def X(self) -> np.ndarray: ...

    @property
    def state(self) -> np.ndarray: ...

    @property
    def set_id(self) -> np.ndarray: ...

    @property
    def t_s(self) -> np.ndarray: ...

    @property
    def reference(self) -> np.ndarray: ...

    def subset(self, set_ids: Sequence[int]) -> TrainingData: ...

    def __len__(self) -> int: ...


def train_classifier(
    dataset: TrainingData,
    test_sets: Sequence[int] = (),
    *,
    n_hidden: int = 60,
    p_nearest: int = 2,
    seed: int = 0,
    residual_window: int = 1,
    threshold: float = 0.5,
    features: str = "raw",
    engine: NominalEngine | None = None,
    settle_s: float = 8.0,
    front_end: FrontEndFactory | None = None,
) -> OnlineClassifier:
    """Fit the network on the sets of ``dataset`` not in ``test_sets`` (pure: no I/O), on
    the raw measurements or on their residuals against ``engine`` (module docstring), each
    run through a fresh ``front_end()`` if given (the one the service builds from its
    settings, ``service.assembly.residual_front_end``)."""
    if features not in FEATURES:
        raise ValueError(f"features {features!r} is neither 'raw' nor 'residual'")
    present = set(np.unique(dataset.set_id).tolist())
    unknown = sorted(set(test_sets) - present)
    if unknown:
        raise ValueError(f"test sets {unknown} are not in the data set (sets {sorted(present)})")
    train = dataset.subset(sorted(present - set(test_sets)))
    if len(train) == 0:
        raise ValueError("no training rows left after holding out the test sets")
    normaliser: Normaliser
    if features == "raw":
        normaliser = SteadyStateNormaliser.from_values(dataset.reference)
        inputs, labels = train.X, train.state
    else:
        normaliser = ResidualScaler()
        inputs, labels, _ = residual_rows(
            train, engine or NominalEngine(), settle_s, front_end=front_end
        )
    network = RBFClassifier(n_hidden=n_hidden, p_nearest=p_nearest, random_state=seed)
    network.fit(normaliser.normalise(inputs), labels)
    classifier = OnlineClassifier(
        network,
        normaliser,
        residual_window=residual_window,
        threshold=threshold,
        family_test=features == "residual",
    )
    classifier.provenance = {
        "dataset": dataset.name,
        "dataset_seed": dataset.meta.get("seed"),
        "dataset_noise_fraction": dataset.meta.get("noise_fraction"),
        "dataset_period_mean_s": dataset.meta.get("period_mean_s"),
        "training_sets": sorted(present - set(test_sets)),
        "test_sets": sorted(test_sets),
        "features": features,
        "settle_s": settle_s if features == "residual" else None,
        "training_rows": len(labels),
        "training_sha256": hashlib.sha256(
            np.ascontiguousarray(train.X).tobytes() + train.state.astype("<i8").tobytes()
        ).hexdigest(),
    }
    return classifier


def _set_ambients(meta: Mapping[str, Any], engine: NominalEngine) -> dict[int, tuple[float, float]]:
    """Each set's ambient (p_a bar, T_a K) where the data set's metadata gives one
    (``simulator.datasets.SetSpec.ambient_meta``; the rest: the nominal engine's)."""
    out = {}
    for entry in meta.get("sets") or ():
        if "ambient_pressure_bar" in entry or "ambient_temperature_k" in entry:
            out[int(entry["set_id"])] = (
                float(entry.get("ambient_pressure_bar", engine.ambient_pressure_bar)),
                float(entry.get("ambient_temperature_k", engine.ambient_temperature_k)),
            )
    return out


def residual_rows(
    dataset: TrainingData,
    engine: NominalEngine,
    settle_s: float = 8.0,
    period_s: float | None = None,
    *,
    front_end: FrontEndFactory | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The residual rows of every run of ``dataset`` after its first ``settle_s`` seconds,
    their states and set ids. A run is a block of rows of one set and state in time order;
    runs of equal length go through one front end together (one row per run): a fresh
    ``front_end()`` if given, else one on ``engine`` at the period."""
    period = float(period_s or dataset.meta.get("sample_s") or 0.5)
    X, state, set_id, t = dataset.X, dataset.state, dataset.set_id, dataset.t_s
    starts = np.flatnonzero(
        np.r_[True, (state[1:] != state[:-1]) | (set_id[1:] != set_id[:-1]) | (t[1:] <= t[:-1])]
    )
    bounds = list(zip(starts.tolist(), [*starts[1:].tolist(), len(X)], strict=True))
    ambient = _set_ambients(dataset.meta, engine)
    out_r, out_y, out_set = [], [], []
    for length in sorted({b - a for a, b in bounds}):
        group = [a for a, b in bounds if b - a == length]
        index = np.array(group)[:, None] + np.arange(length)[None, :]  # runs x rows
        runs = ResidualFrontEnd(engine, period_s=period) if front_end is None else front_end()
        if not ambient:  # every set at the engine's ambient: the front end as before
            residuals = np.stack([runs(X[index[:, k]]) for k in range(length)], axis=1)
        else:
            nominal = (engine.ambient_pressure_bar, engine.ambient_temperature_k)
            at = [ambient.get(int(s), nominal) for s in set_id[index[:, 0]]]
            pa, ta = np.array([a[0] for a in at]), np.array([a[1] for a in at])
            residuals = np.stack([runs(X[index[:, k]], pa, ta) for k in range(length)], axis=1)
        keep = t[index] - t[index[:, :1]] >= settle_s
        out_r.append(residuals[keep])
        out_y.append(state[index][keep])
        out_set.append(set_id[index][keep])
    if not out_r:
        return np.zeros((0, 4)), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    return np.concatenate(out_r), np.concatenate(out_y), np.concatenate(out_set)
