"""Fixtures shared by the test folders, and the check that every test closes its virtual buses.

python-can's ``virtual`` interface keeps a channel while a bus object on it is open; a channel
still there after a test is a bus the code under test (or the test) never shut down, which on
a real interface is a leaked socket. The check fails that test by name.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import cantools
import pytest
from can.interfaces import virtual

from dbc import load_engine_database
from dbc.codec import FrameCodec
from service.classifier.model_io import default_model_path, load_model
from service.classifier.online import OnlineClassifier
from tests.support import ProcessGroup, process_group


@pytest.fixture(autouse=True)
def every_virtual_channel_closed() -> Iterator[None]:
    with virtual.channels_lock:
        before = set(virtual.channels)
    yield
    with virtual.channels_lock:
        left_open = sorted(map(str, set(virtual.channels) - before))
    assert not left_open, f"virtual CAN channels left open by this test: {left_open}"


@pytest.fixture(scope="module")
def database() -> cantools.database.can.Database:
    """dbc/engine.dbc, loaded strictly once."""
    return load_engine_database()


@pytest.fixture(scope="module")
def codec(database: cantools.database.can.Database) -> FrameCodec:
    return FrameCodec(database)


@pytest.fixture(scope="module")
def shipped() -> OnlineClassifier:
    """The shipped raw-input model (the paper's inputs), once per test module (tests that
    adapt it take a copy)."""
    return load_model(default_model_path("raw"))


@pytest.fixture(scope="module")
def shipped_residual() -> OnlineClassifier:
    """The shipped residual-input model (the service's default)."""
    return load_model(default_model_path("residual"))


@pytest.fixture
def processes(tmp_path: Path) -> Iterator[ProcessGroup]:
    """OS processes of one test: stopped, and their logs printed, at the end."""
    yield from process_group(tmp_path)


@pytest.fixture(scope="session")
def local_cluster() -> Iterator[object]:
    """A Dask ``LocalCluster`` of two single-threaded worker processes (the test extra
    installs Dask), shared by the tests that compare a sweep on it with the local run."""
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0"
    ) as cluster:
        yield cluster
