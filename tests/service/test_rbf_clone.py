"""RBFClassifier against scikit-learn's estimator conventions, checked as ``sklearn.base.clone``
and ``sklearn.utils.estimator_checks`` check them (scikit-learn is not a dependency: the checks
are written out here, on real fits and the shipped model): parameters, clones, fitting, copies
that adapt on their own (bench/robustness.py deep-copies a model per run), determinism and the
model file round trip."""

from __future__ import annotations

import copy
import inspect
import pickle

import numpy as np
import pytest

from service.classifier.model_io import load_model, save_model
from service.classifier.online import OnlineClassifier
from service.classifier.rbf import NotFittedError, RBFClassifier

ADAPTED = ("widths_", "weights_", "covariance_")  # what on-line adaptation changes


def _blobs(seed: int = 3, n_per: int = 60, classes: int = 3, spread: float = 0.15):
    rng = np.random.default_rng(seed)
    means = rng.uniform(-1.0, 1.0, size=(classes, 4))
    X = np.vstack([rng.normal(m, spread, size=(n_per, 4)) for m in means])
    return X, np.repeat(np.arange(classes), n_per)


def clone(estimator: RBFClassifier) -> RBFClassifier:
    """``sklearn.base.clone`` of an estimator without sub-estimators: a new, unfitted object
    constructed from ``get_params(deep=False)``, which must hold the very objects passed."""
    params = estimator.get_params(deep=False)
    new = type(estimator)(**params)
    for name, value in new.get_params(deep=False).items():
        assert value is params[name], f"__init__ altered parameter {name}"
    return new


def _learned(net: RBFClassifier) -> dict[str, np.ndarray]:
    return {name: np.array(getattr(net, name), copy=True) for name in net.LEARNED}


def _assert_learned_equal(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    assert a.keys() == b.keys()
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def _near_centres(net: RBFClassifier, n: int, seed: int = 5) -> np.ndarray:
    """Normalised inputs within the trained region: centres plus a little noise."""
    rng = np.random.default_rng(seed)
    centres = net.centres_[rng.integers(len(net.centres_), size=n)]
    return centres + rng.normal(0.0, 0.02, centres.shape)


def _raw_inputs(online: OnlineClassifier, n: int) -> np.ndarray:
    """Raw measurement vectors near the network's centres, as ``OnlineClassifier.step`` takes."""
    return np.asarray(online.normaliser.denormalise(_near_centres(online.network, n)))


@pytest.fixture
def fitted() -> tuple[RBFClassifier, np.ndarray, np.ndarray]:
    X, y = _blobs()
    net = RBFClassifier(n_hidden=12, random_state=1, learning_rate=1e-3).fit(X, y)
    return net, X, y


def test_init_stores_exactly_its_parameters_with_their_defaults() -> None:
    # check_no_attributes_set_in_init, check_parameters_default_constructible
    net = RBFClassifier()
    defaults = {
        name: p.default
        for name, p in inspect.signature(RBFClassifier.__init__).parameters.items()
        if name != "self"
    }
    assert vars(net) == defaults == net.get_params()
    assert net.get_params(deep=False) == net.get_params(deep=True)  # no sub-estimators
    assert not hasattr(net, "n_features_in_")


def test_set_params_round_trips_and_rejects_unknown_names_whole() -> None:
    # check_set_params; repr is the constructor call
    net = RBFClassifier(n_hidden=12, random_state=1)
    params = net.get_params()
    assert net.set_params(**params) is net
    assert net.get_params() == params
    net.set_params(learning_rate=1e-3, forgetting_factor=0.95)
    assert net.get_params() == {**params, "learning_rate": 1e-3, "forgetting_factor": 0.95}
    assert eval(repr(net), {"RBFClassifier": RBFClassifier}).get_params() == net.get_params()
    before = net.get_params()
    with pytest.raises(ValueError, match="'bogus'"):
        net.set_params(n_hidden=5, bogus=1)
    assert net.get_params() == before  # n_hidden was not set either


def test_a_clone_is_unfitted_with_the_same_parameters_and_refits_identically(fitted) -> None:
    net, X, y = fitted
    original = _learned(net)
    twin = clone(net)
    assert twin.get_params() == net.get_params()
    assert not set(twin.LEARNED) & set(vars(twin))
    with pytest.raises(NotFittedError):
        twin.predict(X)
    twin.fit(X, y)
    _assert_learned_equal(_learned(twin), original)  # k-means seeded by random_state
    np.testing.assert_array_equal(twin.decision_function(X), net.decision_function(X))
    _assert_learned_equal(_learned(net), original)  # the original untouched by all that


def test_fit_changes_no_parameter_and_sets_only_the_learned_attributes() -> None:
    # check_dont_overwrite_parameters, check_estimators_overwrite_params (numpy scalars too)
    X, y = _blobs()
    net = RBFClassifier(n_hidden=np.int64(12), learning_rate=np.float64(1e-3), p_nearest=3)
    params = net.get_params()
    before = set(vars(net))
    net.fit(X, y)
    after = net.get_params()
    assert after == params
    assert all(after[name] is params[name] for name in params)
    assert set(vars(net)) - before == set(net.LEARNED)
    assert net.n_features_in_ == 4


def test_fit_is_idempotent_and_a_refit_replaces_everything(fitted) -> None:
    # check_fit_idempotent; the cached centres of squared_distances follow a refit
    net, X, y = fitted
    first = _learned(net)
    scores = net.decision_function(X)
    z2 = net.squared_distances(X[0])
    net.fit(X, y)
    _assert_learned_equal(_learned(net), first)
    np.testing.assert_array_equal(net.decision_function(X), scores)
    np.testing.assert_array_equal(net.squared_distances(X[0]), z2)

    X2, y2 = _blobs(seed=8, classes=2)
    net.fit(X2, y2 + 5)
    np.testing.assert_array_equal(net.classes_, [5, 6])
    assert set(net.predict(X2).tolist()) <= {5, 6}
    np.testing.assert_allclose(
        net.squared_distances(X2[0]), np.sum((net.centres_ - X2[0]) ** 2, axis=1), rtol=1e-12
    )


def test_a_deep_copy_adapts_without_touching_the_original(fitted) -> None:
    net, X, y = fitted
    net.squared_distances(X[0])  # the distance cache exists and is copied along
    original = _learned(net)
    adapted = copy.deepcopy(net)
    wrong = (y[::-1] + 1) % 3  # labels the network does not yet give: adaptation moves it
    adapted.partial_fit(X[::-1], wrong)
    for name in ADAPTED:
        assert not np.array_equal(getattr(adapted, name), original[name]), name
    _assert_learned_equal(_learned(net), original)
    np.testing.assert_array_equal(
        adapted.squared_distances(X[0]), net.squared_distances(X[0])
    )  # centres are fixed on-line


def test_a_deep_copied_online_classifier_adapts_on_its_own(shipped) -> None:
    # What bench/robustness.py and misclassified() do with a loaded model.
    network = _learned(shipped.network)
    history, seen = shipped.history.copy(), shipped.samples_seen
    online = copy.deepcopy(shipped)
    online.adapt = True
    for x in _raw_inputs(online, 30):
        online.step(x)
    assert not np.array_equal(online.network.weights_, network["weights_"])
    _assert_learned_equal(_learned(shipped.network), network)
    np.testing.assert_array_equal(shipped.history, history)
    assert shipped.samples_seen == seen


def test_predictions_are_deterministic_and_survive_pickle_and_the_model_file(
    shipped: OnlineClassifier, tmp_path
) -> None:
    # check_estimators_pickle, and model_io's .npz round trip of an adapted network
    online = copy.deepcopy(shipped)
    for x in _raw_inputs(online, 10):
        online.step(x)
    net = online.network
    X = _near_centres(net, 200, seed=6)
    learned = _learned(net)
    scores, labels = net.decision_function(X), net.predict(X)
    np.testing.assert_array_equal(net.decision_function(X), scores)
    _assert_learned_equal(_learned(net), learned)  # predicting changes nothing

    unpickled = pickle.loads(pickle.dumps(net))
    loaded = load_model(save_model(online, tmp_path / "model.npz")).network
    for other in (unpickled, loaded):
        assert repr(other) == repr(net) and other.n_features_in_ == net.n_features_in_
        _assert_learned_equal(_learned(other), learned)
        np.testing.assert_array_equal(other.decision_function(X), scores)
        np.testing.assert_array_equal(other.predict(X), labels)
