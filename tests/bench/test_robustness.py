"""A reduced robustness grid through the service's pipeline (bench/robustness.py), asserting
the diagnosis issue's properties on a few cells: off the trained throttle angles, under PID
driving and on a production-batch engine never trained on. The full grid and its figures are
`python -m bench.robustness` (docs/robustness.md)."""

from __future__ import annotations

from functools import partial

import pytest

from bench import robustness
from dbc.states import FaultFamily
from service.classifier.model_io import default_model_path
from simulator.sweep import open_sweep

CASES = ("none", "leak-10", "egr-60-closed", "pressure-under-15", "temp-over-20")
CONDITIONS = (
    robustness.Condition("throttle 24 deg", "throttle", "24"),
    robustness.Condition("PID sine 2.0-3.8 krpm", "pid", "pid:sine:2.0:3.8:30"),
)


@pytest.fixture(scope="module")
def cells() -> list[robustness.Cell]:
    robustness.init_models(str(default_model_path("raw")), str(default_model_path("residual")))
    cases = [c for c in robustness.fault_cases() if c.label in CASES]
    batch = robustness.conditions(quick=True)[-1]
    configs = ("residual-fixed", "residual-adaptive")
    return robustness.grid_cells((*CONDITIONS, batch), cases, configs)


def test_every_fault_is_confirmed_right_within_10_s(cells: list[robustness.Cell]) -> None:
    faulty = [c for c in cells if c.config == "residual-adaptive" and c.family != "none"]
    assert len(faulty) == 3 * (len(CASES) - 1)
    for cell in faulty:
        assert cell.confirmed_after_s is not None and cell.confirmed_after_s <= 10.0, cell
        assert not cell.wrong_dtcs, cell
        assert cell.right_family is not None and cell.right_family >= 0.98, cell
        assert max(cell.size_errors) <= 5.0, cell


def test_no_dtc_on_a_healthy_engine(cells: list[robustness.Cell]) -> None:
    for cell in cells:
        if cell.config == "residual-adaptive" and cell.family == FaultFamily.NONE.value:
            assert cell.pending == cell.confirmed == 0, cell


def test_adaptive_is_never_worse_than_fixed(cells: list[robustness.Cell]) -> None:
    """Adaptive is never worse than fixed on these cells."""
    by = {(c.condition, c.case, c.config): c for c in cells}
    for (condition, case, config), cell in by.items():
        if config != "residual-fixed" or case == "none":
            continue
        adaptive = by[(condition, case, "residual-adaptive")]
        if cell.confirmed_after_s is not None:
            assert adaptive.confirmed_after_s is not None


def test_a_sweep_on_a_dask_cluster_equals_the_local_run(local_cluster) -> None:
    """The same cells, byte for byte, from a LocalCluster of two worker processes as from
    the engines run here one after the other."""
    import json
    from dataclasses import asdict

    cases = [c for c in robustness.fault_cases() if c.label in ("none", "leak-10", "egr-60-closed")]
    grid = (robustness.Condition("PID sine 2.0-3.8 krpm", "pid", "pid:sine:2.0:3.8:30"),)
    raw, residual = default_model_path("raw"), default_model_path("residual")
    robustness.init_models(str(raw), str(residual))
    local = robustness.grid_cells(grid, cases)
    setup = partial(robustness.init_models_from_bytes, raw.read_bytes(), residual.read_bytes())
    with open_sweep(scheduler=local_cluster, setup=setup) as sweep:
        assert sweep.workers == 2
        remote = robustness.grid_cells(grid, cases, sweep=sweep)
    as_json = [json.dumps([asdict(c) for c in cells], sort_keys=True) for cells in (local, remote)]
    assert as_json[0] == as_json[1]
    assert len(local) == len(cases) * len(robustness.CONFIGS)
