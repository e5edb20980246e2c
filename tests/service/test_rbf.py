"""The RBF network numerics (service.classifier.rbf) on small data whose answer is known."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import lstsq

from service.classifier.rbf import (
    NotFittedError,
    RBFClassifier,
    hidden_outputs,
    p_nearest_widths,
    rls_update,
    width_gradient,
)


def _blobs(seed: int = 3, n_per: int = 60, classes: int = 3, spread: float = 0.15):
    rng = np.random.default_rng(seed)
    means = rng.uniform(-1.0, 1.0, size=(classes, 4))
    X = np.vstack([rng.normal(m, spread, size=(n_per, 4)) for m in means])
    y = np.repeat(np.arange(classes), n_per)
    return X, y, means


def _cost(x, target, centres, widths, weights):
    error = target - weights @ hidden_outputs(x, centres, widths)
    return float(error @ error)  # eq. 8


@pytest.fixture
def fitted():
    X, y, _ = _blobs()
    return RBFClassifier(n_hidden=12, random_state=1).fit(X, y), X, y


def test_eq9_is_the_negative_gradient_of_eq8_times_alpha(fitted):
    net, X, _ = fitted
    x, target = X[7], np.array([0.0, 1.0, 0.0])  # a wrong target, so the gradient is large
    grad, cost = width_gradient(x, target, net.centres_, net.widths_, net.weights_)
    assert cost == pytest.approx(_cost(x, target, net.centres_, net.widths_, net.weights_))
    # central finite differences of eq. 8 in each width
    h = 1e-6
    numeric = np.empty_like(grad)
    for i in range(len(net.widths_)):
        up, down = net.widths_.copy(), net.widths_.copy()
        up[i] += h
        down[i] -= h
        c_up = _cost(x, target, net.centres_, up, net.weights_)
        c_down = _cost(x, target, net.centres_, down, net.weights_)
        numeric[i] = (c_up - c_down) / (2 * h)
    np.testing.assert_allclose(grad, numeric, rtol=1e-5, atol=1e-8)
    assert np.max(np.abs(grad)) > 1e-3

    # one epoch of adapt_widths is eq. 9 as printed: rho + 4 alpha phi z^2 / rho^3 sum_j e_j w_ij
    alpha = 1e-5
    net.set_params(learning_rate=alpha, max_width_iterations=1, gradient_tolerance=0.0)
    new_widths, report = net.adapt_widths(x, target)
    phi = hidden_outputs(x, net.centres_, net.widths_)
    z2 = np.sum((x - net.centres_) ** 2, axis=1)
    error = target - net.weights_ @ phi
    printed = net.widths_ + 4 * alpha * phi * z2 / net.widths_**3 * (error @ net.weights_)
    np.testing.assert_allclose(new_widths, printed, rtol=1e-12)
    np.testing.assert_allclose(new_widths, net.widths_ - alpha * numeric, rtol=1e-9)
    assert report.iterations == 1 and report.cost_after < report.cost_before


def test_eq12_stop_is_honoured(fitted):
    net, X, _ = fitted
    x, target = X[7], np.array([0.0, 1.0, 0.0])

    # sigma above every |dJ/d rho| after one update: Fig. 4 updates once, then stops
    net.set_params(learning_rate=1e-6, max_width_iterations=50, gradient_tolerance=1e6)
    _, report = net.adapt_widths(x, target)
    assert report.iterations == 1 and report.converged

    # sigma = 0 never holds: the iteration cap stops it
    net.set_params(gradient_tolerance=0.0, max_width_iterations=7)
    _, report = net.adapt_widths(x, target)
    assert report.iterations == 7 and not report.converged

    # an intermediate sigma: stop at the first epoch whose gradient satisfies eq. 12
    net.set_params(learning_rate=1e-3, max_width_iterations=200)
    grads = []
    widths = net.widths_.copy()
    for _ in range(200):
        g, _ = width_gradient(x, target, net.centres_, widths, net.weights_)
        widths = np.clip(widths - 1e-3 * g, 0.1 * net.initial_widths_, 10 * net.initial_widths_)
        g_after, _ = width_gradient(x, target, net.centres_, widths, net.weights_)
        grads.append(float(np.max(np.abs(g_after))))
    sigma = float(np.median(grads[:20]))
    net.set_params(gradient_tolerance=sigma)
    _, report = net.adapt_widths(x, target)
    first = next(k for k, g in enumerate(grads) if g <= sigma) + 1
    assert report.converged and report.iterations == first
    assert first > 1 and all(g > sigma for g in grads[: first - 1])
    assert report.max_abs_gradient <= sigma


def test_rls_with_lambda_one_converges_to_batch_least_squares():
    rng = np.random.default_rng(5)
    n, n_h, q = 3000, 8, 3
    phi = rng.uniform(0.0, 1.0, size=(n, n_h))
    true_w = rng.normal(size=(q, n_h))
    targets = phi @ true_w.T + rng.normal(0.0, 0.1, size=(n, q))  # stationary, noisy
    weights, covariance = np.zeros((q, n_h)), np.eye(n_h) * 1e6
    for row, target in zip(phi, targets, strict=True):
        weights, covariance = rls_update(weights, covariance, row, target, 1.0, np.inf)
    batch, _, _, _ = lstsq(phi, targets)
    np.testing.assert_allclose(weights, batch.T, atol=1e-5)
    assert not np.allclose(batch.T, true_w, atol=1e-3)  # the noise matters: LS, not the truth


def test_kmeans_finds_known_clusters():
    X, y, means = _blobs(seed=11, n_per=80, classes=4, spread=0.02)
    net = RBFClassifier(n_hidden=4, random_state=0).fit(X, y)
    order = [int(np.argmin(np.linalg.norm(net.centres_ - m, axis=1))) for m in means]
    assert sorted(order) == [0, 1, 2, 3]
    np.testing.assert_allclose(net.centres_[order], means, atol=0.01)
    assert np.all(net.predict(X) == y)


def test_p_nearest_widths_known_answer():
    centres = np.array([[0.0, 0, 0, 0], [3.0, 0, 0, 0], [4.0, 0, 0, 0]])
    np.testing.assert_allclose(p_nearest_widths(centres, 1), [3.0, 1.0, 1.0])
    np.testing.assert_allclose(
        p_nearest_widths(centres, 2), np.sqrt([(9 + 16) / 2, (9 + 1) / 2, (16 + 1) / 2])
    )
    with pytest.raises(ValueError, match="p_nearest=3"):
        p_nearest_widths(centres, 3)


def test_fit_is_deterministic_by_seed():
    X, y, _ = _blobs(seed=2, n_per=50, classes=3, spread=0.5)
    a = RBFClassifier(n_hidden=15, random_state=4).fit(X, y)
    b = RBFClassifier(n_hidden=15, random_state=4).fit(X, y)
    c = RBFClassifier(n_hidden=15, random_state=5).fit(X, y)
    for name in ("centres_", "widths_", "weights_", "covariance_"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not np.allclose(a.centres_, c.centres_)


def test_batch_least_squares_weights_are_optimal(fitted):
    net, X, y = fitted
    phi = hidden_outputs(X, net.centres_, net.widths_)
    targets = np.eye(3)[y]
    residual = np.sum((phi @ net.weights_.T - targets) ** 2)
    rng = np.random.default_rng(0)
    for _ in range(5):
        other = net.weights_ + rng.normal(0, 1e-3, net.weights_.shape)
        assert np.sum((phi @ other.T - targets) ** 2) > residual


def test_use_before_fit_is_a_clear_error():
    net = RBFClassifier()
    with pytest.raises(NotFittedError, match="not fitted"):
        net.predict(np.zeros((1, 4)))
    with pytest.raises(NotFittedError):
        net.partial_fit(np.zeros((1, 4)), [0])


def test_bad_input_is_rejected_and_changes_nothing(fitted):
    net, X, y = fitted
    before = [net.widths_.copy(), net.weights_.copy(), net.covariance_.copy()]
    bad = X[:3].copy()
    bad[1, 2] = np.nan
    with pytest.raises(ValueError, match="row 1, column 2"):
        net.partial_fit(bad, y[:3])
    with pytest.raises(ValueError, match="not seen by fit"):
        net.partial_fit(X[:1], [9])
    for old, new in zip(before, [net.widths_, net.weights_, net.covariance_], strict=True):
        np.testing.assert_array_equal(old, new)


def test_widths_stay_above_the_floor(fitted):
    net, X, _ = fitted
    # a reckless learning rate would drive widths to zero or below without the floor
    net.set_params(learning_rate=10.0, max_width_iterations=20, width_floor_ratio=0.2)
    rng = np.random.default_rng(1)
    for _ in range(200):
        net.adapt_one(X[rng.integers(len(X))], np.eye(3)[rng.integers(3)])
    assert np.all(net.widths_ >= 0.2 * net.initial_widths_ * (1 - 1e-12))
    assert np.all(net.widths_ <= 10 * net.initial_widths_ * (1 + 1e-12))
    assert np.any(np.isclose(net.widths_, 0.2 * net.initial_widths_))  # the floor was needed


def test_covariance_stays_bounded_at_one_operating_point(fitted):
    net, X, _ = fitted
    x, target = X[0], np.array([1.0, 0.0, 0.0])
    capped = RBFClassifier(**net.get_params()).set_params(covariance_trace_max=50.0)
    capped.fit(*_blobs()[:2])
    uncapped = RBFClassifier(**net.get_params()).set_params(covariance_trace_max=np.inf)
    uncapped.fit(*_blobs()[:2])
    for _ in range(1500):
        capped.adapt_one(x, target)
        uncapped.adapt_one(x, target)
    assert np.trace(capped.covariance_) <= 50.0 * (1 + 1e-9)
    assert np.all(np.linalg.eigvalsh(capped.covariance_) > -1e-9)
    assert np.trace(uncapped.covariance_) > 1e4  # wind-up without the guard
    assert np.all(np.isfinite(capped.weights_))
