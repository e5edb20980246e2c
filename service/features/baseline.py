"""Baseline trims: the engine's own healthy residual offsets, learnt on-line and bounded.

No two engines are the nominal one: production spread (throttle flow, volumetric efficiency,
EGR temperature, displacement within their tolerances) and ageing give a healthy engine
residuals of a few percent, as large as the smallest faults (a 5 % leak moves the pressure
residual by about -3.5 %). A production ECU meets the same problem in its fuel system with
adaptive trims: learnt slowly in closed loop, bounded, and a "trim at limit" DTC when the
bound is reached. The trims here do the same for the four residuals of
``service.features.residuals``:

1. **Learning phase** (first start, or after a repair when the trims are reset): the first
   ``warmup_samples`` samples are learnt whatever the classifier says, as their running
   mean; all residuals but the speed, which the load of those seconds moves as much as the
   engine's own offset does (its trim is learnt by tracking only). Gated from the start
   (learning only what the classifier calls healthy), the trims would never move on exactly
   the engines that need them: their offsets make the classifier call them faulty. Only a
   sample with a residual beyond ``gross_limit`` (twice the bound: no production spread or
   ageing goes there) is counted but not learnt, so that a gross fault present at first
   start is not half-learnt away. During this phase the air-path monitors are not ready (no
   DTC is set from them).
   A commissioned engine (``learning_phase`` False, the setting ``trim_start = "commissioned"``
   that ``fdi-service calibrate`` writes) has no such phase: its nominal engine is fitted
   to it, the trims start at 0 and only track, so a fault present at first start is
   diagnosed as any other.
2. **Tracking**: afterwards only confident no-fault samples are learnt, by an exponentially
   weighted mean with a time constant of ``time_constant_samples`` (an hour by default: a
   leak that grows over minutes is reported long before the trims could follow it; ageing
   takes months).
3. **Bounds**: each trim stays within +-``bound``; a trim held at its bound means the
   engine has drifted further than the adaptation may absorb, reported as such
   (``at_limit``), never silently.

The classifier then sees ``residual - trim``. Works on one engine (shape ``(4,)``) or a batch
(``(N, 4)``); state is a plain dict for the service's state directory.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["BaselineConfig", "BaselineTrims"]

Array = NDArray[np.float64]
STATE_VERSION = 1


@dataclass(frozen=True)
class BaselineConfig:
    """How the trims learn (see the module docstring)."""

    warmup_samples: int = 20
    time_constant_samples: float = 7200.0
    bound: float = 0.08
    confidence: float = 0.7
    """The no-fault output a sample needs, besides being decided no-fault and known, to be
    learnt after the learning phase."""
    gross_factor: float = 2.0
    """Learning-phase samples with a residual beyond ``gross_factor * bound`` are not learnt."""
    learnt_in_phase: tuple[bool, ...] = (True, True, True, False)
    """Which residuals the learning phase learns (pressure, temperature, air flow, speed):
    not the speed, which the load moves as much as an engine's own offset (+-20 % load,
    +-5 % speed) and which a 10 s phase cannot tell apart; its trim is learnt by tracking."""
    learning_phase: bool = True
    """False for a commissioned engine (a nominal engine calibrated to it, docs/
    commissioning.md): no learning phase, the trims start at 0 and only track, so that a
    fault present at first start is not learnt away."""

    def __post_init__(self) -> None:
        if self.warmup_samples < 1:
            raise ValueError(f"warmup_samples={self.warmup_samples} must be >= 1")
        if not (math.isfinite(self.time_constant_samples) and self.time_constant_samples >= 1):
            raise ValueError(f"time_constant_samples={self.time_constant_samples} must be >= 1")
        if not (math.isfinite(self.bound) and self.bound > 0):
            raise ValueError(f"bound={self.bound} must be > 0")
        if not (math.isfinite(self.confidence) and 0 < self.confidence <= 1):
            raise ValueError(f"confidence={self.confidence} must be in (0, 1]")
        if not (math.isfinite(self.gross_factor) and self.gross_factor >= 1):
            raise ValueError(f"gross_factor={self.gross_factor} must be >= 1")


@dataclass
class BaselineTrims:
    """The trims of ``n_residuals`` residuals for ``engines`` engines (None: one engine,
    arrays without the leading axis)."""

    n_residuals: int = 4
    engines: int | None = None
    config: BaselineConfig = field(default_factory=BaselineConfig)
    trims: Array = field(init=False)
    learnt_samples: NDArray[np.int64] = field(init=False)
    _learnt_in_phase: NDArray[np.int64] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Forget everything learnt: the next samples are a new learning phase."""
        lead = () if self.engines is None else (self.engines,)
        self.trims = np.zeros((*lead, self.n_residuals))
        self.learnt_samples = np.zeros(lead, dtype=np.int64)
        self._learnt_in_phase = np.zeros(lead, dtype=np.int64)

    @property
    def learning(self) -> NDArray[np.bool_]:
        """True while the learning phase is not complete (per engine); never without one."""
        if not self.config.learning_phase:
            return np.zeros(self.learnt_samples.shape, dtype=bool)
        return self.learnt_samples < self.config.warmup_samples

    @property
    def at_limit(self) -> NDArray[np.bool_]:
        """Per residual (per engine): the trim is held at its bound."""
        return np.abs(self.trims) >= self.config.bound * (1.0 - 1e-9)

    def correct(self, residuals: ArrayLike) -> Array:
        """What the classifier sees: the residuals less the engine's trims."""
        return np.asarray(residuals, dtype=np.float64) - self.trims

    def learn(self, residuals: ArrayLike, confident_healthy: ArrayLike) -> None:
        """Learn one sample (per engine) of the *uncorrected* residuals.

        In the learning phase every sample counts (running mean); afterwards only where
        ``confident_healthy`` (exponentially weighted mean). Non-finite samples are skipped.
        """
        r = np.asarray(residuals, dtype=np.float64)
        finite = np.all(np.isfinite(r), axis=-1)
        bound = self.config.bound
        plausible = np.all(
            np.abs(np.where(np.isfinite(r), r, 0.0)) <= self.config.gross_factor * bound, axis=-1
        )
        warm = self.learning & finite
        learn_warm = warm & plausible
        track = ~self.learning & finite & np.asarray(confident_healthy, dtype=bool)
        count = self.learnt_samples + 1
        # The running mean of the learning phase over the samples learnt so far.
        self._learnt_in_phase = np.where(
            learn_warm, self._learnt_in_phase + 1, self._learnt_in_phase
        )
        gain = np.where(
            learn_warm,
            1.0 / np.maximum(self._learnt_in_phase, 1),
            np.where(track, 1.0 / self.config.time_constant_samples, 0.0),
        )
        step = np.where(np.isfinite(r), r - self.trims, 0.0)
        in_phase = np.asarray(self.config.learnt_in_phase, dtype=bool)
        if in_phase.shape == (self.n_residuals,):
            step = np.where(learn_warm[..., None] & ~in_phase, 0.0, step)
        self.trims = np.clip(self.trims + gain[..., None] * step, -bound, bound)
        self.learnt_samples = np.where(warm | track, count, self.learnt_samples)

    # --- persistence (the state directory) ---

    def to_dict(self) -> dict[str, Any]:
        if self.engines is not None:
            raise ValueError("only one engine's trims are stored")
        return {
            "version": STATE_VERSION,
            "trims": [float(v) for v in self.trims],
            "learnt_samples": int(self.learnt_samples),
        }

    def load_dict(self, data: object) -> None:
        """Take trims saved by :meth:`to_dict`; ValueError (nothing changed) if malformed."""
        if not isinstance(data, dict) or data.get("version") != STATE_VERSION:
            raise ValueError(f"baseline trims: expected version {STATE_VERSION}, got {data!r}")
        trims = data.get("trims")
        count = data.get("learnt_samples")
        if (
            not isinstance(trims, list)
            or len(trims) != self.n_residuals
            or not all(isinstance(v, int | float) and math.isfinite(v) for v in trims)
        ):
            raise ValueError(f"baseline trims: 'trims' must be {self.n_residuals} numbers")
        if not isinstance(count, int) or isinstance(count, bool) or count < 0:
            raise ValueError("baseline trims: 'learnt_samples' must be an integer >= 0")
        bound = self.config.bound
        self.trims = np.clip(np.array(trims, dtype=np.float64), -bound, bound)
        self.learnt_samples = np.array(count, dtype=np.int64)
        # A learning phase cut short by a restart goes on from the trims' mean so far.
        self._learnt_in_phase = np.array(min(count, self.config.warmup_samples), dtype=np.int64)
