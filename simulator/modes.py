"""Operating modes (Sec. 5.1 and 6): throttle profiles, speed references with a PID, loads,
and the ambient the engine runs in.

One family of time profiles serves all five inputs: an open-loop throttle angle [deg], a
closed-loop speed reference [krpm], a load-power factor [-] (multiplying k_b n^3), and the
ambient pressure [bar] and temperature [K] (:class:`Ambient`):

=====================  ===============================  ======================================
text                   profile                          value at time t
=====================  ===============================  ======================================
``30`` / ``constant:30``  :class:`Constant`             30
``step:22:38@5``       :class:`Step`                    22 before 5 s, 38 from 5 s on
``sine:25:35:20``      :class:`Sine` (low, high, period) 30 + 5 sin(2 pi t / 20)
``saw:25:35:20``       :class:`Sawtooth`                ramps 25 -> 35 in each 20 s, then drops
``random:20:40:6``     :class:`RandomSteps` (hold 6 s)  a new uniform value in 20-40 every 6 s
``ramp:1.013:0.75:0:1200``  :class:`Ramp` (start, end,  1.013 until 0 s, linear to 0.75 over
                       at, duration)                    1200 s, then 0.75
``roundtrip:1.013:0.75:60:1200:300``  :class:`RoundTrip`  1.013 until 60 s, to 0.75 over 1200 s,
                       (start, end, at, ramp[, hold])   held 300 s, back to 1.013 over 1200 s
=====================  ===============================  ======================================

(``sawtooth:`` and ``random:20:40:6:SEED`` are accepted too.) An :class:`OperatingMode` is an
open-loop throttle profile *or* a speed reference (then :class:`SpeedController`, a PID on the
throttle, plays the driver of Sec. 6), plus a load profile. :func:`parse_mode` reads
``constant:30``, ``step:22:38@5`` ... (open loop) or ``pid:3.0``, ``pid:sine:2.5:3.5:30``
(closed loop); :func:`parse_load` reads a load profile. :class:`Ambient` holds the ambient
pressure and temperature profiles (each within :data:`AMBIENT_PRESSURE_RANGE_BAR` /
:data:`AMBIENT_TEMPERATURE_RANGE_K`; none: the engine's constant ``ambient_pressure_bar`` /
``ambient_temperature_k``), read by :func:`parse_ambient_pressure` and
:func:`parse_ambient_temperature`. A :class:`Scenario` (mode, load, ambient, faults, noise,
ageing) loads from JSON for ``engine-sim run --scenario FILE``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from dbc.states import AnyFault
from simulator.faults import check_faults, parse_any_fault
from simulator.params import AGED_DEFAULT, DEFAULT_PARAMETERS, EngineParameters

__all__ = [
    "Constant",
    "Step",
    "Sine",
    "Sawtooth",
    "RandomSteps",
    "Ramp",
    "RoundTrip",
    "Profile",
    "AnyProfile",
    "Ambient",
    "AMBIENT_PRESSURE_RANGE_BAR",
    "AMBIENT_TEMPERATURE_RANGE_K",
    "PidGains",
    "OperatingMode",
    "SpeedController",
    "Scenario",
    "parse_profile",
    "parse_mode",
    "parse_load",
    "parse_ambient_pressure",
    "parse_ambient_temperature",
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

    @property
    def bounds(self) -> tuple[float, float]:
        """(lowest, highest) value the profile takes at any time."""
        raise NotImplementedError


class Constant(_Profile):
    kind: Literal["constant"] = "constant"
    value: float

    def __call__(self, t_s: float) -> float:
        return self.value

    @property
    def bounds(self) -> tuple[float, float]:
        return self.value, self.value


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

    @property
    def bounds(self) -> tuple[float, float]:
        return min(self.initial, self.final), max(self.initial, self.final)


class _Between(_Profile):
    """A profile that moves between ``low`` and ``high``."""

    low: float
    high: float

    @property
    def bounds(self) -> tuple[float, float]:
        return min(self.low, self.high), max(self.low, self.high)


class Sine(_Between):
    """Oscillates between ``low`` and ``high``, starting at the middle and rising."""

    kind: Literal["sine"] = "sine"
    period_s: float = Field(gt=0)

    def __call__(self, t_s: float) -> float:
        mid = 0.5 * (self.low + self.high)
        return mid + 0.5 * (self.high - self.low) * math.sin(2.0 * math.pi * t_s / self.period_s)


class Sawtooth(_Between):
    """Ramps from ``low`` to ``high`` over each period, then drops back."""

    kind: Literal["sawtooth"] = "sawtooth"
    period_s: float = Field(gt=0)

    def __call__(self, t_s: float) -> float:
        phase = (t_s / self.period_s) % 1.0
        return self.low + (self.high - self.low) * phase


class RandomSteps(_Between):
    """A new value drawn uniformly from [low, high] every ``hold_s`` (seeded, repeatable)."""

    kind: Literal["random"] = "random"
    hold_s: float = Field(default=6.0, gt=0)
    seed: int = 0

    def __call__(self, t_s: float) -> float:
        index = max(int(t_s // self.hold_s), 0)
        # One generator per hold interval keeps the value a pure function of t.
        draw = np.random.default_rng([self.seed, index]).random()
        return self.low + (self.high - self.low) * float(draw)


def _clipped(x: float) -> float:
    """x within [0, 1] (the arithmetic simulator.profile_arrays repeats on arrays)."""
    return min(max(x, 0.0), 1.0)


class _Travel(_Profile):
    """A profile that travels from ``start`` to ``end``."""

    start: float
    end: float
    at_s: float = Field(default=0.0, ge=0)

    @property
    def bounds(self) -> tuple[float, float]:
        return min(self.start, self.end), max(self.start, self.end)


class Ramp(_Travel):
    """``start`` until ``at_s``, then linear to ``end`` over ``duration_s``, then ``end``
    (a climb or a descent: ``ramp:1.013:0.75:0:1200`` for 1,013 -> 750 mbar in 20 min)."""

    kind: Literal["ramp"] = "ramp"
    duration_s: float = Field(gt=0)

    def __call__(self, t_s: float) -> float:
        return self.start + (self.end - self.start) * _clipped((t_s - self.at_s) / self.duration_s)


class RoundTrip(_Travel):
    """``start`` until ``at_s``, linear to ``end`` over ``ramp_s``, held there ``hold_s``, and
    back to ``start`` over ``ramp_s`` (up a mountain pass and down again)."""

    kind: Literal["roundtrip"] = "roundtrip"
    ramp_s: float = Field(gt=0)
    hold_s: float = Field(default=0.0, ge=0)

    def __call__(self, t_s: float) -> float:
        out = _clipped((t_s - self.at_s) / self.ramp_s)
        back = _clipped((t_s - self.at_s - self.ramp_s - self.hold_s) / self.ramp_s)
        return self.start + (self.end - self.start) * (out - back)


AnyProfile = Constant | Step | Sine | Sawtooth | RandomSteps | Ramp | RoundTrip
Profile = Annotated[AnyProfile, Field(discriminator="kind")]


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
    "ramp": 4,
    "roundtrip": 4,
}


def parse_profile(text: str) -> AnyProfile:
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
        if kind == "roundtrip" and len(values) == 5:
            start, end, at_s, ramp_s, hold_s = values
            return RoundTrip(start=start, end=end, at_s=at_s, ramp_s=ramp_s, hold_s=hold_s)
        if len(values) != _PROFILE_ARITY[kind]:
            raise ValueError(f"{kind} takes {_PROFILE_ARITY[kind]} numbers")
        if kind == "constant":
            return Constant(value=values[0])
        if kind == "ramp":
            start, end, at_s, duration_s = values
            return Ramp(start=start, end=end, at_s=at_s, duration_s=duration_s)
        if kind == "roundtrip":
            start, end, at_s, ramp_s = values
            return RoundTrip(start=start, end=end, at_s=at_s, ramp_s=ramp_s)
        low, high, period = values
        if kind == "sine":
            return Sine(low=low, high=high, period_s=period)
        if kind == "random":
            return RandomSteps(low=low, high=high, hold_s=period)
        return Sawtooth(low=low, high=high, period_s=period)
    except (ValueError, ValidationError) as exc:
        raise ValueError(
            f"bad profile {text!r} ({_reason(exc)}); expected e.g. 30, constant:30, "
            "step:22:38@5, sine:25:35:20, saw:25:35:20, random:20:40:6, "
            "ramp:1.013:0.75:0:1200, roundtrip:1.013:0.75:60:1200:300"
        ) from None


def _reason(exc: Exception) -> str:
    """A ValueError's text, or a pydantic error's first message with its field."""
    if isinstance(exc, ValidationError):
        first = exc.errors()[0]
        where = ".".join(str(part) for part in first["loc"])
        return f"{where}: {first['msg']}" if where else str(first["msg"])
    return str(exc)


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


def parse_load(text: str) -> AnyProfile:
    """A load-power factor profile: ``1.0``, ``sine:0.8:1.2:30``, ``saw:0.8:1.2:30`` ..."""
    return parse_profile(text)


# --- ambient ------------------------------------------------------------------------------------

AMBIENT_PRESSURE_RANGE_BAR = (0.5, 1.1)
"""Ambient pressures a profile may take [bar]: about 5,500 m up to a strong high below sea level."""
AMBIENT_TEMPERATURE_RANGE_K = (230.0, 330.0)
"""Ambient temperatures a profile may take [K]: -43 to +57 degC."""

_AMBIENT_QUANTITIES = {
    "pressure": (AMBIENT_PRESSURE_RANGE_BAR, "bar", "1.013 at sea level, 0.80 at about 2,000 m"),
    "temperature": (AMBIENT_TEMPERATURE_RANGE_K, "K", "298 = 25 degC, 268 = -5 degC"),
}


def check_ambient(quantity: str, profile: AnyProfile) -> AnyProfile:
    """``profile`` if every value it takes lies in the range of ambient ``quantity``
    (``pressure`` or ``temperature``); ValueError naming the values and the range if not."""
    (low, high), unit, hint = _AMBIENT_QUANTITIES[quantity]
    lowest, highest = profile.bounds
    if not (math.isfinite(lowest) and math.isfinite(highest)):
        raise ValueError(f"ambient {quantity} must be finite, got {lowest:g}-{highest:g}")
    if lowest < low or highest > high:
        taken = f"{lowest:g}" if lowest == highest else f"{lowest:g}-{highest:g}"
        raise ValueError(
            f"ambient {quantity} {taken} {unit} is outside {low:g}-{high:g} {unit} "
            f"(in {unit}: {hint})"
        )
    return profile


def _as_profile(value: object) -> object:
    """A profile field of the ambient: a text (``ramp:1.013:0.75:0:1200``) is parsed."""
    if isinstance(value, str):
        return parse_profile(value)
    if isinstance(value, int | float) and not isinstance(value, bool):
        return Constant(value=float(value))
    return value


def _in_range(quantity: str) -> Callable[[AnyProfile | None], AnyProfile | None]:
    def check(profile: AnyProfile | None) -> AnyProfile | None:
        return None if profile is None else check_ambient(quantity, profile)

    return check


AmbientPressure = Annotated[
    Profile | None, BeforeValidator(_as_profile), AfterValidator(_in_range("pressure"))
]
"""An ambient pressure profile field [bar] (a text or a number is read as a profile)."""
AmbientTemperature = Annotated[
    Profile | None, BeforeValidator(_as_profile), AfterValidator(_in_range("temperature"))
]
"""An ambient temperature profile field [K] (a text or a number is read as a profile)."""


def parse_ambient_pressure(text: str) -> AnyProfile:
    """An ambient pressure profile [bar] within :data:`AMBIENT_PRESSURE_RANGE_BAR`:
    ``0.8``, ``ramp:1.013:0.75:0:1200``, ``roundtrip:1.013:0.75:60:1200:300`` ..."""
    return check_ambient("pressure", parse_profile(text))


def parse_ambient_temperature(text: str) -> AnyProfile:
    """An ambient temperature profile [K] within :data:`AMBIENT_TEMPERATURE_RANGE_K`:
    ``268``, ``ramp:268:288:0:3600``, ``sine:293:303:600`` ..."""
    return check_ambient("temperature", parse_profile(text))


class Ambient(BaseModel):
    """The ambient the engine runs in: pressure [bar] and temperature [K] profiles.

    ``None`` is the engine's own constant (``EngineParameters.ambient_pressure_bar`` /
    ``ambient_temperature_k``): a run given no ambient is exactly the run it was before the
    ambient could change. Values are checked against :data:`AMBIENT_PRESSURE_RANGE_BAR` and
    :data:`AMBIENT_TEMPERATURE_RANGE_K`; a text or a number is read as a profile.
    """

    model_config = _FROZEN
    pressure: AmbientPressure = None
    temperature: AmbientTemperature = None

    def pressure_profile(self, params: EngineParameters) -> AnyProfile:
        """The pressure profile [bar]; the engine's constant when none is given."""
        return self.pressure or Constant(value=params.ambient_pressure_bar)

    def temperature_profile(self, params: EngineParameters) -> AnyProfile:
        """The temperature profile [K]; the engine's constant when none is given."""
        return self.temperature or Constant(value=params.ambient_temperature_k)

    @property
    def given(self) -> bool:
        """True when a profile replaces one of the engine's constants."""
        return self.pressure is not None or self.temperature is not None


class Scenario(BaseModel):
    """What a run does: operating mode, ambient, faults (``parse_any_fault`` texts: Table 1's
    and the untrained ones, by :func:`~simulator.faults.check_faults`' rules), noise, the
    engine.

    ``engine`` holds :class:`EngineParameters` fields that differ from the nominal engine;
    ``aged`` is the displacement increase of Sec. 6.3 as a fraction (``true`` = 0.01), applied
    on top of ``engine``. ``ambient_pressure`` [bar] and ``ambient_temperature`` [K] are
    profiles (objects, or texts as on the command line; see :class:`Ambient`), by default the
    engine's constants. JSON example::

        {"mode": {"speed_reference": {"kind": "sine", "low": 2.5, "high": 3.5,
                                      "period_s": 30}},
         "ambient_pressure": "roundtrip:1.013:0.75:60:1200:300",
         "ambient_temperature": {"kind": "ramp", "start": 288, "end": 276,
                                 "at_s": 60, "duration_s": 1200},
         "faults": ["leak:0.10@20s", "leak:0.20@60s/600s", "pressure-over-20@60"],
         "engine": {"displacement_l": 1.29, "egr_temperature_k": 515},
         "noise_fraction": 0.02, "aged": 0.02, "seed": 1}
    """

    model_config = _FROZEN
    mode: OperatingMode = OperatingMode(throttle=Constant(value=NOMINAL_THROTTLE_DEG))
    ambient_pressure: AmbientPressure = None
    ambient_temperature: AmbientTemperature = None
    faults: tuple[str, ...] = ()
    noise_fraction: float = Field(default=0.0, ge=0, le=0.5)
    engine: EngineParameters | None = None
    aged: bool | float = False
    seed: int | None = None

    def ambient(self) -> Ambient:
        """The scenario's :class:`Ambient` (the engine's constants where none is given)."""
        return Ambient(pressure=self.ambient_pressure, temperature=self.ambient_temperature)

    @field_validator("aged")
    @classmethod
    def _aged_fraction(cls, value: bool | float) -> bool | float:
        if not isinstance(value, bool) and not (math.isfinite(value) and 0.0 <= value <= 0.5):
            raise ValueError(f"aged {value!r}: a displacement increase in [0, 0.5], e.g. 0.03")
        return value

    @property
    def aged_fraction(self) -> float:
        """The displacement increase: 0.01 for ``true``, 0 for ``false``."""
        if isinstance(self.aged, bool):
            return AGED_DEFAULT if self.aged else 0.0
        return float(self.aged)

    def parameters(self) -> EngineParameters:
        """The engine of this scenario: ``engine`` (or the nominal one), aged by ``aged``."""
        base = self.engine or DEFAULT_PARAMETERS
        return base.aged(self.aged_fraction) if self.aged_fraction else base

    @field_validator("faults")
    @classmethod
    def _faults_parse(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        check_faults([parse_any_fault(text) for text in value])
        return value

    def fault_list(self) -> list[AnyFault]:
        return [parse_any_fault(text) for text in self.faults]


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
