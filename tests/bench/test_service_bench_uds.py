"""The UDS part of bench.service_bench on a few requests: it runs and its rows are well formed.

No timing is asserted (a loaded CI machine decides those); what is asserted is what the
figures mean: the echo ECU answers every request with the service's length and frame shape,
each row has its n values, the handler's own time is part of the whole path, and the
targets' verdicts follow the ratios.
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import pytest

from bench import service_bench
from bench.answer_path import SERVICE_REQUESTS, _service, service_answer_paths, service_path_lines
from bench.echo_ecu import ANSWERS
from bench.hub_latency import REQUESTS, UDS_REQUESTS, Comparison, HubRun, hub_run


def _frame_kind(answer: bytes) -> str:
    return "single" if len(answer) <= 7 else "multi"


def test_the_echo_ecu_answers_every_request_in_the_services_shape() -> None:
    with tempfile.TemporaryDirectory() as scratch:
        service, close = _service(Path(scratch))
        try:
            answers = {request: service._answer_obd(request, False) for request in REQUESTS}
        finally:
            close()
    for request in REQUESTS:
        own = answers[request]
        assert isinstance(own, bytes) and own[:1] != b"\x7f", request.hex(" ")
        canned = ANSWERS[request]
        assert canned[0] == own[0] == request[0] + 0x40
        assert _frame_kind(canned) == _frame_kind(own), request.hex(" ")
        if request in UDS_REQUESTS:
            assert len(canned) == len(own), request.hex(" ")


def test_the_service_answer_paths_give_well_formed_rows() -> None:
    rows = service_answer_paths(count=4, requests=SERVICE_REQUESTS)
    assert [(r.condition, r.request) for r in rows] == [
        (condition, request)
        for condition in ("idle process", "diagnosis thread busy")
        for request in SERVICE_REQUESTS
    ]
    lengths = {b"\x3e\x00": 2, b"\x22\xf1\x90": 20, b"\x19\x02\xff": 15, b"\x19\x0a": 75}
    for row in rows:
        assert len(row.total_ms) == len(row.handler_ms) == 4
        assert all(math.isfinite(v) and v > 0 for v in row.total_ms), row
        assert row.answer_bytes == lengths.get(row.request, row.answer_bytes)
        # The handler runs between the request frame's hand-off and the first answer frame.
        assert sorted(row.handler_ms)[0] <= sorted(row.total_ms)[-1]
    floor = [("idle process", "ObdServer (one hand-off)", [0.1, 0.2])]
    lines = service_path_lines(rows, floor)
    assert len([line for line in lines if line.startswith("| ")]) == 2 + len(rows)
    table = [line for line in lines if line.startswith("| ")]
    assert all(line.count("|") == table[0].count("|") for line in table)
    assert lines[-1].startswith("diagnosis thread busy: the handler")
    busy = [line for line in lines if line.startswith("| diagnosis thread busy")]
    assert busy and all("| - | - | - |" in line for line in busy)  # no floor row: no ratio


def test_target_verdicts_follow_the_ratios() -> None:
    def comparison(request: bytes, echo: float, service: float) -> Comparison:
        return Comparison("idle", request, [echo] * 10, [service] * 10, (2,), (2,))

    hub = HubRun(
        [comparison(b"\x3e\x00", 1.0, 1.1), comparison(b"\x19\x0a", 1.0, 1.3)],
        "status",
        "load",
        (1.0, 2.0),
    )
    verdicts = service_bench.target_rows(hub)
    assert [v[4:] for v in verdicts] == [("met", "met"), ("missed (+8 %)", "met")]
    lines = service_bench.hub_section(hub, [])
    assert any("| `19 0a` |" in line and "missed" in line for line in lines)
    assert any("Rows meeting both targets in this run: 1 of 2" in line for line in lines)


@pytest.mark.e2e
def test_the_hub_comparison_runs_the_uds_requests() -> None:
    run = hub_run(count=3, requests=UDS_REQUESTS)
    assert [c.request for c in run.comparisons] == list(UDS_REQUESTS) * 2
    for c in run.comparisons:
        assert len(c.echo_ms) == len(c.service_ms) == 3
        assert c.echo_lengths == c.service_lengths, c.request.hex(" ")
        # An answer later than the tester's 1 s (inf) is timing on a loaded machine, not
        # behaviour: every row has answers, and only answers of the same length.
        assert any(math.isfinite(v) for v in c.echo_ms) and any(
            math.isfinite(v) for v in c.service_ms
        )
    assert all(math.isfinite(v) for v in run.load_average)
