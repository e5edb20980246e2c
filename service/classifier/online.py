"""On-line fault diagnosis with classifier adaptation, one sample at a time (Sec. 4, Fig. 4).

Each ``OnlineClassifier.step(x_raw)``:

1. normalises the raw measurements (Sec. 5.1) and computes the 17 network outputs (eq. 5-7);
2. forms the residuals r_j, the mean |y_j - yhat_j| over the last M samples (eq. 10), against
   the on-line target before modification, which is the no-fault target (the engine is taken as
   healthy until a fault fires); output j fires when r_j >= r_t (eq. 11);
3. decides the state: the fault output with the largest fired residual, else no fault;
4. if adapting, modifies the target to the decided state's one-hot (Fig. 4) and adapts the
   widths by eq. 9 until eq. 12 or the iteration cap, then the weights by RLS. By default
   (``confident_learning``) only a sample whose decided output reaches r_t is learned, so
   that undecided samples are not learned as 'no fault' (docs/classifier.md, departures).

An input far from every centre (farther than ``novelty_factor`` times the largest
nearest-centre distance met in training) is flagged ``unknown`` and not learned from.
"""

from __future__ import annotations

import copy
import functools
import logging
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dbc.states import STATES, EngineState, FaultFamily
from service.classifier.normalisation import SteadyStateNormaliser
from service.classifier.rbf import RBFClassifier

__all__ = [
    "Diagnosis",
    "NonFiniteInputError",
    "OnlineClassifier",
    "misclassified",
    "size_estimate_percent",
]

_log = logging.getLogger(__name__)


class NonFiniteInputError(ValueError):
    """A measurement vector holds NaN or infinity; the classifier was left unchanged."""


@dataclass(frozen=True)
class Diagnosis:
    """The outcome of one on-line step."""

    state: int  # decided Table 1 state 0-16
    family: FaultFamily  # FaultFamily.NONE for no fault
    size_percent: float  # Table 1 size of the decided state, as Fault.size_percent
    size_estimate_percent: float  # continuous estimate between trained sizes (see below)
    outputs: NDArray[np.float64]  # the 17 network outputs yhat (before this step's adaptation)
    residuals: NDArray[np.float64]  # eq. 10 residuals r_j
    fired: bool  # some fault output fired (eq. 11)
    unknown: bool  # input unlike any trained state (far from the training region)


@functools.lru_cache(maxsize=8)
def _size_tables(
    states: tuple[EngineState, ...],
) -> tuple[tuple[tuple[int, ...], ...], NDArray[np.float64]]:
    """Per state, the indices of the states of its family and direction; and every size."""
    sizes = np.array([s.size_percent for s in states])
    members = tuple(
        tuple(
            o.index
            for o in states
            if o.family is s.family
            and math.copysign(1.0, sizes[o.index]) == math.copysign(1.0, sizes[s.index])
        )
        for s in states
    )
    return members, sizes


def size_estimate_percent(
    state: int, outputs: NDArray[np.float64], states: tuple[EngineState, ...] = STATES
) -> float:
    """A continuous fault size: the mean of the Table 1 sizes of the decided state's family,
    weighted by their outputs clipped at zero. For sensors only the sizes of the same sign
    (over- or under-reading) take part. The estimate thus lies between the family's trained
    sizes and never beyond them; no fault gives 0."""
    members, sizes = _size_tables(states)
    return _estimate(state, outputs, members, sizes)


def _estimate(
    state: int,
    outputs: NDArray[np.float64],
    members: tuple[tuple[int, ...], ...],
    sizes: NDArray[np.float64],
) -> float:
    if state == 0:  # no fault
        return 0.0
    index = list(members[state])
    weights = np.clip(outputs[index], 0.0, None)
    total = float(weights.sum())
    if total <= 0.0:
        return float(sizes[state])
    return float(weights @ sizes[index] / total)


class OnlineClassifier:
    """A fitted RBF network run on-line as Fig. 4, on raw measurement vectors
    ``[throttle_deg, manifold_pressure_bar, manifold_temperature_k, engine_speed_krpm]``.

    ``adapt=False`` keeps the network fixed (the paper's non-adaptive classifier).
    ``residual_window`` is M of eq. 10, ``threshold`` r_t of eq. 11.
    """

    def __init__(
        self,
        network: RBFClassifier,
        normaliser: SteadyStateNormaliser,
        *,
        residual_window: int = 1,
        threshold: float = 0.5,
        adapt: bool = True,
        novelty_factor: float = 1.5,
        confident_learning: bool = True,
        states: tuple[EngineState, ...] = STATES,
    ) -> None:
        network.check_is_fitted()
        if not np.array_equal(network.classes_, np.arange(len(states))):
            raise ValueError(
                f"the network's classes {network.classes_.tolist()} are not the "
                f"{len(states)} Table 1 states 0-{len(states) - 1}"
            )
        if network.centres_.shape[1] != len(normaliser.steady_state):
            raise ValueError("the network's inputs and the normaliser's measurements differ")
        if not (math.isfinite(threshold) and threshold > 0):
            raise ValueError(f"threshold r_t={threshold} must be a positive number")
        if not (math.isfinite(novelty_factor) and novelty_factor > 0):
            raise ValueError(f"novelty_factor={novelty_factor} must be a positive number")
        self.network = network
        self.normaliser = normaliser
        self._residual_window = int(residual_window)
        self.threshold = float(threshold)
        self.adapt = bool(adapt)
        self.novelty_factor = float(novelty_factor)
        self.confident_learning = bool(confident_learning)
        self.states = states
        self.provenance: dict[str, object] = {}  # where the model came from (model_io)
        if states[0].family is not FaultFamily.NONE:
            raise ValueError("state 0 must be the no-fault state")
        self._members, self._sizes = _size_tables(states)
        self._no_fault_target = np.zeros(len(states))
        self._no_fault_target[0] = 1.0
        self.residual_window = int(residual_window)  # validates, then reset()

    @property
    def residual_window(self) -> int:
        """M of eq. 10; setting it restarts the residual history."""
        return self._residual_window

    @residual_window.setter
    def residual_window(self, value: int) -> None:
        if int(value) < 1:
            raise ValueError(f"residual_window M={value} must be >= 1")
        self._residual_window = int(value)
        self.reset()

    def reset(self) -> None:
        """Forget the residual history (not the adapted network)."""
        self.history = np.zeros((self.residual_window, len(self.states)))
        self.samples_seen = 0

    @property
    def novelty_radius(self) -> float:
        """Normalised distance from the nearest centre beyond which an input is unknown."""
        return self.novelty_factor * self.network.training_radius_

    def step(self, x_raw: ArrayLike) -> Diagnosis:
        """Diagnose one raw measurement vector and (if ``adapt``) adapt to it (Fig. 4)."""
        x = np.asarray(x_raw, dtype=np.float64)
        names = self.normaliser.names
        if x.shape != (len(names),):
            raise ValueError(
                f"expected {len(names)} measurements ({', '.join(names)}), got {x.shape}"
            )
        if not np.all(np.isfinite(x)):
            bad = [
                f"{n}={v}" for n, v in zip(names, x.tolist(), strict=True) if not math.isfinite(v)
            ]
            raise NonFiniteInputError(f"non-finite measurement {', '.join(bad)}; sample ignored")
        z = self.normaliser.normalise(x)
        network = self.network
        outputs = network.outputs_one(z)

        # eq. 10 over a ring buffer of the last M absolute errors
        self.history[self.samples_seen % self.residual_window] = np.abs(
            self._no_fault_target - outputs
        )
        self.samples_seen += 1
        filled = min(self.samples_seen, self.residual_window)
        residuals = self.history[:filled].mean(axis=0)

        fault_residuals = residuals[1:]
        fired_mask = fault_residuals >= self.threshold  # eq. 11
        fired = bool(np.any(fired_mask))
        state = int(1 + np.argmax(np.where(fired_mask, fault_residuals, -np.inf))) if fired else 0

        distance = math.sqrt(float(np.min(np.sum((network.centres_ - z) ** 2, axis=1))))
        unknown = distance > self.novelty_radius

        learn = self.adapt and not unknown
        if learn and self.confident_learning:
            learn = bool(outputs[state] >= self.threshold)
        if learn:
            target = np.zeros(len(self.states))
            target[state] = 1.0  # target modification (Fig. 4)
            try:
                network.adapt_one(z, target)
            except FloatingPointError as exc:  # not applied: the network is as before
                _log.warning("adaptation skipped at sample %d: %s", self.samples_seen, exc)

        decided = self.states[state]
        return Diagnosis(
            state=state,
            family=decided.family,
            size_percent=float(self._sizes[state]),
            size_estimate_percent=_estimate(state, outputs, self._members, self._sizes),
            outputs=outputs,
            residuals=residuals,
            fired=fired,
            unknown=unknown,
        )


def misclassified(
    classifier: OnlineClassifier,
    X_raw: ArrayLike,
    states: ArrayLike,
    *,
    adapt: bool,
    confident_learning: bool | None = None,
) -> int:
    """How many of the samples ``X_raw`` (in time order) a copy of ``classifier``, started
    afresh, decides as another state than ``states``; the classifier itself is untouched."""
    online = copy.deepcopy(classifier)
    online.adapt = adapt
    if confident_learning is not None:
        online.confident_learning = confident_learning
    online.reset()
    truth = np.asarray(states)
    return sum(
        online.step(x).state != int(s) for x, s in zip(np.asarray(X_raw), truth, strict=True)
    )

