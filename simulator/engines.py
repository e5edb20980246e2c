"""Engines that differ from the nominal one: parameter files and production batches.

- :func:`load_engine_file` reads an engine as a JSON or TOML table of
  :class:`~simulator.params.EngineParameters` fields; fields left out keep their nominal
  values. A bad file, an unknown field or a bad value is a ``ValueError`` naming the file and
  the field.
- :func:`production_batch` draws engines within the production tolerances of
  :data:`TOLERANCES` (docs/engine-model.md), uniformly and independently per field, seeded:
  engine k of a seed is the same engine whatever the batch size.
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from infra.atomic_file import write_text_atomically
from simulator.params import DEFAULT_PARAMETERS, EngineParameters

__all__ = [
    "Tolerance",
    "TOLERANCES",
    "engine_from_mapping",
    "load_engine_file",
    "write_engine_file",
    "production_batch",
    "deviations",
]


@dataclass(frozen=True)
class Tolerance:
    """A field's production spread: +-``amount`` (a fraction when ``relative``, else in the
    field's unit) around the nominal value."""

    amount: float
    relative: bool = True

    def draw(self, nominal: float, unit_draw: float) -> float:
        """The value for a uniform draw in [-1, 1]."""
        if self.relative:
            return nominal * (1.0 + self.amount * unit_draw)
        return nominal + self.amount * unit_draw


TOLERANCES: dict[str, Tolerance] = {
    "throttle_flow_coefficient": Tolerance(0.03),
    "port_flow_slope": Tolerance(0.03),
    "egr_temperature_k": Tolerance(20.0, relative=False),
    "displacement_l": Tolerance(0.01),
    "inertia_kg_m2": Tolerance(0.05),
}
"""Production tolerances: throttle flow coefficient and volumetric efficiency (the port-flow
slope s_i) +-3 %, EGR gas temperature +-20 K, displacement +-1 %, inertia +-5 %."""


def _describe_errors(exc: ValidationError) -> str:
    parts = []
    for error in exc.errors():
        where = ".".join(str(p) for p in error["loc"]) or "(the table)"
        parts.append(f"field {where}: {error['msg']}")
    return "; ".join(parts)


def engine_from_mapping(
    fields: dict[str, Any], base: EngineParameters = DEFAULT_PARAMETERS
) -> EngineParameters:
    """``base`` with ``fields`` replaced; ValueError names each bad field."""
    try:
        return EngineParameters.model_validate({**base.model_dump(), **fields})
    except ValidationError as exc:
        raise ValueError(_describe_errors(exc)) from None


def load_engine_file(path: str | Path) -> EngineParameters:
    """An engine from a JSON (``.json``) or TOML (any other name) table of fields."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise ValueError(f"cannot read engine file {p}: {exc.strerror or exc}") from None
    try:
        if p.suffix.lower() == ".json":
            fields = json.loads(raw.decode("utf-8"))
        else:
            fields = tomllib.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ValueError(f"bad engine file {p}: {exc}") from None
    if not isinstance(fields, dict):
        raise ValueError(f"bad engine file {p}: expected a table of EngineParameters fields")
    try:
        return engine_from_mapping(fields)
    except ValueError as exc:
        raise ValueError(f"bad engine file {p}: {exc}") from None


def write_engine_file(params: EngineParameters, path: str | Path) -> None:
    """Every field of ``params`` as JSON (its tables only where it has them), atomically."""
    write_text_atomically(path, json.dumps(params.model_dump(exclude_none=True), indent=2) + "\n")


def production_batch(
    count: int, seed: int = 0, nominal: EngineParameters = DEFAULT_PARAMETERS
) -> list[EngineParameters]:
    """``count`` engines drawn within :data:`TOLERANCES` around ``nominal``.

    Each field is uniform within its tolerance; engine k uses the generator seeded by
    ``(seed, k)``, so the first engines of a larger batch are those of a smaller one.
    """
    if count < 0:
        raise ValueError(f"engine count {count!r} must be >= 0")
    engines = []
    for k in range(count):
        draws = np.random.default_rng([seed, k]).uniform(-1.0, 1.0, len(TOLERANCES))
        fields = {
            name: tolerance.draw(getattr(nominal, name), float(u))
            for (name, tolerance), u in zip(TOLERANCES.items(), draws, strict=True)
        }
        engines.append(nominal.model_copy(update=fields))
    return engines


def deviations(
    params: EngineParameters, nominal: EngineParameters = DEFAULT_PARAMETERS
) -> dict[str, float]:
    """The fields of ``params`` that differ from ``nominal``, as relative deviations."""
    out = {}
    for name, value in params:
        reference = getattr(nominal, name)
        if value != reference:
            out[name] = (value - reference) / reference if reference else float("inf")
    return out
