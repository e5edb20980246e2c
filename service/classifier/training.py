"""Off-line training of the RBF classifier on a labelled data set (pure: no I/O).

The data set is anything shaped like the simulator's ``Dataset`` (rows of the four
measurements, their Table 1 state, the set each row belongs to, the no-fault reference): the
classifier does not depend on the simulator, so a data set recorded on a real engine trains it
the same way.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping, Sequence
from typing import Any, Protocol

import numpy as np

from service.classifier.normalisation import SteadyStateNormaliser
from service.classifier.online import OnlineClassifier
from service.classifier.rbf import RBFClassifier

__all__ = ["TrainingData", "train_classifier"]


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
) -> OnlineClassifier:
    """Fit the network on the sets of ``dataset`` not in ``test_sets`` (pure: no I/O)."""
    present = set(np.unique(dataset.set_id).tolist())
    unknown = sorted(set(test_sets) - present)
    if unknown:
        raise ValueError(f"test sets {unknown} are not in the data set (sets {sorted(present)})")
    train = dataset.subset(sorted(present - set(test_sets)))
    if len(train) == 0:
        raise ValueError("no training rows left after holding out the test sets")
    normaliser = SteadyStateNormaliser.from_values(dataset.reference)
    network = RBFClassifier(n_hidden=n_hidden, p_nearest=p_nearest, random_state=seed)
    network.fit(normaliser.normalise(train.X), train.state)
    classifier = OnlineClassifier(
        network, normaliser, residual_window=residual_window, threshold=threshold
    )
    classifier.provenance = {
        "dataset": dataset.name,
        "dataset_seed": dataset.meta.get("seed"),
        "dataset_noise_fraction": dataset.meta.get("noise_fraction"),
        "dataset_period_mean_s": dataset.meta.get("period_mean_s"),
        "training_sets": sorted(present - set(test_sets)),
        "test_sets": sorted(test_sets),
        "training_rows": len(train),
        "training_sha256": hashlib.sha256(
            np.ascontiguousarray(train.X).tobytes() + train.state.astype("<i8").tobytes()
        ).hexdigest(),
    }
    return classifier
