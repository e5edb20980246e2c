"""One on-line adaptation step (eq. 9 until eq. 12, then RLS) in as few numpy calls as it takes.

The step of ``rbf.RBFClassifier.reference_adaptation`` (``adapt_widths``, then ``rls_update``
at the new widths) is a few dozen numpy operations on vectors of n_h numbers, most of them
repeated in each of up to ten epochs: at n_h = 60 a numpy call costs far more in dispatch than
in arithmetic, so the step's time is its number of calls. This module computes the same
numbers (to rounding; tests/service/test_adaptation.py compares the two on every path) with
fewer calls:

- the widths descend in units of sqrt(4 alpha), v = rho / sqrt(4 alpha), in which eq. 9 reads
  v <- v + phi q (W' e) / v with q = z^2 / rho^2: the constant 4 alpha folds away;
- no product of two matrices (at n_h = 300 a threaded BLAS product costs milliseconds on a
  busy machine); every product is a matrix times a vector but the RLS's a a';
- -e = W phi - t (eq. 7, 8) is one product of [W, -t] with [phi, 1] (and W' e one more);
- the epochs run without any test, each keeping its trial widths, its [phi, 1] and its step;
  afterwards J of every epoch is one call, and the cost test (an epoch that raises J ends
  the descent), the floor and ceiling and eq. 12 (max |dJ/d rho_i| <= sigma) are each a few
  calls over all epochs, which give the epoch where Fig. 4's loop stops. Only if a trial up
  to there left the floor or ceiling is the descent redone epoch by epoch with clipping
  (``_Descent.clipped``, as ``adapt_widths``);
- the RLS covariance update P - k (P phi)' with k = P phi / d is P - a a' with
  a = P phi / sqrt(d), exactly symmetric, so the symmetrisation of ``rls_update`` has nothing
  to do; its trace is (trace(P) - a'a) / lambda before the cap.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

__all__ = ["AdaptationResult", "adapt_step", "all_finite"]

Array = NDArray[np.float64]

AdaptationResult = tuple[Array, Array, Array, int, bool, float, float, float]
"""(widths, weights, covariance, iterations, converged, max |dJ/d rho|, J before, J after)."""


def all_finite(*arrays: Array) -> bool:
    """Whether every element of the arrays is finite: their sum says so unless it overflows
    (then each is looked at)."""
    with np.errstate(over="ignore", invalid="ignore"):
        if math.isfinite(sum(float(a.sum()) for a in arrays)):
            return True
    return all(bool(np.isfinite(a).all()) for a in arrays)


def adapt_step(
    z2: Array,
    target: Array,
    widths: Array,
    initial_widths: Array,
    weights: Array,
    covariance: Array,
    *,
    width_floor_ratio: float,
    width_ceiling_ratio: float,
    learning_rate: float,
    gradient_tolerance: float,
    max_iterations: int,
    forgetting_factor: float,
    covariance_trace_max: float,
) -> AdaptationResult:
    """Widths by eq. 9 until eq. 12 (Fig. 4), each epoch kept only if it does not raise J
    (eq. 8) and kept within the floor and ceiling multiples of ``initial_widths``; then the
    weights and the covariance by RLS with forgetting factor (``rbf.rls_update``).

    ``z2`` holds the squared distances z_i^2 of the sample to the centres (eq. 5). Nothing is
    modified in place; ``learning_rate`` must be > 0 (alpha = 0 leaves eq. 9 nothing to do:
    ``rbf`` then takes its reference path).
    """
    scale = math.sqrt(4.0 * learning_rate)
    dot = np.dot
    # -e = [W, -t] @ [phi, 1] (eq. 7, 8); W' e = [-W'W, W't] @ [phi, 1]
    n = widths.shape[0]
    neg_error_map = np.empty((weights.shape[0], n + 1))
    neg_error_map[:, :n] = weights
    np.negative(target, neg_error_map[:, n])
    descent = _Descent(
        neg_zc=z2 / (-(scale * scale)),  # -z^2 / (4 alpha)
        neg_error_map=neg_error_map,
        weights=weights,
        low_v=initial_widths * (width_floor_ratio / scale),
        high_v=initial_widths * (width_ceiling_ratio / scale),
        # eq. 12 on the step g = alpha * dJ/d rho / sqrt(4 alpha)
        tolerance=gradient_tolerance * learning_rate / scale,
        max_iterations=max_iterations,
    )
    v0 = widths / scale
    outcome = descent.unclipped(v0) or descent.clipped(v0)
    v, ext, neg_error, iterations, converged, max_step, cost_before, cost = outcome
    phi = ext[:n]
    max_gradient = max_step * scale / learning_rate
    # Back in width units the floor and ceiling hold to rounding (one unit in the last place).
    new_widths = v * scale if iterations else widths.copy()

    # RLS (rbf.rls_update) at the adapted widths: phi and e are the accepted epoch's.
    p_phi = dot(covariance, phi)
    denominator = forgetting_factor + float(dot(phi, p_phi))
    gain = p_phi / denominator
    new_weights = weights - dot(neg_error[:, None], gain[None, :])  # W + e k'
    a = p_phi / math.sqrt(denominator)
    trace = (float(covariance.trace()) - float(dot(a, a))) / forgetting_factor
    shrink = 1.0 / forgetting_factor
    if trace > covariance_trace_max:
        shrink *= covariance_trace_max / trace
    new_cov = dot(a[:, None], a[None, :])  # a a' = k (P phi)', exactly symmetric
    np.subtract(covariance, new_cov, new_cov)
    np.multiply(new_cov, shrink, new_cov)
    return (
        new_widths,
        new_weights,
        new_cov,
        iterations,
        converged,
        max_gradient,
        cost_before,
        cost,
    )


_Outcome = tuple[Array, Array, Array, int, bool, float, float, float]
"""(v, [phi, 1], -e, iterations, converged, max |step|, J before, J after) of a descent."""


class _Descent:
    """The width descent of one sample in units v = rho / sqrt(4 alpha) (see the module)."""

    def __init__(
        self,
        *,
        neg_zc: Array,
        neg_error_map: Array,
        weights: Array,
        low_v: Array,
        high_v: Array,
        tolerance: float,
        max_iterations: int,
    ) -> None:
        self.neg_zc = neg_zc
        self.neg_error_map = neg_error_map
        self.weights = weights
        self.low_v = low_v
        self.high_v = high_v
        self.tolerance = tolerance
        self.max_iterations = max_iterations

    def evaluate(self, v: Array) -> tuple[Array, Array, Array, float]:
        """[phi, 1], -q = -z^2 / rho^2, -e and J (eq. 5-8) at scaled widths ``v``."""
        n = v.shape[0]
        ext = np.empty(n + 1)
        ext[n] = 1.0
        neg_q = self.neg_zc / (v * v)
        np.exp(neg_q, ext[:n])
        neg_error = np.dot(self.neg_error_map, ext)
        return ext, neg_q, neg_error, float(np.dot(neg_error, neg_error))

    def step_of(self, ext: Array, neg_q: Array, neg_error: Array, v: Array) -> Array:
        """The step of eq. 9 as v + step: phi (-q) (W'(-e)) / v = phi q (W' e) / v."""
        step = ext[: v.shape[0]] * neg_q
        step *= np.dot(neg_error, self.weights)
        step /= v
        return step

    def unclipped(self, v0: Array) -> _Outcome | None:
        """The descent with the cost test (eq. 8 not rising), the floor and ceiling and eq. 12
        all taken after the loop instead of in every epoch: the loop runs all epochs, keeping
        each trial, its [phi, 1] and its step, then J of every epoch is one product, and the
        result is the epoch at which Fig. 4's loop stops. None if a trial up to there left
        the floor or ceiling (then only ``clipped`` gives the reference's numbers)."""
        multiply, divide, exp, dot = np.multiply, np.divide, np.exp, np.dot
        n = v0.shape[0]
        m = self.max_iterations
        neg_zc, neg_error_map, weights = self.neg_zc, self.neg_error_map, self.weights
        trials = np.empty((m + 1, n))
        steps = np.empty((m + 1, n))
        exts = np.empty((m + 1, n + 1))
        neg_errors = np.empty((m + 1, neg_error_map.shape[0]))
        exts[:, n] = 1.0
        trials[0] = v0
        trial_rows, step_rows, ext_rows = list(trials), list(steps), list(exts)
        error_rows = list(neg_errors)
        phi_rows = list(exts[:, :n])  # first in the row: aligned for the vector loops of exp
        v2, neg_q, neg_back = np.empty(n), np.empty(n), np.empty(n)
        v, step = trial_rows[0], step_rows[0]
        with np.errstate(all="ignore"):  # epochs past the stop may run wild; they are unused
            for k in range(m + 1):
                if k:
                    v = trial_rows[k]
                    np.add(trial_rows[k - 1], step, v)  # eq. 9
                multiply(v, v, v2)
                divide(neg_zc, v2, neg_q)
                phi = phi_rows[k]
                exp(neg_q, phi)
                neg_error = error_rows[k]
                dot(neg_error_map, ext_rows[k], neg_error)  # -e
                dot(neg_error, weights, neg_back)  # -W' e
                step = step_rows[k]
                multiply(phi, neg_q, step)
                multiply(step, neg_back, step)
                divide(step, v, step)
        costs = np.einsum("ij,ij->i", neg_errors, neg_errors).tolist()  # eq. 8 per epoch
        tried = next((k for k in range(1, m + 1) if costs[k] > costs[k - 1]), m)
        iterations = tried - 1 if tried and costs[tried] > costs[tried - 1] else tried
        if tried:
            kept = trials[1 : tried + 1]
            if (kept < self.low_v).any() or (kept > self.high_v).any():
                return None
        converged = False
        peaks = np.abs(steps[: iterations + 1]).max(axis=1).tolist()
        met = next((k for k in range(1, iterations + 1) if peaks[k] <= self.tolerance), 0)
        if met:  # eq. 12
            converged, iterations = True, met
        return (
            trials[iterations].copy(),
            exts[iterations].copy(),
            neg_errors[iterations].copy(),
            iterations,
            converged,
            peaks[iterations],
            costs[0],
            costs[iterations],
        )

    def clipped(self, v0: Array) -> _Outcome:
        """The descent as Fig. 4 with every trial clipped to the floor and ceiling and eq. 12
        tested after each epoch (as ``rbf.RBFClassifier.adapt_widths``)."""
        v = v0
        ext, neg_q, neg_error, cost = self.evaluate(v)
        cost_before = cost
        step = self.step_of(ext, neg_q, neg_error, v)
        iterations = 0
        converged = False
        for _ in range(self.max_iterations):
            trial = np.minimum(np.maximum(v + step, self.low_v), self.high_v)  # eq. 9
            trial_ext, trial_neg_q, trial_neg_error, trial_cost = self.evaluate(trial)
            if trial_cost > cost:
                break
            v, ext, neg_error, cost = trial, trial_ext, trial_neg_error, trial_cost
            step = self.step_of(ext, trial_neg_q, neg_error, v)
            iterations += 1
            if float(np.abs(step).max()) <= self.tolerance:  # eq. 12
                converged = True
                break
        max_step = float(np.abs(step).max())
        return v, ext, neg_error, iterations, converged, max_step, cost_before, cost
