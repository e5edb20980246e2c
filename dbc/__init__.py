"""The project's CAN databases, shipped as package data, and their frame codec."""

from __future__ import annotations

import functools
from importlib import resources
from pathlib import Path

import cantools

__all__ = ["ENGINE_DBC", "engine_dbc_path", "load_engine_database"]

ENGINE_DBC = "engine.dbc"


def engine_dbc_path() -> Path:
    """Path of the installed ``engine.dbc`` (works from a wheel, not only a checkout)."""
    return Path(str(resources.files(__name__).joinpath(ENGINE_DBC)))


@functools.cache
def load_engine_database() -> cantools.database.can.Database:
    """Load ``engine.dbc`` once, strictly (overlapping signals are an error)."""
    db = cantools.database.load_file(str(engine_dbc_path()), strict=True)
    assert isinstance(db, cantools.database.can.Database)
    return db
