"""Every test in this folder is marked ``e2e`` (OS processes on one bus; minutes, not seconds),
so that ``pytest -m "not e2e"`` runs the fast suite."""

from __future__ import annotations

from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    # A conftest's collection hook sees the items of the whole session: mark only this folder's.
    for item in items:
        if HERE in item.path.resolve().parents:
            item.add_marker(pytest.mark.e2e)
