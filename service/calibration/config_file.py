"""The settings file a calibration writes: the user's settings with the fitted nominal engine
(a TOML text that ``fdi-service run --config`` and ``replay --config`` read; pure)."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any

from service.features.nominal_engine import CALIBRATION_FIELDS, NominalEngine

__all__ = ["fitted_nominal_engine", "settings_toml"]

_FITTED = ("ambient_pressure_bar", "ambient_temperature_k", *CALIBRATION_FIELDS)


def fitted_nominal_engine(given: Mapping[str, Any], engine: NominalEngine) -> dict[str, Any]:
    """The ``nominal_engine`` table: what the user gave, and the fitted fields."""
    table = dict(given)
    dumped = engine.model_dump()
    for name in _FITTED:
        value = dumped[name]
        table[name] = _plain(value)
    return table


def _plain(value: Any) -> Any:
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    return value


def _value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"{value!r} has no TOML form here")
        return repr(value)
    if isinstance(value, (int, str)):
        return json.dumps(value)  # a TOML basic string is a JSON string
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{ " + ", ".join(f"{_key(k)} = {_value(v)}" for k, v in value.items()) + " }"
    raise ValueError(f"{value!r} has no TOML form here")


def _key(key: str) -> str:
    bare = key.replace("_", "").replace("-", "").isalnum()
    return key if bare else json.dumps(key)


def settings_toml(settings: Mapping[str, Any], header: str) -> str:
    """``settings`` as an ``[fdi-service]`` table and its sub-tables, ``header`` as comments."""
    lines = [f"# {line}" if line else "#" for line in header.splitlines()]
    _table(lines, "fdi-service", settings)
    return "\n".join(lines) + "\n"


def _table(lines: list[str], name: str, table: Mapping[str, Any]) -> None:
    lines.append(f"\n[{name}]")
    nested = {k: v for k, v in table.items() if isinstance(v, Mapping) and _deep(v)}
    for key, value in table.items():
        if key not in nested and value is not None:
            lines.append(f"{_key(key)} = {_value(value)}")
    for key, value in nested.items():
        _table(lines, f"{name}.{_key(key)}", value)


def _deep(table: Mapping[str, Any]) -> bool:
    """A table written as its own section: one holding tables or lists of lists."""
    return (
        any(
            isinstance(v, Mapping) or (isinstance(v, list) and v and isinstance(v[0], list))
            for v in table.values()
        )
        or len(table) > 4
    )
