"""bench.model_quality's scenario runs as tasks (simulator.sweep): the same scores on a Dask
LocalCluster as in this process. The full benchmark is `python -m bench.model_quality`
(docs/model-quality.md)."""

from __future__ import annotations

from dataclasses import asdict
from functools import partial

from bench import model_quality
from service.classifier.model_io import default_model_path, load_model
from simulator.sweep import open_sweep

SCENARIOS = ("30", "pid:3.0")
STATES = (0, 1, 8)  # no fault, leak 5 %, a sensor fault


def test_a_scenario_sweep_on_a_dask_cluster_equals_the_local_run(local_cluster) -> None:
    models = {kind: load_model(default_model_path(kind)) for kind in ("residual", "raw")}
    setup = partial(model_quality.use_models, models)
    runs = []
    for where in (None, local_cluster):
        with open_sweep(1, where, setup) as sweep:
            runs.append(model_quality.scenario_scores(SCENARIOS, sweep, STATES))
    local, remote = runs
    assert list(local) == list(remote)
    assert len(local) == len(models) * len(SCENARIOS) * len(STATES)
    assert {k: asdict(v) for k, v in local.items()} == {k: asdict(v) for k, v in remote.items()}
    # the shipped residual model confirms the leak at 30 deg and raises no false DTC there
    assert local[("residual", "30", 1)].confirmed
    assert not local[("residual", "30", 0)].false_dtc
