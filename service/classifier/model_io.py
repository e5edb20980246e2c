"""Saving and loading an on-line classifier: one ``.npz`` file holding the network's arrays
(float64, exact) and a JSON metadata member (format version, hyper-parameters, normalisation
constants, the Table 1 state table, the on-line settings and where the model came from).

Writes are atomic (infra/atomic_file.py: a temporary file in the same directory, fsync,
``os.replace``, directory fsync). Any problem on load raises ``ModelFileError`` naming the file
and what is wrong.
"""

from __future__ import annotations

import json
import os
import zipfile
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from dbc.states import STATES
from infra.atomic_file import atomic_path
from service.classifier.normalisation import Normaliser, ResidualScaler, SteadyStateNormaliser
from service.classifier.online import OnlineClassifier
from service.classifier.rbf import RBFClassifier

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "ModelFileError",
    "default_model_path",
    "load_model",
    "save_model",
]

FORMAT = "airpath-fdi-rbf-classifier"
FORMAT_VERSION = 1
_ARRAYS = ("classes", "centres", "widths", "initial_widths", "weights", "covariance", "history")


MODEL_NAMES = {"residual": "residual_model.npz", "raw": "raw_model.npz"}
"""The shipped models (docs/classifier.md, "The shipped models"): the residual front end's
4:60:17 trained on the ``envelope-ambient`` data set (the service's default), and the paper's raw
inputs' 4:300:17 trained on ``sec5`` as the service samples it."""


def default_model_path(features: str = "residual") -> Path:
    """The shipped model for ``features`` (``"residual"``, the default, or ``"raw"``)."""
    try:
        name = MODEL_NAMES[features]
    except KeyError:
        raise ValueError(f"features {features!r} is neither 'raw' nor 'residual'") from None
    return Path(str(resources.files("service.classifier") / "data" / name))


class ModelFileError(ValueError):
    """A model file cannot be read: the message names the file and the problem."""

    def __init__(self, path: str | os.PathLike[str], problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"model file {str(path)!r}: {problem}")


def state_table() -> list[dict[str, Any]]:
    """Table 1 as stored in the metadata."""
    return [
        {
            "index": s.index,
            "slug": s.slug,
            "name": s.name,
            "family": s.family.value,
            "magnitude": s.magnitude,
            "size_percent": s.size_percent,
        }
        for s in STATES
    ]


def _normalisation_meta(normaliser: Normaliser) -> dict[str, Any]:
    if isinstance(normaliser, ResidualScaler):
        return {"names": list(normaliser.names), "scales": list(normaliser.scales)}
    return {"names": list(normaliser.names), "steady_state": list(normaliser.steady_state)}


def _normaliser_from_meta(features: object, norm: dict[str, Any]) -> Normaliser:
    """The normaliser of a model file's metadata (files before ``features`` are raw)."""
    if features == "residual":
        return ResidualScaler(tuple(norm["scales"]), tuple(norm["names"]))
    if features == "raw":
        return SteadyStateNormaliser(tuple(norm["steady_state"]), tuple(norm["names"]))
    raise ValueError(f"features {features!r} is neither 'raw' nor 'residual'")


def save_model(
    classifier: OnlineClassifier,
    path: str | os.PathLike[str],
    provenance: dict[str, Any] | None = None,
) -> Path:
    """Write ``classifier`` (its network, adapted state and settings) to ``path`` atomically."""
    network = classifier.network
    network.check_is_fitted()
    meta: dict[str, Any] = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "hyper_parameters": network.get_params(),
        "training_radius": network.training_radius_,
        "features": classifier.features,
        "normalisation": _normalisation_meta(classifier.normaliser),
        "online": {
            "residual_window": classifier.residual_window,
            "threshold": classifier.threshold,
            "adapt": classifier.adapt,
            "novelty_factor": classifier.novelty_factor,
            "confident_learning": classifier.confident_learning,
            "family_test": classifier.family_test,
            "samples_seen": classifier.samples_seen,
        },
        "states": state_table(),
        "provenance": provenance if provenance is not None else classifier.provenance,
    }
    blob = np.frombuffer(json.dumps(meta, indent=1, sort_keys=True).encode(), dtype=np.uint8)
    target = Path(path)
    with atomic_path(target) as temporary, open(temporary, "wb") as fh:
        np.savez(
            fh,
            metadata=blob,
            classes=network.classes_,
            centres=network.centres_,
            widths=network.widths_,
            initial_widths=network.initial_widths_,
            weights=network.weights_,
            covariance=network.covariance_,
            history=classifier.history,
        )
    return target


def _read(path: Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    if not path.is_file():
        raise ModelFileError(path, "no such file")
    try:
        with np.load(path, allow_pickle=False) as npz:
            missing = [name for name in ("metadata", *_ARRAYS) if name not in npz.files]
            if missing:
                raise ModelFileError(path, f"not a classifier model: missing {', '.join(missing)}")
            damaged = npz.zip.testzip()  # checks every member's CRC
            if damaged is not None:
                raise ModelFileError(path, f"corrupt: member {damaged!r} fails its CRC check")
            arrays = {name: np.array(npz[name]) for name in _ARRAYS}
            raw = bytes(np.asarray(npz["metadata"], dtype=np.uint8))
    except ModelFileError:
        raise
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError) as exc:
        raise ModelFileError(path, f"truncated or corrupt ({type(exc).__name__}: {exc})") from exc
    try:
        meta = json.loads(raw.decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelFileError(path, f"metadata is not valid JSON ({exc})") from exc
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ModelFileError(path, f"not a {FORMAT} file")
    version = meta.get("format_version")
    if version != FORMAT_VERSION:
        raise ModelFileError(
            path,
            f"format version {version!r} is not supported (this program reads {FORMAT_VERSION})",
        )
    return meta, arrays


def load_model(path: str | os.PathLike[str]) -> OnlineClassifier:
    """Read a model written by ``save_model``; raises ``ModelFileError`` on any problem."""
    source = Path(path)
    meta, arrays = _read(source)
    if meta.get("states") != state_table():
        raise ModelFileError(source, "its state table differs from Table 1 of this program")
    try:
        network = RBFClassifier(**meta["hyper_parameters"])
        n_hidden = int(network.n_hidden)
        centres = arrays["centres"]
        n_inputs = centres.shape[1] if centres.ndim == 2 else -1
        n_classes = len(STATES)
        expected = {
            "classes": (n_classes,),
            "centres": (n_hidden, n_inputs),
            "widths": (n_hidden,),
            "initial_widths": (n_hidden,),
            "weights": (n_classes, n_hidden),
            "covariance": (n_hidden, n_hidden),
        }
        for name, shape in expected.items():
            if arrays[name].shape != shape:
                raise ModelFileError(
                    source, f"array {name!r} has shape {arrays[name].shape}, expected {shape}"
                )
        for name in _ARRAYS:
            if name != "classes" and not np.all(np.isfinite(arrays[name])):
                raise ModelFileError(source, f"array {name!r} holds non-finite values")
        network.classes_ = arrays["classes"].astype(np.int64)
        network.centres_ = arrays["centres"].astype(np.float64)
        network.widths_ = arrays["widths"].astype(np.float64)
        network.initial_widths_ = arrays["initial_widths"].astype(np.float64)
        network.weights_ = arrays["weights"].astype(np.float64)
        network.covariance_ = arrays["covariance"].astype(np.float64)
        network.training_radius_ = float(meta["training_radius"])
        normaliser = _normaliser_from_meta(meta.get("features", "raw"), meta["normalisation"])
        online = meta["online"]
        classifier = OnlineClassifier(
            network,
            normaliser,
            residual_window=int(online["residual_window"]),
            threshold=float(online["threshold"]),
            adapt=bool(online["adapt"]),
            novelty_factor=float(online["novelty_factor"]),
            confident_learning=bool(online["confident_learning"]),
            family_test=bool(online.get("family_test", False)),
        )
    except ModelFileError:
        raise
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelFileError(
            source, f"inconsistent contents ({type(exc).__name__}: {exc})"
        ) from exc
    history = arrays["history"]
    if history.shape != classifier.history.shape:
        raise ModelFileError(
            source,
            f"array 'history' has shape {history.shape}, expected {classifier.history.shape}",
        )
    classifier.history = history.astype(np.float64)
    classifier.samples_seen = int(online.get("samples_seen", 0))
    classifier.provenance = dict(meta.get("provenance") or {})
    return classifier
