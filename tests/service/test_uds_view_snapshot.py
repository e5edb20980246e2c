"""The service's UDS view: the DTC memory a reader gets is the snapshot taken with the view
(what a concurrent sample records afterwards is not in it), built only when a handler reads
it, and the same content as a copy of the memory."""

from __future__ import annotations

import tempfile
from pathlib import Path

from bench.answer_path import _service
from dbc.states import FaultFamily
from service.diagnostics.memory import SampleVerdict
from service.uds import UdsView


def test_the_view_memory_is_the_snapshot_of_its_request_built_when_read() -> None:
    with tempfile.TemporaryDirectory() as scratch:
        service, close = _service(Path(scratch))
        try:
            before = service.memory.to_dict()
            view = service._uds_view()
            assert "memory" not in view.__dict__  # not built yet
            verdict = SampleVerdict.fault(FaultFamily.LEAK, 20.0)
            with service._lock:
                service.memory.record(verdict, service.live_values())
            assert service.memory.to_dict() != before
            assert view.memory.to_dict() == before
            assert view.memory is view.memory  # built once
            assert service._uds_view().memory.to_dict() == service.memory.copy().to_dict()
        finally:
            close()


def test_a_read_data_request_does_not_build_the_memory() -> None:
    with tempfile.TemporaryDirectory() as scratch:
        service, close = _service(Path(scratch))
        try:
            views: list[UdsView] = []
            server_view = service.uds.view

            def recording_view() -> UdsView:
                views.append(server_view())
                return views[-1]

            service.uds.view = recording_view  # type: ignore[method-assign]
            answer = service._answer_obd(bytes.fromhex("22f190"), False)
            assert isinstance(answer, bytes) and answer[:3] == b"\x62\xf1\x90"
            assert views and all("memory" not in v.__dict__ for v in views)
            answer = service._answer_obd(bytes.fromhex("190a"), False)
            assert isinstance(answer, bytes) and answer[:2] == b"\x59\x0a"
            assert "memory" in views[-1].__dict__
        finally:
            close()
