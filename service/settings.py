"""The service's settings: one validated pydantic-settings model from file, environment and CLI.

Precedence, highest first: command-line options, environment variables ``FDI_<NAME>``
(``FDI_STATE_DIR``, ``FDI_SAMPLE_PERIOD_S``, ...), the settings file (``--config FILE``,
TOML or JSON, keys as the field names), then the defaults below. The CAN bus itself is not
here: it is configured the python-can way (``--interface``/``--channel``/``--bitrate``,
``CAN_INTERFACE``/``CAN_CHANNEL``/``CAN_BITRATE``, python-can config files).
"""

from __future__ import annotations

import contextvars
import json
import os
import tomllib
from pathlib import Path
from typing import Any

from pydantic import Field, ValidationError, field_validator, model_validator
from pydantic_settings import (
    BaseSettings,
    PydanticBaseSettingsSource,
    SettingsConfigDict,
)

from service.dtc_memory import DebounceConfig
from service.obd.ecu_view import DEFAULT_ECU_NAME, DEFAULT_VIN, EcuIdentity
from service.sampling import SampleMode

__all__ = ["ServiceSettings", "SettingsError", "default_state_dir", "load_settings", "ENV_PREFIX"]

ENV_PREFIX = "FDI_"

_DEBOUNCE = DebounceConfig()

_config_file: contextvars.ContextVar[Path | None] = contextvars.ContextVar(
    "fdi_config_file", default=None
)


class SettingsError(ValueError):
    """Settings that cannot be used; the message names the setting or the file."""


def default_state_dir() -> Path:
    """``$XDG_STATE_HOME/airpath-fdi`` (``~/.local/state/airpath-fdi`` when unset)."""
    base = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base) / "airpath-fdi"


def _read_config_file(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise SettingsError(f"settings file {path}: cannot read it: {exc.strerror}") from None
    try:
        data = json.loads(text) if path.suffix.lower() == ".json" else tomllib.loads(text)
    except (ValueError, tomllib.TOMLDecodeError) as exc:
        raise SettingsError(f"settings file {path}: not valid TOML/JSON: {exc}") from None
    if not isinstance(data, dict):
        raise SettingsError(f"settings file {path}: expected a table of settings")
    # A TOML file may put the settings at the top or under [fdi-service].
    section = data.get("fdi-service", data)
    return dict(section) if isinstance(section, dict) else {}


class _ConfigFileSource(PydanticBaseSettingsSource):
    """The settings file named by ``--config`` (read once per :func:`load_settings`)."""

    def get_field_value(self, field: Any, field_name: str) -> tuple[Any, str, bool]:
        return None, field_name, False  # unused: __call__ reads the whole file

    def __call__(self) -> dict[str, Any]:
        path = _config_file.get()
        return {} if path is None else _read_config_file(path)


class ServiceSettings(BaseSettings):
    """Everything ``fdi-service run`` can be told, validated."""

    model_config = SettingsConfigDict(env_prefix=ENV_PREFIX, extra="forbid", frozen=True)

    state_dir: Path = Field(
        default_factory=default_state_dir,
        description="directory of the DTC memory and the adapted model (created if missing)",
    )
    model: Path | None = Field(
        default=None, description="classifier model file (default: the shipped model)"
    )
    sample_period_s: float = Field(0.5, gt=0, le=60, description="classifier sample period")
    sample_mode: SampleMode = Field(
        SampleMode.MEAN, description="mean of a period's frames, or the latest value"
    )
    stale_timeout_s: float = Field(
        0.25, gt=0, le=60, description="a signal without a valid frame this long is stale"
    )
    watchdog_timeout_s: float = Field(
        1.0,
        ge=0,
        description="wall-clock seconds without any valid sensor frame = lost communication "
        "(0: off, for runs in simulated time)",
    )
    residual_threshold: float | None = Field(
        None, gt=0, lt=1, description="fault threshold r_t of eq. 11 (default: the model's)"
    )
    pending_after_samples: int = Field(
        _DEBOUNCE.pending_after_samples, ge=1, description="consecutive faulty samples: pending"
    )
    confirmed_after_samples: int = Field(
        _DEBOUNCE.confirmed_after_samples,
        ge=1,
        description="consecutive faulty samples: confirmed, MIL on, permanent DTC",
    )
    passed_after_samples: int = Field(
        _DEBOUNCE.passed_after_samples,
        ge=1,
        description="consecutive fault-free samples that make a passing run",
    )
    mil_off_after_passes: int = Field(
        _DEBOUNCE.mil_off_after_passes, ge=1, description="passing runs: MIL off"
    )
    erase_after_passes: int = Field(
        _DEBOUNCE.erase_after_passes, ge=1, description="passing runs: confirmed DTC aged out"
    )
    save_interval_s: float = Field(30.0, gt=0, description="periodic state save (wall clock)")
    status_interval_s: float = Field(10.0, gt=0, description="status line period (wall clock)")
    fault_frame_cycle_s: float = Field(1.0, gt=0, description="FdiFaultStatus cycle time")
    vin: str = Field(DEFAULT_VIN, description="vehicle identification number (mode 09)")
    ecu_name: str = Field(DEFAULT_ECU_NAME, description="ECU name ACRONYM-Name (mode 09 0A)")

    @field_validator("model")
    @classmethod
    def _check_model(cls, path: Path | None) -> Path | None:
        if path is not None and not path.is_file():
            raise ValueError(f"model file {path} does not exist")
        return path

    @model_validator(mode="after")
    def _check_parts(self) -> ServiceSettings:
        # The parts validate themselves; their ValueErrors name the fields.
        self.debounce_config()
        self.identity()
        return self

    def identity(self) -> EcuIdentity:
        """Mode 09's VIN and ECU name."""
        return EcuIdentity(vin=self.vin, ecu_name=self.ecu_name)

    def debounce_config(self) -> DebounceConfig:
        """The DTC memory's debouncing, from these settings."""
        return DebounceConfig(
            pending_after_samples=self.pending_after_samples,
            confirmed_after_samples=self.confirmed_after_samples,
            passed_after_samples=self.passed_after_samples,
            mil_off_after_passes=self.mil_off_after_passes,
            erase_after_passes=self.erase_after_passes,
            sample_period_s=self.sample_period_s,
        )

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        return (init_settings, env_settings, _ConfigFileSource(settings_cls))

    def prepare_state_dir(self) -> Path:
        """Create the state directory if missing; a clear error if it cannot be used."""
        try:
            self.state_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise SettingsError(
                f"state directory {self.state_dir}: cannot create it: {exc.strerror}"
            ) from None
        if not os.access(self.state_dir, os.W_OK):
            raise SettingsError(f"state directory {self.state_dir}: not writable")
        return self.state_dir


def _describe(error: dict[str, Any]) -> str:
    name = ".".join(str(part) for part in error.get("loc", ()))
    if not name:
        return str(error.get("msg", "invalid")).removeprefix("Value error, ")
    option = "--" + name.replace("_", "-")
    env = ENV_PREFIX + name.upper()
    return f"setting {name} ({option}, {env}): {error.get('msg', 'invalid')}"


def load_settings(config_file: Path | None = None, **overrides: Any) -> ServiceSettings:
    """Settings from ``overrides`` (the CLI; None values are left out), env, then the file.

    Raises :class:`SettingsError` naming each bad setting with its option and variable.
    """
    given = {key: value for key, value in overrides.items() if value is not None}
    token = _config_file.set(config_file)
    try:
        return ServiceSettings(**given)
    except ValidationError as exc:
        problems = "; ".join(_describe(dict(e)) for e in exc.errors())
        where = f" (settings file {config_file})" if config_file is not None else ""
        raise SettingsError(f"invalid settings{where}: {problems}") from None
    finally:
        _config_file.reset(token)
