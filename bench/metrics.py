"""Scores of one on-line classification run over a test sequence (the metrics of issue 4).

Pure functions of the true and decided Table 1 states (and the size estimates) of each
sample, in the order the classifier saw them. Rates are fractions in [0, 1]; a rate whose
denominator is empty (e.g. the false alarm rate of a sequence without no-fault samples) is
NaN and printed as "n/a".
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dbc.states import STATES, EngineState, FaultFamily

__all__ = ["Metrics", "score", "state_changes", "METRIC_COLUMNS"]


@dataclass(frozen=True)
class Metrics:
    """What one run scored. See :func:`score` for the definitions."""

    samples: int
    misclassification: float
    false_alarm: float
    missed_detection: float
    isolation_accuracy: float
    size_error_pp: float
    delay_samples: float
    delay_s: float
    changes: int
    changes_caught: int

    def as_dict(self) -> dict[str, float | int]:
        return asdict(self)


METRIC_COLUMNS: tuple[tuple[str, str], ...] = (
    ("misclassification", "misclass."),
    ("false_alarm", "false alarm"),
    ("missed_detection", "missed det."),
    ("isolation_accuracy", "isolation"),
    ("size_error_pp", "size err. (pp)"),
    ("delay_samples", "delay (samples)"),
    ("delay_s", "delay (s)"),
    ("changes_caught", "changes caught"),
)
"""Metric attribute and table heading, in the order the tables show them."""


def state_changes(true_states: NDArray[np.int64]) -> NDArray[np.int64]:
    """Indices where the true state differs from the previous sample's (the first sample of
    each new block; the start of the sequence is not a change)."""
    return np.flatnonzero(np.diff(true_states) != 0) + 1


def _rate(hits: NDArray[np.bool_], among: NDArray[np.bool_]) -> float:
    n = int(among.sum())
    return float(hits[among].sum()) / n if n else math.nan


def score(
    true_states: ArrayLike,
    decided_states: ArrayLike,
    size_estimates_percent: ArrayLike,
    sample_s: float,
    states: tuple[EngineState, ...] = STATES,
) -> Metrics:
    """Score one run.

    - misclassification: samples whose decided state is not the true state;
    - false alarm: no-fault samples decided as any fault;
    - missed detection: fault samples decided as no fault;
    - isolation accuracy: fault samples decided as a fault, whose decided fault *family*
      (leak, EGR, temperature sensor, pressure sensor) is the true one;
    - size error: mean |estimated - true| fault size in percentage points of Table 1's sizes,
      over fault samples whose family was isolated correctly (the estimate is
      ``Diagnosis.size_estimate_percent``);
    - detection delay: at each change of the true state, the samples from the first sample
      of the new state until the first sample decided as that state (0 = right at once),
      averaged over the changes that were caught before the next change; ``changes_caught``
      counts those, out of ``changes``. ``delay_s`` is ``delay_samples`` x ``sample_s``.
    """
    truth = np.asarray(true_states, dtype=np.int64)
    decided = np.asarray(decided_states, dtype=np.int64)
    sizes = np.asarray(size_estimates_percent, dtype=np.float64)
    if not (truth.shape == decided.shape == sizes.shape) or truth.ndim != 1:
        raise ValueError("true states, decided states and size estimates must be 1-D, equal")
    family = np.array([list(FaultFamily).index(s.family) for s in states])
    true_size = np.array([s.size_percent for s in states])
    healthy = truth == 0
    faulty = ~healthy
    alarm = decided != 0
    same_family = family[decided] == family[truth]
    isolated = faulty & same_family

    size_error = (
        float(np.mean(np.abs(sizes[isolated] - true_size[truth[isolated]])))
        if isolated.any()
        else math.nan
    )

    starts = state_changes(truth)
    ends = np.append(starts[1:], len(truth))[: len(starts)]
    delays = []
    for start, end in zip(starts, ends, strict=True):
        right = np.flatnonzero(decided[start:end] == truth[start])
        if right.size:
            delays.append(int(right[0]))
    delay = float(np.mean(delays)) if delays else math.nan

    return Metrics(
        samples=len(truth),
        misclassification=float(np.mean(decided != truth)) if len(truth) else math.nan,
        false_alarm=_rate(alarm, healthy),
        missed_detection=_rate(~alarm, faulty),
        isolation_accuracy=_rate(same_family, faulty & alarm),
        size_error_pp=size_error,
        delay_samples=delay,
        delay_s=delay * sample_s,
        changes=len(starts),
        changes_caught=len(delays),
    )
