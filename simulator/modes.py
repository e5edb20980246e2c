"""Operating modes (Sec. 5.1 and 6): throttle profiles, speed references with a PID, loads.

One family of time profiles serves all three inputs: an open-loop throttle angle [deg], a
closed-loop speed reference [krpm] and a load-power factor [-] (multiplying k_b n^3):

=====================  ===============================  ======================================
text                   profile                          value at time t
=====================  ===============================  ======================================
``30`` / ``constant:30``  :class:`Constant`             30
``step:22:38@5``       :class:`Step`                    22 before 5 s, 38 from 5 s on
``sine:25:35:20``      :class:`Sine` (low, high, period) 30 + 5 sin(2 pi t / 20)
``saw:25:35:20``       :class:`Sawtooth`                ramps 25 -> 35 in each 20 s, then drops
``random:20:40:6``     :class:`RandomSteps` (hold 6 s)  a new uniform value in 20-40 every 6 s
=====================  ===============================  ======================================

(``sawtooth:`` and ``random:20:40:6:SEED`` are accepted too.) An :class:`OperatingMode` is an
open-loop throttle profile *or* a speed reference (then :class:`SpeedController`, a PID on the
throttle, plays the driver of Sec. 6), plus a load profile. :func:`parse_mode` reads
``constant:30``, ``step:22:38@5`` ... (open loop) or ``pid:3.0``, ``pid:sine:2.5:3.5:30``
(closed loop); :func:`parse_load` reads a load profile. A :class:`Scenario` (mode, load,
faults, noise, ageing) loads from JSON for ``engine-sim run --scenario FILE``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from dbc.states import Fault
from simulator.faults import parse_fault

__all__ = [
    "Constant",
    "Step",
    "Sine",
    "Sawtooth",
    "RandomSteps",
    "Profile",
    "PidGains",
    "OperatingMode",
    "SpeedController",
    "Scenario",
    "parse_profile",
    "parse_mode",
    "parse_load",
    "load_scenario",
    "NOMINAL_THROTTLE_DEG",
]

NOMINAL_THROTTLE_DEG = 30.0
"""The middle operating point of Sec. 5.1 (the normalisation reference)."""

_FROZEN = ConfigDict(frozen=True, extra="forbid")


class _Profile(BaseModel):
    model_config = _FROZEN

    def __call__(self, t_s: float) -> float:
        raise NotImplementedError

    @property
    def start_value(self) -> float:
        """The value the run starts from (its initial steady state is computed there)."""
        return self(0.0)


class Constant(_Profile):
    kind: Literal["constant"] = "constant"
    value: float

    def __call__(self, t_s: float) -> float:
        return self.value


class Step(_Profile):
    """``initial`` until ``at_s``, then ``final`` (Table 2's throttle changes)."""

    kind: Literal["step"] = "step"
    initial: float
    final: float
    at_s: float = Field(default=0.0, ge=0)

    def __call__(self, t_s: float) -> float:
        return self.final if t_s >= self.at_s else self.initial

    @property
    def start_value(self) -> float:
        return self.initial


class Sine(_Profile):
    """Oscillates between ``low`` and ``high``, starting at the middle and rising."""

    kind: Literal["sine"] = "sine"
    low: float
    high: float
    period_s: float = Field(gt=0)

    def __call__(self, t_s: float) -> float:
        mid = 0.5 * (self.low + self.high)
        return mid + 0.5 * (self.high - self.low) * math.sin(2.0 * math.pi * t_s / self.period_s)


class Sawtooth(_Profile):
    """Ramps from ``low`` to ``high`` over each period, then drops back."""

    kind: Literal["sawtooth"] = "sawtooth"
    low: float
    high: float
    period_s: float = Field(gt=0)

    def __call__(self, t_s: float) -> float:
        phase = (t_s / self.period_s) % 1.0
        return self.low + (self.high - self.low) * phase


class RandomSteps(_Profile):
    """A new value drawn uniformly from [low, high] every ``hold_s`` (seeded, repeatable)."""

    kind: Literal["random"] = "random"
    low: float
    high: float
    hold_s: float = Field(default=6.0, gt=0)
    seed: int = 0

    def __call__(self, t_s: float) -> float:
        index = max(int(t_s // self.hold_s), 0)
        # One generator per hold interval keeps the value a pure function of t.
        draw = np.random.default_rng([self.seed, index]).random()
        return self.low + (self.high - self.low) * float(draw)


Profile = Annotated[Constant | Step | Sine | Sawtooth | RandomSteps, Field(discriminator="kind")]


class PidGains(BaseModel):
    """PID on the throttle [deg] from the speed error [krpm] (the driver of Sec. 6)."""

    model_config = _FROZEN
    kp_deg_per_krpm: float = Field(default=15.0, ge=0)
    ki_deg_per_krpm_s: float = Field(default=8.0, ge=0)
    kd_deg_s_per_krpm: float = Field(default=0.0, ge=0)
    throttle_min_deg: float = Field(default=5.0, ge=0, le=90)
    throttle_max_deg: float = Field(default=70.0, ge=0, le=90)


class OperatingMode(BaseModel):
    """Open-loop ``throttle`` [deg] or closed-loop ``speed_reference`` [krpm], and a load."""

    model_config = _FROZEN
    throttle: Profile | None = None
    speed_reference: Profile | None = None
    load: Profile = Constant(value=1.0)
    pid: PidGains = PidGains()

    @model_validator(mode="after")
    def _one_input(self) -> OperatingMode:
        if (self.throttle is None) == (self.speed_reference is None):
            raise ValueError("an operating mode has either a throttle or a speed_reference")
        return self

    @property
    def closed_loop(self) -> bool:
        return self.speed_reference is not None

    @classmethod
    def open_loop(cls, throttle: Profile, load: Profile | None = None) -> OperatingMode:
        return cls(throttle=throttle, load=load or Constant(value=1.0))

    @classmethod
    def speed_controlled(cls, reference: Profile, load: Profile | None = None) -> OperatingMode:
        return cls(speed_reference=reference, load=load or Constant(value=1.0))


class SpeedController:
    """Discrete PID with output clamping and conditional-integration anti-windup.

    The throttle is held between updates (a digital controller at the integration step).
    """

    def __init__(self, gains: PidGains, initial_throttle_deg: float) -> None:
        self.gains = gains
        # Start bumpless: the integral holds the throttle of the initial steady state.
        self._integral_deg = initial_throttle_deg
        self._previous_error: float | None = None

    def update(self, error_krpm: float, dt_s: float) -> float:
        g = self.gains
        derivative = 0.0
        if self._previous_error is not None and dt_s > 0.0:
            derivative = (error_krpm - self._previous_error) / dt_s
        self._previous_error = error_krpm
        candidate = self._integral_deg + g.ki_deg_per_krpm_s * error_krpm * dt_s
        unclamped = candidate + g.kp_deg_per_krpm * error_krpm + g.kd_deg_s_per_krpm * derivative
        throttle = min(max(unclamped, g.throttle_min_deg), g.throttle_max_deg)
        if throttle == unclamped or (unclamped > throttle) != (error_krpm > 0.0):
            self._integral_deg = candidate
        return throttle


_PROFILE_ARITY = {
    "constant": 1,
    "sine": 3,
    "saw": 3,
    "sawtooth": 3,
    "random": 3,
}


def parse_profile(text: str) -> Constant | Step | Sine | Sawtooth | RandomSteps:
    """Parse a profile text (see the module docstring); ValueError names what is wrong."""
    spec = text.strip().lower()
    try:
        return Constant(value=float(spec))
    except ValueError:
        pass
    kind, _, rest = spec.partition(":")
    try:
        if kind == "step":
            levels, at, when = rest.partition("@")
            initial, final = (float(v) for v in levels.split(":"))
            return Step(initial=initial, final=final, at_s=float(when.rstrip("s")) if at else 0)
        if kind not in _PROFILE_ARITY:
            raise ValueError(f"unknown profile kind {kind!r}")
        values = [float(v.rstrip("s")) for v in rest.split(":")] if rest else []
        if kind == "random" and len(values) == 4:
            low, high, hold, seed = values
            return RandomSteps(low=low, high=high, hold_s=hold, seed=int(seed))
        if len(values) != _PROFILE_ARITY[kind]:
            raise ValueError(f"{kind} takes {_PROFILE_ARITY[kind]} numbers")
        if kind == "constant":
            return Constant(value=values[0])
        low, high, period = values
        if kind == "sine":
            return Sine(low=low, high=high, period_s=period)
        if kind == "random":
            return RandomSteps(low=low, high=high, hold_s=period)
        return Sawtooth(low=low, high=high, period_s=period)
    except (ValueError, ValidationError) as exc:
        raise ValueError(
            f"bad profile {text!r} ({exc}); expected e.g. 30, constant:30, step:22:38@5, "
            "sine:25:35:20, saw:25:35:20, random:20:40:6"
        ) from None


def parse_mode(text: str, load: str | None = None) -> OperatingMode:
    """``PROFILE`` = open-loop throttle [deg]; ``pid:PROFILE`` = speed reference [krpm].

    Examples: ``constant:30``, ``step:22:38@5``, ``pid:3.0``, ``pid:sine:2.5:3.5:30``.
    ``load`` is an optional load profile text (:func:`parse_load`).
    """
    spec = text.strip()
    load_profile = parse_load(load) if load is not None else Constant(value=1.0)
    if spec.lower().startswith("pid:"):
        return OperatingMode.speed_controlled(parse_profile(spec[4:]), load_profile)
    return OperatingMode.open_loop(parse_profile(spec), load_profile)


def parse_load(text: str) -> Constant | Step | Sine | Sawtooth | RandomSteps:
    """A load-power factor profile: ``1.0``, ``sine:0.8:1.2:30``, ``saw:0.8:1.2:30`` ..."""
    return parse_profile(text)


class Scenario(BaseModel):
    """What a run does: operating mode, faults (``parse_fault`` texts), noise, ageing.

    JSON example::

        {"mode": {"speed_reference": {"kind": "sine", "low": 2.5, "high": 3.5,
                                      "period_s": 30}},
         "faults": ["leak:0.10@20s", "pressure-over-20@60"],
         "noise_fraction": 0.02, "aged": false, "seed": 1}
    """

    model_config = _FROZEN
    mode: OperatingMode = OperatingMode(throttle=Constant(value=NOMINAL_THROTTLE_DEG))
    faults: tuple[str, ...] = ()
    noise_fraction: float = Field(default=0.0, ge=0, le=0.5)
    aged: bool = False
    seed: int | None = None

    @field_validator("faults")
    @classmethod
    def _faults_parse(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        for text in value:
            parse_fault(text)
        return value

    def fault_list(self) -> list[Fault]:
        return [parse_fault(text) for text in self.faults]


def load_scenario(path: str | Path) -> Scenario:
    """Read a :class:`Scenario` JSON file; ValueError names the file and what is wrong."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ValueError(f"cannot read scenario file {p}: {exc.strerror or exc}") from None
    try:
        return Scenario.model_validate_json(text)
    except ValidationError as exc:
        raise ValueError(f"bad scenario file {p}: {exc}") from None
