"""Which DBC signal feeds which classifier input, and how its unit converts (pure).

The classifier takes ``x_raw = [throttle_deg, manifold_pressure_bar, manifold_temperature_k,
engine_speed_krpm]`` (Fig. 3 of the paper, Sec. 5.1). By default these come from the two
sensor frames of ``dbc/engine.dbc``, which carry this project's CRC-8 and alive counter. A
real engine ECU broadcasts them in its own frames, described by the user's DBC, in its own
units and usually without that protection: :class:`SignalMap` names, for each input, the
``MESSAGE.SIGNAL`` of the database, a linear conversion ``input = scale * value + offset``
(given as a named unit or as scale/offset), and whether the message is protected.
:func:`build_signal_map` checks all of it against the database once, at start, and raises
:class:`SignalMapError` naming the input, message, signal or unit that is wrong.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import cantools

__all__ = [
    "CLASSIFIER_INPUTS",
    "DEFAULT_SIGNALS",
    "UNITS",
    "Conversion",
    "InputSource",
    "SignalMap",
    "SignalMapError",
    "build_signal_map",
    "conversion_of",
    "unit_conversion",
]

CLASSIFIER_INPUTS = (
    "throttle_deg",
    "manifold_pressure_bar",
    "manifold_temperature_k",
    "engine_speed_krpm",
)
"""The classifier's inputs, in the order of ``x_raw``."""

DEFAULT_SIGNALS: Mapping[str, tuple[str, str]] = {
    "throttle_deg": ("EngineSpeedThrottle.ThrottleAngle", "deg"),
    "manifold_pressure_bar": ("IntakeManifold.ManifoldPressure", "bar"),
    "manifold_temperature_k": ("IntakeManifold.ManifoldTemperature", "K"),
    "engine_speed_krpm": ("EngineSpeedThrottle.EngineSpeed", "rpm"),
}
"""The mapping onto ``dbc/engine.dbc`` (the simulator's frames, CRC-8 and counter checked)."""

# (scale, offset) from each named unit to the input's unit. Throttle percent is the one unit
# that needs a property of the engine (the throttle's full travel), so it is handled apart.
UNITS: Mapping[str, Mapping[str, tuple[float, float]]] = {
    "throttle_deg": {"deg": (1.0, 0.0), "rad": (180.0 / math.pi, 0.0)},
    "manifold_pressure_bar": {
        "bar": (1.0, 0.0),
        "mbar": (1e-3, 0.0),
        "hPa": (1e-3, 0.0),
        "kPa": (1e-2, 0.0),
        "Pa": (1e-5, 0.0),
        "psi": (0.0689475729, 0.0),
    },
    "manifold_temperature_k": {"K": (1.0, 0.0), "degC": (1.0, 273.15)},
    "engine_speed_krpm": {"rpm": (1e-3, 0.0), "krpm": (1.0, 0.0)},
}
PERCENT = "percent"


class SignalMapError(ValueError):
    """A mapping that cannot be used; the message names the input and what is wrong."""


@dataclass(frozen=True)
class Conversion:
    """``input = scale * value + offset`` (a mean converts like its values: linear)."""

    scale: float = 1.0
    offset: float = 0.0

    def __call__(self, value: float) -> float:
        return self.scale * value + self.offset


def unit_conversion(
    input_name: str, unit: str, throttle_full_travel_deg: float | None = None
) -> Conversion:
    """The conversion of a named ``unit`` to ``input_name``'s unit; SignalMapError if unknown."""
    if input_name == "throttle_deg" and unit == PERCENT:
        travel = throttle_full_travel_deg
        if travel is None or not (math.isfinite(travel) and 0 < travel <= 180):
            raise SignalMapError(
                f"{input_name}: unit 'percent' needs throttle_full_travel_deg "
                f"(the throttle's full travel in degrees, 0-180), got {travel!r}"
            )
        return Conversion(travel / 100.0, 0.0)
    known = UNITS[input_name]
    if unit not in known:
        names = [*known, PERCENT] if input_name == "throttle_deg" else list(known)
        raise SignalMapError(
            f"{input_name}: unknown unit {unit!r} (known: {', '.join(names)}; "
            "or give scale and offset)"
        )
    return Conversion(*known[unit])


def conversion_of(
    input_name: str, entry: Mapping[str, Any], throttle_full_travel_deg: float | None = None
) -> Conversion:
    """The conversion an entry gives (a named ``unit``, or ``scale`` and ``offset``) to
    ``input_name``'s unit; SignalMapError naming what is wrong."""
    unit, scale, offset = entry.get("unit"), entry.get("scale"), entry.get("offset")
    if unit is not None and (scale is not None or offset is not None):
        raise SignalMapError(f"{input_name}: give either unit or scale/offset, not both")
    if unit is not None:
        return unit_conversion(input_name, str(unit), throttle_full_travel_deg)
    conversion = Conversion(
        1.0 if scale is None else float(scale), 0.0 if offset is None else float(offset)
    )
    if not (math.isfinite(conversion.scale) and conversion.scale != 0):
        raise SignalMapError(f"{input_name}: scale {scale!r} must be finite and not 0")
    if not math.isfinite(conversion.offset):
        raise SignalMapError(f"{input_name}: offset {offset!r} must be finite")
    return conversion


@dataclass(frozen=True)
class InputSource:
    """Where one classifier input comes from."""

    input_name: str
    message: str
    signal: str
    frame_id: int
    conversion: Conversion
    protected: bool


@dataclass(frozen=True)
class SignalMap:
    """The four inputs' sources in one database (build it with :func:`build_signal_map`)."""

    database: cantools.database.can.Database
    sources: tuple[InputSource, ...]

    @property
    def frame_ids(self) -> tuple[int, ...]:
        """The frames to listen to (hardware filters follow these)."""
        return tuple(sorted({s.frame_id for s in self.sources}))

    @property
    def protected_ids(self) -> frozenset[int]:
        """Frames that carry this project's CRC-8 and alive counter."""
        return frozenset(s.frame_id for s in self.sources if s.protected)

    def inputs(self, frame_id: int, decoded: Mapping[str, float]) -> dict[str, float]:
        """The classifier inputs (their units) that one decoded frame carries."""
        return {
            s.input_name: s.conversion(float(decoded[s.signal]))
            for s in self.sources
            if s.frame_id == frame_id and s.signal in decoded
        }

    def expected_frames(self, input_name: str, period_s: float) -> float | None:
        """How many frames of the input's message a period holds at the DBC's cycle time
        (``GenMsgCycleTime``); None when the DBC gives no cycle."""
        for s in self.sources:
            if s.input_name == input_name:
                cycle_ms = self.database.get_message_by_frame_id(s.frame_id).cycle_time
                return None if not cycle_ms else period_s * 1000.0 / cycle_ms
        return None

    def describe(self) -> str:
        return ", ".join(
            f"{s.input_name}={s.message}.{s.signal} (0x{s.frame_id:03X}, x{s.conversion.scale:g}"
            f"{s.conversion.offset:+g}, {'CRC-8/counter' if s.protected else 'length/decode only'})"
            for s in self.sources
        )


def _source(
    database: cantools.database.can.Database,
    input_name: str,
    entry: Mapping[str, Any],
    throttle_full_travel_deg: float | None,
) -> InputSource:
    reference = entry.get("signal")
    if not isinstance(reference, str) or reference.count(".") != 1:
        raise SignalMapError(f"{input_name}: signal must be 'MESSAGE.SIGNAL', got {reference!r}")
    message_name, signal_name = reference.split(".")
    try:
        message = database.get_message_by_name(message_name)
    except KeyError:
        raise SignalMapError(
            f"{input_name}: no message {message_name!r} in the sensor DBC "
            f"(it has: {', '.join(m.name for m in database.messages)})"
        ) from None
    names = [s.name for s in message.signals]
    if signal_name not in names:
        raise SignalMapError(
            f"{input_name}: message {message_name} has no signal {signal_name!r} "
            f"(it has: {', '.join(names)})"
        )
    if message.is_extended_frame:
        raise SignalMapError(f"{input_name}: {message_name} has a 29-bit ID; only 11-bit IDs")
    conversion = conversion_of(input_name, entry, throttle_full_travel_deg)
    protected = bool(entry.get("protected", False))
    if protected:
        suffixes = {"_Checksum", "_AliveCounter"}
        found = {suffix for suffix in suffixes for name in names if name.endswith(suffix)}
        if found != suffixes:
            raise SignalMapError(
                f"{input_name}: {message_name} marked protected but has no *_Checksum and "
                "*_AliveCounter signals (this project's CRC-8 layout, docs/dbc.md)"
            )
    return InputSource(
        input_name, message_name, signal_name, message.frame_id, conversion, protected
    )


def build_signal_map(
    database: cantools.database.can.Database,
    signals: Mapping[str, Mapping[str, Any]] | None = None,
    *,
    throttle_full_travel_deg: float | None = None,
) -> SignalMap:
    """Check ``signals`` (input name -> ``{signal, unit | scale/offset, protected}``).

    None maps :data:`DEFAULT_SIGNALS` onto ``database`` (``dbc/engine.dbc``), all protected.
    Every one of the four inputs must be mapped; two inputs on one message must agree on
    whether it is protected.
    """
    if signals is None:
        signals = {
            name: {"signal": ref, "unit": unit, "protected": True}
            for name, (ref, unit) in DEFAULT_SIGNALS.items()
        }
    unknown = sorted(set(signals) - set(CLASSIFIER_INPUTS))
    if unknown:
        raise SignalMapError(
            f"unknown classifier input(s) {', '.join(unknown)} "
            f"(the inputs are: {', '.join(CLASSIFIER_INPUTS)})"
        )
    missing = [name for name in CLASSIFIER_INPUTS if name not in signals]
    if missing:
        raise SignalMapError(f"classifier input(s) not mapped: {', '.join(missing)}")
    sources = tuple(
        _source(database, name, signals[name], throttle_full_travel_deg)
        for name in CLASSIFIER_INPUTS
    )
    by_frame: dict[int, set[bool]] = {}
    for source in sources:
        by_frame.setdefault(source.frame_id, set()).add(source.protected)
    for source in sources:
        if len(by_frame[source.frame_id]) > 1:
            raise SignalMapError(
                f"{source.input_name}: inputs on {source.message} disagree on 'protected'"
            )
    return SignalMap(database, sources)
