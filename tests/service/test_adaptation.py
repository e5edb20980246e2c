"""The fast adaptation step (service.classifier.adaptation, used by RBFClassifier.adapt_one)
gives the numbers of the readable reference (adapt_widths, then rls_update on hidden_outputs
at the new widths) to rounding, on every path of Fig. 4's loop: the iteration cap, eq. 12 met
at some epoch, a rising cost ending the descent, the width floor and ceiling, the trace cap
of the covariance, and the shipped 4:300:17 model and the paper's 4:60:17 on their data."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from service.classifier.adaptation import all_finite
from service.classifier.online import OnlineClassifier
from service.classifier.rbf import RBFClassifier, WidthAdaptation
from service.classifier.training import train_classifier
from simulator.datasets import build_dataset


def _blobs(seed: int = 3, n_per: int = 60, classes: int = 3, spread: float = 0.15):
    rng = np.random.default_rng(seed)
    means = rng.uniform(-1.0, 1.0, size=(classes, 4))
    X = np.vstack([rng.normal(m, spread, size=(n_per, 4)) for m in means])
    return X, np.repeat(np.arange(classes), n_per)


def _reference_step(net: RBFClassifier, x: np.ndarray, target: np.ndarray) -> WidthAdaptation:
    net.widths_, net.weights_, net.covariance_, report = net.reference_adaptation(x, target)
    return report


def _assert_same(fast: RBFClassifier, reference: RBFClassifier, rtol: float = 1e-10) -> None:
    for name in ("widths_", "weights_", "covariance_"):
        a, b = getattr(fast, name), getattr(reference, name)
        scale = max(float(np.max(np.abs(b))), 1e-300)
        np.testing.assert_allclose(a, b, rtol=0, atol=rtol * scale, err_msg=name)


def _run_both(
    params: dict[str, float], samples: int = 150, seed: int = 0, max_ties: int = 0
) -> list[WidthAdaptation]:
    X, y = _blobs()
    net = RBFClassifier(n_hidden=12, random_state=1).fit(X, y).set_params(**params)
    fast, reference = copy.deepcopy(net), copy.deepcopy(net)
    rng = np.random.default_rng(seed)
    reports = []
    ties = 0
    for _ in range(samples):
        x = X[rng.integers(len(X))] + rng.normal(0.0, 0.05, size=4)
        target = np.eye(3)[rng.integers(3)]
        got = fast.adapt_one(x, target)
        want = _reference_step(reference, x, target)
        assert got.cost_before == pytest.approx(want.cost_before, rel=1e-12)
        assert got.cost_after == pytest.approx(want.cost_after, rel=1e-12)
        if (got.iterations, got.converged) != (want.iterations, want.converged):
            # Only where epochs change J by rounding (widths held at the floor or ceiling):
            # whether such an epoch 'raises' J is rounding, and the two may stop apart.
            ties += 1
            _assert_same(fast, reference, rtol=1e-7)
        else:
            assert got.max_abs_gradient == pytest.approx(want.max_abs_gradient, rel=1e-8)
            _assert_same(fast, reference)
        reports.append(want)
        # each sample from the same network, so that rounding does not add up
        for name in ("widths_", "weights_", "covariance_"):
            setattr(reference, name, getattr(fast, name).copy())
    assert ties <= max_ties
    return reports


def test_iteration_cap_path_matches_the_reference():
    reports = _run_both({"learning_rate": 1e-5, "gradient_tolerance": 0.0})
    assert all(r.iterations == 10 and not r.converged for r in reports)


def test_eq12_met_mid_loop_matches_the_reference():
    reports = _run_both(
        {"learning_rate": 1e-3, "max_width_iterations": 30, "gradient_tolerance": 0.5}
    )
    stops = {r.iterations for r in reports if r.converged}
    assert len(stops) > 2 and max(stops) < 30  # stopped by eq. 12 at several epochs
    assert any(not r.converged for r in reports)


def test_rising_cost_ends_the_descent_as_in_the_reference():
    # (bounds far enough apart that no two epochs' costs tie to rounding: where they do,
    # which of the two 'rises' is rounding, and either implementation may stop first)
    reports = _run_both(
        {
            "learning_rate": 0.3,
            "max_width_iterations": 20,
            "gradient_tolerance": 0.0,
            "width_floor_ratio": 0.5,
            "width_ceiling_ratio": 2.0,
        },
        max_ties=10,
    )
    assert sum(0 < r.iterations < 20 and not r.converged for r in reports) >= 3
    assert any(r.iterations == 0 for r in reports)  # the first epoch already rose


def test_width_floor_and_ceiling_match_the_reference():
    params = {
        "learning_rate": 0.3,
        "max_width_iterations": 20,
        "gradient_tolerance": 0.0,
        "width_floor_ratio": 0.5,
        "width_ceiling_ratio": 2.0,
    }
    _run_both(params, samples=200, seed=1, max_ties=20)
    # and the bounds were needed on this path
    X, y = _blobs()
    net = RBFClassifier(n_hidden=12, random_state=1).fit(X, y).set_params(**params)
    rng = np.random.default_rng(1)
    at_bound = 0
    for _ in range(200):
        x = X[rng.integers(len(X))] + rng.normal(0.0, 0.05, size=4)
        net.adapt_one(x, np.eye(3)[rng.integers(3)])
        ratio = net.widths_ / net.initial_widths_
        at_bound += int(np.any(np.isclose(ratio, 0.5) | np.isclose(ratio, 2.0)))
    assert at_bound > 20


def test_trace_cap_and_no_width_epochs_match_the_reference():
    _run_both({"covariance_trace_max": 0.05, "max_width_iterations": 0})
    _run_both({"covariance_trace_max": 0.05, "forgetting_factor": 0.9})


def test_zero_learning_rate_takes_the_reference_path():
    reports = _run_both({"learning_rate": 0.0, "max_width_iterations": 3})
    assert all(r.iterations == 3 for r in reports)  # alpha = 0: every epoch 'accepted'


@pytest.fixture(scope="module")
def sec5():
    return build_dataset("sec5")


@pytest.mark.parametrize("which", ["paper", "shipped"])
def test_online_steps_match_the_reference_on_real_data(which, shipped, sec5):
    if which == "paper":  # the paper's 4:60:17 on its held-out sets (Sec. 5.3)
        classifier: OnlineClassifier = train_classifier(sec5, [5, 14], n_hidden=60)
        X = sec5.subset([5, 14]).X[::3]
    else:
        classifier = copy.deepcopy(shipped)
        X = sec5.subset([3, 11]).X[::6]
    classifier.confident_learning = False  # learn from every sample
    fast, reference = copy.deepcopy(classifier), copy.deepcopy(classifier)
    ref_net = reference.network
    for x in X:
        got = fast.step(x)
        want = reference.network.outputs_one(reference.normaliser.normalise(x))
        np.testing.assert_allclose(got.outputs, want, rtol=0, atol=1e-12)
        # the reference learns the state the fast step decided (the decisions are compared
        # through the outputs above)
        target = np.zeros(len(reference.states))
        target[got.state] = 1.0
        if not got.unknown and reference.adapt:
            _reference_step(ref_net, reference.normaliser.normalise(x), target)
        _assert_same(fast.network, ref_net, rtol=1e-9)


def test_non_finite_result_is_refused_and_changes_nothing():
    X, y = _blobs()
    net = RBFClassifier(n_hidden=12, random_state=1).fit(X, y)
    net.weights_ = net.weights_ * 1e306  # the error and the RLS update overflow
    before = [net.widths_.copy(), net.weights_.copy(), net.covariance_.copy()]
    with np.errstate(all="ignore"), pytest.raises(FloatingPointError, match="not applied"):
        net.adapt_one(X[0], np.eye(3)[1])
    for old, new in zip(before, [net.widths_, net.weights_, net.covariance_], strict=True):
        np.testing.assert_array_equal(old, new)


def test_all_finite_looks_at_the_elements_when_the_sum_overflows():
    big = np.full(4, 1e308)
    assert all_finite(big, big)  # the sum overflows, every element is finite
    assert not all_finite(big, np.array([1.0, np.nan]))
    assert not all_finite(np.array([np.inf, -np.inf]))
