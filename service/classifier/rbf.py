"""Gaussian RBF network classifier of Sec. 3: the network (eq. 5-7), its off-line training
(Sec. 3.2, 5.2) and its on-line adaptation step (eq. 8, 9, 12 and recursive least squares).

Pure numerics, no I/O. Shaped like a scikit-learn estimator: ``__init__`` only stores the
hyper-parameters, ``fit`` returns ``self``, learned state ends in ``_``, ``predict`` and
``decision_function`` classify, ``partial_fit`` adapts. Inputs are already normalised
(``service.classifier.normalisation``); outputs are one per class (one-hot targets, Fig. 5).
"""

from __future__ import annotations

import inspect
import warnings
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.cluster.vq import kmeans2
from scipy.linalg import lstsq
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

from service.classifier.adaptation import adapt_step, all_finite

__all__ = [
    "NotFittedError",
    "RBFClassifier",
    "WidthAdaptation",
    "hidden_outputs",
    "width_gradient",
    "p_nearest_widths",
    "rls_update",
]

Array = NDArray[np.float64]


class NotFittedError(ValueError, AttributeError):
    """The classifier was used before ``fit`` (as scikit-learn's exception of that name)."""


def hidden_outputs(x: Array, centres: Array, widths: Array) -> Array:
    """Hidden node outputs phi_i = exp(-(z_i / rho_i)^2), z_i = ||x - c_i|| (eq. 5, 6).

    ``x`` is one sample (shape ``(d,)``, result ``(n_h,)``) or a batch (``(N, d)`` giving
    ``(N, n_h)``).
    """
    z2 = np.sum((centres - x) ** 2, axis=1) if x.ndim == 1 else cdist(x, centres, "sqeuclidean")
    return np.exp(-z2 / widths**2)


def width_gradient(
    x: Array, target: Array, centres: Array, widths: Array, weights: Array
) -> tuple[Array, float]:
    """dJ/d rho_i of J = sum_j e_j^2 (eq. 8) at one sample, and J itself.

    With e_j = y_j - yhat_j, yhat = W phi (eq. 7) and d phi_i / d rho_i = 2 phi_i z_i^2 / rho_i^3
    (from eq. 6): dJ/d rho_i = -4 phi_i z_i^2 / rho_i^3 * sum_j e_j w_ji. The update of eq. 9,
    rho_i + 4 alpha phi_i z_i^2 / rho_i^3 sum_j e_j w_ji, is exactly rho_i - alpha dJ/d rho_i.
    """
    return _width_gradient(np.sum((centres - x) ** 2, axis=1), target, widths, weights)


def _width_gradient(z2: Array, target: Array, widths: Array, weights: Array) -> tuple[Array, float]:
    # z_i^2 does not depend on the widths: the epochs of one sample share it.
    phi = np.exp(-z2 / widths**2)
    error = target - weights @ phi
    grad = -4.0 * phi * z2 / widths**3 * (error @ weights)
    return grad, float(error @ error)


def p_nearest_widths(centres: Array, p: int) -> Array:
    """P-nearest-neighbour widths (Sec. 3.2): rho_i = sqrt(mean of the squared distances from
    centre i to its ``p`` nearest other centres)."""
    n = len(centres)
    if not 1 <= p < n:
        raise ValueError(f"p_nearest={p} must be between 1 and the number of centres - 1 ({n - 1})")
    distances, _ = cKDTree(centres).query(centres, k=p + 1)
    # Column 0 is each centre's zero distance to itself.
    return np.sqrt(np.mean(distances[:, 1:] ** 2, axis=1))


def rls_update(
    weights: Array,
    covariance: Array,
    phi: Array,
    target: Array,
    forgetting_factor: float,
    covariance_trace_max: float,
) -> tuple[Array, Array]:
    """One recursive least squares step with forgetting factor lambda for all outputs at once
    (they share the regressor phi, hence one covariance). Returns new (weights, covariance).

    k = P phi / (lambda + phi' P phi); W += (t - W phi) k'; P = (P - k phi' P) / lambda.
    The covariance is then kept symmetric and its trace capped at ``covariance_trace_max``: at
    a single operating point phi hardly changes, and in the unexcited directions P would grow
    by 1/lambda per sample without bound (wind-up), making the next new input move the
    weights violently.
    """
    p_phi = covariance @ phi
    gain = p_phi / (forgetting_factor + phi @ p_phi)
    error = target - weights @ phi
    new_weights = weights + np.outer(error, gain)
    new_cov = (covariance - np.outer(gain, p_phi)) / forgetting_factor
    new_cov = 0.5 * (new_cov + new_cov.T)
    trace = float(np.trace(new_cov))
    if trace > covariance_trace_max:
        new_cov *= covariance_trace_max / trace
    return new_weights, new_cov


@dataclass(frozen=True)
class WidthAdaptation:
    """What the multi-epoch width descent of one sample did (Fig. 4, eq. 9 and 12)."""

    iterations: int
    converged: bool  # eq. 12 held for every node when the loop stopped
    max_abs_gradient: float  # max_i |dJ/d rho_i| after the last accepted update
    cost_before: float
    cost_after: float


class RBFClassifier:
    """Gaussian RBF network classifier (eq. 5-7) with the paper's training.

    Off-line (``fit``): k-means centres (``scipy.cluster.vq.kmeans2``, k-means++ seeding from
    ``random_state``), P-nearest-neighbour widths, batch least-squares weights on one-hot
    targets. On-line (``partial_fit`` / ``adapt_one``): centres fixed; widths by gradient
    descent, eq. 9, repeated within the sample until eq. 12 holds or ``max_width_iterations``;
    then the weights by RLS with forgetting factor.

    Parameters
    ----------
    n_hidden: hidden nodes n_h (60 in the paper, 150 for its larger fixed network).
    p_nearest: p of the P-nearest-neighbour width rule.
    random_state: seed of the k-means++ initialisation.
    kmeans_iter: k-means iterations.
    learning_rate: alpha of eq. 9.
    max_width_iterations: cap on the epochs of eq. 9 within one sample.
    gradient_tolerance: sigma of eq. 12.
    forgetting_factor: lambda of the RLS.
    width_floor_ratio, width_ceiling_ratio: each width is kept within these multiples of its
        off-line value (rho > 0 is required by eq. 6; a collapsing width makes a node a spike,
        an exploding one makes all nodes alike and the regression singular).
    covariance_trace_max: cap on trace(P) of the RLS (anti-wind-up).
    initial_covariance: P after ``fit`` is this times the identity.
    """

    def __init__(
        self,
        n_hidden: int = 60,
        p_nearest: int = 2,
        random_state: int = 0,
        kmeans_iter: int = 50,
        learning_rate: float = 1e-5,
        max_width_iterations: int = 10,
        gradient_tolerance: float = 1e-5,
        forgetting_factor: float = 0.99,
        width_floor_ratio: float = 0.1,
        width_ceiling_ratio: float = 10.0,
        covariance_trace_max: float = 10.0,
        initial_covariance: float = 1e-2,
    ) -> None:
        self.n_hidden = n_hidden
        self.p_nearest = p_nearest
        self.random_state = random_state
        self.kmeans_iter = kmeans_iter
        self.learning_rate = learning_rate
        self.max_width_iterations = max_width_iterations
        self.gradient_tolerance = gradient_tolerance
        self.forgetting_factor = forgetting_factor
        self.width_floor_ratio = width_floor_ratio
        self.width_ceiling_ratio = width_ceiling_ratio
        self.covariance_trace_max = covariance_trace_max
        self.initial_covariance = initial_covariance

    # ---- scikit-learn plumbing -------------------------------------------------------------

    # What ``fit`` sets (and ``model_io`` saves): the learned state, named with a trailing _.
    LEARNED = (
        "classes_",
        "centres_",
        "widths_",
        "initial_widths_",
        "weights_",
        "covariance_",
        "training_radius_",
    )

    @classmethod
    def _param_names(cls) -> tuple[str, ...]:
        # As scikit-learn: the hyper-parameters are exactly the arguments of __init__.
        return tuple(p for p in inspect.signature(cls.__init__).parameters if p != "self")

    def get_params(self, deep: bool = True) -> dict[str, float | int]:
        return {name: getattr(self, name) for name in self._param_names()}

    def set_params(self, **params: float | int) -> RBFClassifier:
        """Set hyper-parameters by name; an unknown name is an error and sets none of them."""
        unknown = sorted(set(params) - set(self._param_names()))
        if unknown:
            names = ", ".join(map(repr, unknown))
            raise ValueError(f"unknown RBFClassifier parameter(s) {names}")
        for name, value in params.items():
            setattr(self, name, value)
        return self

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"RBFClassifier({args})"

    def _check_params(self) -> None:
        if int(self.n_hidden) < 2:
            raise ValueError(f"n_hidden={self.n_hidden} must be at least 2")
        if not 0.0 < self.forgetting_factor <= 1.0:
            raise ValueError(f"forgetting_factor={self.forgetting_factor} must be in (0, 1]")
        if self.learning_rate < 0 or self.gradient_tolerance < 0:
            raise ValueError("learning_rate and gradient_tolerance must be >= 0")
        if self.max_width_iterations < 0:
            raise ValueError(f"max_width_iterations={self.max_width_iterations} must be >= 0")
        if not 0.0 < self.width_floor_ratio <= 1.0 <= self.width_ceiling_ratio:
            raise ValueError("need 0 < width_floor_ratio <= 1 <= width_ceiling_ratio")
        if self.covariance_trace_max <= 0 or self.initial_covariance <= 0:
            raise ValueError("covariance_trace_max and initial_covariance must be > 0")

    @property
    def n_features_in_(self) -> int:
        """How many inputs the network was fitted with (scikit-learn's attribute of that name;
        an unfitted network has none: ``NotFittedError``, an ``AttributeError``)."""
        self.check_is_fitted()
        return int(self.centres_.shape[1])

    def check_is_fitted(self) -> None:
        if not hasattr(self, "weights_"):
            raise NotFittedError(
                "this RBFClassifier is not fitted yet: call fit(X, y) or load a model first"
            )

    # ---- off-line training (Sec. 3.2, 5.2) --------------------------------------------------

    def fit(self, X: ArrayLike, y: ArrayLike) -> RBFClassifier:
        """Train centres (k-means), widths (P-nearest) and weights (batch least squares)."""
        self._check_params()
        data, labels = _check_xy(X, y)
        n_hidden = int(self.n_hidden)
        if len(data) < n_hidden:
            raise ValueError(f"{len(data)} training samples is fewer than n_hidden={n_hidden}")
        self.classes_ = np.unique(labels)
        targets = self._one_hot(labels)

        with warnings.catch_warnings():
            # An empty cluster keeps its previous centre; that is acceptable here.
            warnings.simplefilter("ignore", UserWarning)
            centres, _ = kmeans2(
                data,
                n_hidden,
                iter=int(self.kmeans_iter),
                minit="++",
                rng=np.random.default_rng(int(self.random_state)),
            )
        self.centres_ = np.asarray(centres, dtype=np.float64)
        # Coincident centres would get zero width; the floor of the adaptation applies here too.
        widths = p_nearest_widths(self.centres_, int(self.p_nearest))
        positive = widths[widths > 0]
        floor = 1e-6 if positive.size == 0 else 1e-3 * float(np.median(positive))
        self.widths_ = np.maximum(widths, floor)
        self.initial_widths_ = self.widths_.copy()

        phi = hidden_outputs(data, self.centres_, self.widths_)
        solution, _, _, _ = lstsq(phi, targets)
        self.weights_ = np.ascontiguousarray(solution.T)  # W is q x n_h, as in eq. 7
        self.covariance_ = np.eye(n_hidden) * float(self.initial_covariance)
        self.training_radius_ = float(self.nearest_centre_distance(data).max())
        return self

    def _one_hot(self, labels: NDArray[np.int64]) -> Array:
        index = np.searchsorted(self.classes_, labels)
        bad = (index >= len(self.classes_)) | (
            self.classes_[np.minimum(index, len(self.classes_) - 1)] != labels
        )
        if np.any(bad):
            raise ValueError(f"labels {sorted(set(labels[bad].tolist()))} were not seen by fit")
        targets = np.zeros((len(labels), len(self.classes_)))
        targets[np.arange(len(labels)), index] = 1.0
        return targets

    # ---- classification (eq. 5-7) -----------------------------------------------------------

    def decision_function(self, X: ArrayLike) -> Array:
        """The network outputs yhat = W phi (eq. 7), one column per class, shape (N, q)."""
        self.check_is_fitted()
        data = _check_x(X, self.n_features_in_)
        return hidden_outputs(data, self.centres_, self.widths_) @ self.weights_.T

    def predict(self, X: ArrayLike) -> NDArray[np.int64]:
        """The class of the largest output."""
        self.check_is_fitted()
        return np.asarray(self.classes_[np.argmax(self.decision_function(X), axis=1)])

    def outputs_one(self, x: Array) -> Array:
        """yhat for one normalised sample (no checks: the hot path of the on-line step)."""
        return self.weights_ @ hidden_outputs(x, self.centres_, self.widths_)

    def squared_distances(self, x: Array) -> Array:
        """z_i^2 = ||x - c_i||^2 (eq. 5) of one normalised sample: the same sums as
        ``hidden_outputs``, taken over a copy of the centres with one row per input."""
        centres = self.centres_
        cached = getattr(self, "_centres_by_input", None)
        if cached is None or cached[0] is not centres:
            cached = (centres, np.ascontiguousarray(centres.T))
            self._centres_by_input = cached
        offsets = cached[1] - x[:, None]
        np.multiply(offsets, offsets, offsets)
        return np.add.reduce(offsets, axis=0)

    def outputs_at(self, z2: Array) -> Array:
        """yhat = W phi (eq. 6, 7) from the squared distances of ``squared_distances``."""
        phi = z2 / (self.widths_ * self.widths_)
        np.negative(phi, phi)
        np.exp(phi, phi)
        return np.dot(self.weights_, phi)

    def nearest_centre_distance(self, X: ArrayLike) -> Array:
        """Distance of each sample to its nearest centre (how far from the trained region)."""
        data = np.atleast_2d(np.asarray(X, dtype=np.float64))
        return np.asarray(cdist(data, self.centres_).min(axis=1))

    # ---- on-line adaptation (Sec. 4, Fig. 4) ------------------------------------------------

    def adapt_widths(self, x: Array, target: Array) -> tuple[Array, WidthAdaptation]:
        """Multi-epoch gradient descent on the widths for one sample (eq. 9), stopping when
        |dJ/d rho_i| <= sigma for all i (eq. 12) or after ``max_width_iterations``.

        Returns the new widths (``self`` is not modified) and what happened. As in Fig. 4 each
        epoch updates first and then tests eq. 12. Widths stay within the floor and ceiling
        multiples of their off-line values; an epoch that would increase J (step too large) is
        undone and ends the descent.
        """
        self.check_is_fitted()
        alpha = float(self.learning_rate)
        sigma = float(self.gradient_tolerance)
        low = self.initial_widths_ * float(self.width_floor_ratio)
        high = self.initial_widths_ * float(self.width_ceiling_ratio)
        widths = self.widths_.copy()
        z2 = np.sum((self.centres_ - x) ** 2, axis=1)
        grad, cost = _width_gradient(z2, target, widths, self.weights_)
        cost_before = cost
        iterations = 0
        converged = False
        max_grad = float(np.max(np.abs(grad)))
        for _ in range(int(self.max_width_iterations)):
            trial = np.clip(widths - alpha * grad, low, high)  # eq. 9
            trial_grad, trial_cost = _width_gradient(z2, target, trial, self.weights_)
            if trial_cost > cost:
                break
            widths, grad, cost = trial, trial_grad, trial_cost
            iterations += 1
            max_grad = float(np.max(np.abs(grad)))
            if max_grad <= sigma:  # eq. 12
                converged = True
                break
        return widths, WidthAdaptation(iterations, converged, max_grad, cost_before, cost)

    def reference_adaptation(
        self, x: Array, target: Array
    ) -> tuple[Array, Array, Array, WidthAdaptation]:
        """The new (widths, weights, covariance) of ``adapt_one`` and its report, by the
        readable functions of this module (``adapt_widths``, then ``rls_update`` at the new
        widths); ``self`` is not modified. The reference the fast step is tested against."""
        widths, report = self.adapt_widths(x, target)
        weights, covariance = rls_update(
            self.weights_,
            self.covariance_,
            hidden_outputs(x, self.centres_, widths),
            target,
            float(self.forgetting_factor),
            float(self.covariance_trace_max),
        )
        return widths, weights, covariance, report

    def adapt_one(self, x: Array, target: Array, z2: Array | None = None) -> WidthAdaptation:
        """Adapt widths (eq. 9, 12) then weights (RLS) to one normalised sample and its target
        vector. Nothing changes unless every new parameter is finite.

        ``z2``: the sample's squared distances to the centres, if the caller has them. The
        step is ``adaptation.adapt_step`` (the same numbers as ``adapt_widths`` followed by
        ``rls_update``, to rounding, in fewer numpy calls); with ``learning_rate`` 0 it is
        those reference functions themselves.
        """
        self.check_is_fitted()
        if z2 is None:
            z2 = np.sum((self.centres_ - x) ** 2, axis=1)
        if self.learning_rate > 0:
            widths, weights, covariance, iterations, converged, peak, before, after = adapt_step(
                z2,
                target,
                self.widths_,
                self.initial_widths_,
                self.weights_,
                self.covariance_,
                width_floor_ratio=float(self.width_floor_ratio),
                width_ceiling_ratio=float(self.width_ceiling_ratio),
                learning_rate=float(self.learning_rate),
                gradient_tolerance=float(self.gradient_tolerance),
                max_iterations=int(self.max_width_iterations),
                forgetting_factor=float(self.forgetting_factor),
                covariance_trace_max=float(self.covariance_trace_max),
            )
            report = WidthAdaptation(iterations, converged, peak, before, after)
        else:
            widths, weights, covariance, report = self.reference_adaptation(x, target)
        if not all_finite(widths, weights, covariance):
            raise FloatingPointError("adaptation produced non-finite parameters; not applied")
        self.widths_, self.weights_, self.covariance_ = widths, weights, covariance
        return report

    def partial_fit(self, X: ArrayLike, y: ArrayLike) -> RBFClassifier:
        """Adapt the fitted network to labelled samples, one at a time, in order."""
        self.check_is_fitted()
        data, labels = _check_xy(X, y, self.n_features_in_)
        targets = self._one_hot(labels)
        for x, target in zip(data, targets, strict=True):
            self.adapt_one(x, target)
        return self


def _check_x(X: ArrayLike, n_features: int | None = None) -> Array:
    data = np.asarray(X, dtype=np.float64)
    if data.ndim != 2:
        raise ValueError(f"X must be 2-D (samples x features), got shape {data.shape}")
    if n_features is not None and data.shape[1] != n_features:
        raise ValueError(
            f"X has {data.shape[1]} features, the network was fitted with {n_features}"
        )
    if not np.all(np.isfinite(data)):
        bad = np.argwhere(~np.isfinite(data))[0]
        raise ValueError(f"X contains a non-finite value at row {bad[0]}, column {bad[1]}")
    return data


def _check_xy(
    X: ArrayLike, y: ArrayLike, n_features: int | None = None
) -> tuple[Array, NDArray[np.int64]]:
    data = _check_x(X, n_features)
    labels = np.asarray(y)
    if labels.ndim != 1 or len(labels) != len(data):
        raise ValueError(
            f"y must be 1-D with one label per row of X ({len(data)}), got {labels.shape}"
        )
    if not np.issubdtype(labels.dtype, np.integer):
        if not np.all(np.mod(labels, 1) == 0):
            raise ValueError("y must hold integer class labels")
        labels = labels.astype(np.int64)
    return data, labels.astype(np.int64)
