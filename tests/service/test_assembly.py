"""The assembly of the service's parts (service/assembly.py): the settings' plain values
become the domain objects, whose own defaults and checks they agree with."""

from __future__ import annotations

from pathlib import Path

import pytest

from service.assembly import configure, offline_recorder
from service.classifier.model_io import default_model_path, load_model
from service.diagnostics.memory import DebounceConfig
from service.features.baseline import BaselineConfig
from service.features.nominal_engine import NominalEngine
from service.obd.ecu_view import EcuIdentity
from service.settings import SettingsError, load_settings


def test_the_default_settings_are_the_domain_objects_defaults(tmp_path: Path) -> None:
    config = configure(load_settings(state_dir=tmp_path))
    assert config.debounce == DebounceConfig()
    assert config.baseline == BaselineConfig()
    assert config.identity == EcuIdentity()
    assert config.nominal_engine == NominalEngine()
    assert (config.request_id, config.response_id) == (0x7E0, 0x7E8)


def test_a_nominal_engine_table_is_checked_by_the_nominal_engine(tmp_path: Path) -> None:
    table = {"displacement_l": 1.4}
    config = configure(load_settings(state_dir=tmp_path, nominal_engine=table))
    assert config.nominal_engine == NominalEngine(displacement_l=1.4)
    with pytest.raises(SettingsError, match="nominal_engine: displacement_l"):
        configure(load_settings(state_dir=tmp_path, nominal_engine={"displacement_l": -1.0}))
    with pytest.raises(SettingsError, match="nominal_engine: cylinders"):
        configure(load_settings(state_dir=tmp_path, nominal_engine={"cylinders": 4}))


def test_debouncing_pairs_are_checked_by_the_dtc_memory(tmp_path: Path) -> None:
    settings = load_settings(state_dir=tmp_path, pending_after_samples=5, confirmed_after_samples=4)
    with pytest.raises(SettingsError, match=r"confirmed_after_samples \(4\) must be >="):
        configure(settings)


@pytest.mark.parametrize(
    ("features", "trims"), [("raw", True), ("residual", False), ("residual", True)]
)
def test_the_offline_recorder_runs_the_services_diagnosis(features: str, trims: bool) -> None:
    recorder = offline_recorder(load_model(default_model_path(features)), trims=trims)
    diagnosis = recorder.diagnosis
    assert diagnosis.features == features
    assert (diagnosis.trims is not None) == (features == "residual" and trims)
    if diagnosis.trims is not None:
        assert diagnosis.trims.config == BaselineConfig()
    assert recorder.memory.config == DebounceConfig()
