"""A reduced robustness grid through the service's pipeline (bench/robustness.py), asserting
the diagnosis issue's properties on a few cells: off the trained throttle angles, under PID
driving and on a production-batch engine never trained on. The full grid and its figures are
`python -m bench.robustness` (docs/robustness.md)."""

from __future__ import annotations

from dataclasses import replace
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


def test_ambient_cells_batch_path_equals_the_services_own_path() -> None:
    """Altitude and weather cells (bench/ambient_cells.py): the batch residuals with the
    pre-pass's ambient, through the service's recorder, give the same trace as the
    service's path alone (its own ambient monitor and front end on every sample), with and
    without a baro sensor, and the pre-pass's inputs held on every sample."""
    import numpy as np

    from bench import ambient_cells

    robustness.init_models(str(default_model_path("raw")), str(default_model_path("residual")))
    leak = next(c for c in robustness.fault_cases() if c.label == "leak-10")
    condition = robustness.Condition("PID sine 2.0-3.8 krpm", "pid", "pid:sine:2.0:3.8:30")
    runs, sensors = [], []
    for k, (case, _) in enumerate(ambient_cells.ambient_grid(quick=True)):
        run = robustness._run(condition, (leak.fault(robustness.ONSET_S),), 100 + k)
        runs.append(replace(run, ambient=case.ambient()))
        sensors.append(case.baro)
    assert set(sensors) == {"sensor", "learnt"}
    end_s = robustness.ONSET_S + robustness.FAULT_S
    for job in ambient_cells.ambient_jobs(runs, sensors, end_s):
        batch = ambient_cells.ambient_engine(job)
        reference = ambient_cells.service_path(job)
        assert not batch.rerun
        assert batch.trace.events == reference.events
        assert batch.trace.family == reference.family
        assert np.array_equal(batch.trace.state, reference.state)
        assert np.allclose(batch.trace.size, reference.size, rtol=1e-9, atol=1e-9)
        confirmed = [t for t, kind, code in batch.trace.events if kind == "confirmed"]
        assert confirmed and all(t > robustness.ONSET_S for t in confirmed)


def test_key_on_phase_is_an_engine_off_reading_of_the_ambient() -> None:
    """The key-on frames: engine stopped, MAP and the Ambient frame at the run's ambient."""
    import numpy as np

    from bench import ambient_cells
    from simulator.frame_traces import simulate_frames

    (case, _), *_ = ambient_cells.ambient_grid(quick=True)
    run = replace(
        robustness._run(robustness.Condition("24", "throttle", "24"), (), 5),
        ambient=case.ambient(),
    )
    traces = ambient_cells.with_key_on(simulate_frames([run], 2.0))
    times = traces.times_s["engine_speed_krpm"]
    off = times < ambient_cells.KEY_ON_S
    assert np.all(traces.values["engine_speed_krpm"][0][off] == 0.0)
    assert np.all(traces.values["engine_speed_krpm"][0][~off] > 1.0)
    p = traces.values["manifold_pressure_bar"][0][
        traces.times_s["manifold_pressure_bar"] < ambient_cells.KEY_ON_S
    ]
    assert abs(float(np.mean(p)) - ambient_cells.standard_pressure_bar(2000.0)) < 0.005
    # the Ambient frame in the key-on phase carries the ambient sensors' own noise (0.05 kPa
    # per frame), not the air-path sensors' 2 %
    baro = traces.values["barometric_pressure_bar"][0][
        traces.times_s["barometric_pressure_bar"] < ambient_cells.KEY_ON_S
    ]
    assert 0.0 < float(np.std(baro)) < 0.002
    assert abs(float(np.mean(baro)) - ambient_cells.standard_pressure_bar(2000.0)) < 0.001
