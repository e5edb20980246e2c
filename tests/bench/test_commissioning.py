"""A commissioned engine finds a fault present at first start (issue 20): the engine of
``bench.commissioning`` (1.6 L, throttle flow +20 %, volumetric efficiency -8 %, EGR 12 %)
commissioned from its 10-minute healthy logs by ``fdi-service calibrate``'s library function
(a small training set), then a 6 % leak and EGR 60 % closed each present from t = 0 through
bench.robustness's cells with the written config. The issue's third case, a pressure sensor
x 0.88 from t = 0, is not here: on this engine with this small training set it sets P2279
(the leak's DTC) and no P0106 (measured; docs/commissioning-bench.md has the full grid), the
leak / MAP-low ambiguity of issue 20 item 3."""

from __future__ import annotations

from pathlib import Path

import pytest

from bench.commissioning import ENGINE, log_drive
from bench.robustness import Condition, FaultCase, grid_cells, init_models
from dbc.states import FaultFamily
from service.classifier.model_io import default_model_path
from service.commands.calibrate import commission
from service.settings import load_settings

pytestmark = pytest.mark.timeout(1200)  # a 10-minute log, a calibration and a training set

FROM_START = [
    FaultCase("leak-6", FaultFamily.LEAK, 0.06, (1, 2)),
    FaultCase("egr-60-closed", FaultFamily.EGR, 0.60, (6, 7)),
]


@pytest.fixture(scope="module")
def commissioned(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    folder = tmp_path_factory.mktemp("commissioning")
    logs = log_drive(ENGINE, folder)
    done = commission(logs, load_settings(None, state_dir=folder), folder / "out", plot=False,
                      training_sets=10)  # fmt: skip
    assert done.model_file is not None
    return done.settings_file, done.model_file


def test_a_fault_present_at_first_start_gets_its_own_dtc(commissioned, tmp_path):
    config, model = commissioned
    settings = load_settings(config, state_dir=tmp_path)
    assert settings.trim_start == "commissioned"
    init_models(str(default_model_path("raw")), str(model))
    condition = Condition("throttle 26 deg", "throttle", "26", params=ENGINE)
    cells = grid_cells([condition], FROM_START, ("residual-adaptive",), settings=settings,
                       onset_s=0.0)  # fmt: skip
    for cell, case in zip(cells, FROM_START, strict=True):
        assert cell.confirmed_after_s is not None, (case.label, cell)
        assert not cell.wrong_dtcs, (case.label, cell)  # no other DTC pending or confirmed
