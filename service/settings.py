"""The service's settings: one validated pydantic-settings model from file, environment and CLI.

Precedence, highest first: command-line options, environment variables ``FDI_<NAME>``
(``FDI_STATE_DIR``, ``FDI_SAMPLE_PERIOD_S``, ...), the settings file (``--config FILE``,
TOML or JSON, keys as the field names), then the defaults below. The CAN bus itself is not
here: it is configured the python-can way (``--interface``/``--channel``/``--bitrate``,
``CAN_INTERFACE``/``CAN_CHANNEL``/``CAN_BITRATE``, python-can config files).

A data model only: plain values, each validated and documented here. The domain objects
they describe (the signal map, the debouncing, the trims' learning, the ECU identity, the
nominal engine) are built, and check themselves, in service/assembly.py, which names the
setting when one refuses.
"""

from __future__ import annotations

import contextvars
import json
import os
import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    SecretStr,
    ValidationError,
    field_validator,
    model_validator,
)
from pydantic_settings import (
    BaseSettings,
    PydanticBaseSettingsSource,
    SettingsConfigDict,
)

__all__ = [
    "BaroSourceName",
    "EngineLoadName",
    "PidColumn",
    "PidLogSettings",
    "SampleModeName",
    "SensorSignal",
    "ServiceSettings",
    "SettingsError",
    "default_state_dir",
    "load_settings",
    "ENV_PREFIX",
    "POLL_CAN",
    "POLL_ELM327",
    "POLLED_ECU_REQUEST_ID",
    "LIVE_ONLY_SETTINGS",
]

LIVE_ONLY_SETTINGS: tuple[str, ...] = (
    "state_dir",
    "watchdog_timeout_s",
    "save_interval_s",
    "status_interval_s",
    "fault_frame_cycle_s",
    "vin",
    "ecu_name",
    "obd_request_id",
    "obd_response_id",
    "poll",
    "poll_answer_timeout_s",
    "poll_interval_s",
    "poll_stale_timeout_s",
)
"""The settings only the live service uses (state, OBD identity and IDs, the wall clock): a
replay or a calibration of a log keeps no state, answers no OBD and has no wall clock."""

ENV_PREFIX = "FDI_"

POLL_CAN = "can"
POLL_ELM327 = "elm327"
POLLED_ECU_REQUEST_ID = 0x7E0
"""The engine ECU's physical request ID (ISO 15765-4), which ``poll`` asks."""
FILE_SETTINGS = ("model", "sensor_dbc")
"""The settings naming a file: given relative in a settings file, relative to that file's
folder (on the command line or in the environment, to the working directory)."""

SampleModeName = Literal["mean", "latest"]
"""The values of ``service.bus.sampling.SampleMode``."""

TrimStartName = Literal["learning", "commissioned"]
"""How the baseline trims start (``service.features.baseline.BaselineConfig.learning_phase``)."""

BaroSourceName = Literal["auto", "sensor", "learnt"]
"""The values of ``service.features.ambient_monitor.BaroSourceSetting``."""

EngineLoadName = Literal["paper", "vehicle"]
"""What sets the engine speed (``service.features.residuals.ResidualFrontEnd.engine_load``)."""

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
    settings = dict(section) if isinstance(section, dict) else {}
    # The files a settings file names are where it says, relative to its own folder.
    for name in FILE_SETTINGS:
        value = settings.get(name)
        if isinstance(value, str) and value and not Path(value).expanduser().is_absolute():
            settings[name] = str(path.parent / value)
    return settings


class _ConfigFileSource(PydanticBaseSettingsSource):
    """The settings file named by ``--config`` (read once per :func:`load_settings`)."""

    def get_field_value(self, field: Any, field_name: str) -> tuple[Any, str, bool]:
        return None, field_name, False  # unused: __call__ reads the whole file

    def __call__(self) -> dict[str, Any]:
        path = _config_file.get()
        return {} if path is None else _read_config_file(path)


class SensorSignal(BaseModel):
    """Where one classifier input comes from (a ``[fdi-service.sensor_signals.<input>]`` table).

    ``input = scale * value + offset``, or a named ``unit`` (service/bus/signal_map.py).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    signal: str = Field(description="MESSAGE.SIGNAL in the sensor DBC")
    unit: str | None = None
    scale: float | None = None
    offset: float | None = None
    protected: bool = Field(
        False, description="the message carries this project's CRC-8 and alive counter"
    )


class PidColumn(BaseModel):
    """The column of a PID log that feeds one classifier input (a ``[fdi-service.pid_log.
    columns]`` entry): ``input = scale * value + offset``, or a named ``unit`` as in
    :class:`SensorSignal`."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    column: str = Field(description="the column's header (a trailing ' (unit)' may be left off)")
    unit: str | None = None
    scale: float | None = None
    offset: float | None = None


class PidLogSettings(BaseModel):
    """How to read an OBD-II PID log, a CSV file of polled PIDs (a ``[fdi-service.pid_log]``
    table; service/replay/pid_log.py, docs/hardware.md)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    time_column: str = Field(description="the column of the rows' times")
    time_unit: Literal["s", "ms", "datetime"] = Field(
        "s", description="seconds or milliseconds (since any origin), or ISO 8601 date-times"
    )
    columns: dict[str, PidColumn] = Field(
        description="classifier input -> {column, unit or scale/offset}, the inputs and units "
        "of sensor_signals"
    )
    stale_timeout_s: float = Field(
        5.0,
        gt=0,
        le=60,
        description="an input with no value in the log this long is stale (a PID is polled "
        "about every 1-2 s: a few polls, not the frames' 0.25 s)",
    )


# ISO 15765-4 11-bit physical addressing: requests 0x7E0-0x7E7, responses request + 8.
_OBD_REQUEST_IDS = range(0x7E0, 0x7E8)


def _can_id(value: Any) -> Any:
    """A CAN ID given as text may be hex (``0x7E1``), as in every CAN tool."""
    if isinstance(value, str):
        try:
            return int(value, 0)
        except ValueError:
            raise ValueError(f"not a CAN ID: {value!r} (e.g. 0x7E1)") from None
    return value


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
    sample_mode: SampleModeName = Field(
        "mean", description="mean of a period's frames, or the latest value"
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
    features: Literal["raw", "residual"] | None = Field(
        None,
        description="classifier inputs: 'residual' (against the nominal engine, the default "
        "model) or 'raw' (the paper's four measurements); default: the model file's",
    )
    engine_load: EngineLoadName = Field(
        "paper",
        description="what sets the engine speed: 'paper' (the k_b n^3 load law of the speed "
        "model, eq. 3: the speed residual is evidence) or 'vehicle' (the gear and the road: "
        "the speed residual carries no fault evidence, and the vehicle enable conditions of "
        "docs/diagnosis.md apply)",
    )
    nominal_engine: dict[str, float | list[float] | list[list[float]]] = Field(
        default_factory=dict,
        description="the engine the residual front end compares with (a [fdi-service."
        "nominal_engine] table of engine-sim's EngineParameters names; default: nominal)",
    )
    trim_learning_s: float = Field(
        10.0, gt=0, description="baseline trims: seconds of the unconditional learning phase"
    )
    trim_start: TrimStartName = Field(
        "learning",
        description="baseline trims: 'learning' (default: the first trim_learning_s learnt "
        "unconditionally, for an engine the nominal one only stands in for) or "
        "'commissioned' (the nominal engine is calibrated to this one, fdi-service calibrate "
        "writes it: the trims start at 0 and track only confident no-fault samples, so a "
        "fault present at first start is diagnosed as any other)",
    )
    trim_time_constant_s: float = Field(
        3600.0, gt=0, description="baseline trims: time constant after the learning phase"
    )
    trim_bound: float = Field(
        0.08, gt=0, lt=0.5, description="baseline trims: largest trim of each residual"
    )
    residual_threshold: float | None = Field(
        None, gt=0, lt=1, description="fault threshold r_t of eq. 11 (default: the model's)"
    )
    pending_after_samples: int = Field(3, ge=1, description="consecutive faulty samples: pending")
    confirmed_after_samples: int = Field(
        10,
        ge=1,
        description="consecutive faulty samples: confirmed, MIL on, permanent DTC",
    )
    passed_after_samples: int = Field(
        10,
        ge=1,
        description="consecutive fault-free samples that make a passing run",
    )
    mil_off_after_passes: int = Field(3, ge=1, description="passing runs: MIL off")
    erase_after_passes: int = Field(40, ge=1, description="passing runs: confirmed DTC aged out")
    save_interval_s: float = Field(30.0, gt=0, description="periodic state save (wall clock)")
    status_interval_s: float = Field(10.0, gt=0, description="status line period (wall clock)")
    fault_frame_cycle_s: float = Field(1.0, gt=0, description="FdiFaultStatus cycle time")
    vin: str = Field("WFD0APFD000000001", description="vehicle identification number (mode 09)")
    ecu_name: str = Field("ECM-AirPathFDI", description="ECU name ACRONYM-Name (mode 09 0A)")
    obd_request_id: int = Field(
        0x7E0,
        description="physical OBD request ID, 0x7E0-0x7E7 (default 0x7E0; 0x7DF is always served)",
    )
    obd_response_id: int | None = Field(
        None,
        description="OBD response ID, 0x7E8-0x7EF: the request ID + 8 (default: that)",
    )
    sensor_dbc: Path | None = Field(
        None, description="DBC of the engine ECU's frames (default: dbc/engine.dbc)"
    )
    sensor_signals: dict[str, SensorSignal] | None = Field(
        None,
        description="classifier input -> {signal, unit or scale/offset, protected} "
        "(default: the engine.dbc signals)",
    )
    throttle_full_travel_deg: float | None = Field(
        None, gt=0, le=180, description="throttle full travel, for a throttle in percent"
    )
    baro_source: BaroSourceName = Field(
        "auto",
        description="ambient pressure of the residuals: 'sensor' (the mapped baro signal), "
        "'learnt' (from MAP with the engine stopped or near WOT; the monitors wait until "
        "learnt) or 'auto' (the sensor if mapped, else the learnt value, else the stored one, "
        "else the nominal engine's; docs/diagnosis.md)",
    )
    learnt_baro_max_age_s: float | None = Field(
        150.0,
        gt=0,
        description="baro_source 'learnt' (and a 'sensor' falling back on the learnt baro): "
        "the monitors wait once the learnt baro has not been updated this long (a road "
        "climbs about 2 percent of p_a in 150 s); none: never",
    )
    ambient_timeout_s: float = Field(
        3.0,
        gt=0,
        le=60,
        description="an ambient signal (baro, ambient temperature) without a valid frame "
        "this long is not available (production ECUs send them every 100-1000 ms)",
    )
    pid_log: PidLogSettings | None = Field(
        None, description="the columns of an OBD-II PID log (CSV) that replay reads"
    )
    # Polling a car's engine ECU instead of reading broadcast frames (service/bus/
    # pid_poller.py, docs/service.md "Polling a live car").
    poll: str | None = Field(
        None,
        description="take the inputs from the car's engine ECU by OBD-II mode 01 polling: "
        "'can' (ISO-TP on this bus, 0x7E0 -> 0x7E8; the service's own OBD/UDS answers move "
        "to 0x7E1/0x7E9) or 'elm327:PORT' (an ELM327 adapter through python-OBD: a serial "
        "port, rfcomm device or socket://HOST:PORT); default: the broadcast sensor frames",
    )
    poll_answer_timeout_s: float = Field(
        0.1, gt=0, le=5, description="polling: a request without an answer this long is asked again"
    )
    poll_interval_s: float = Field(
        0.0, ge=0, le=10, description="polling: pause between requests (0: as fast as it answers)"
    )
    poll_stale_timeout_s: float = Field(
        1.0,
        gt=0,
        le=30,
        description="polling: an input without a polled value this long makes a period stale",
    )
    # UDS security access (service/uds/security.py, docs/uds.md); no secret ships: without
    # one, 0x27 is not supported and no protected routine runs.
    uds_security_secret: SecretStr | None = Field(
        None, min_length=8, description="UDS security access secret (none: access disabled)"
    )
    uds_security_algorithm: Literal["hmac-sha256"] = Field(
        "hmac-sha256", description="UDS key algorithm: key = algorithm(secret, seed)"
    )
    uds_security_max_attempts: int = Field(3, ge=1, le=255, description="UDS invalid keys: 0x36")
    uds_security_delay_s: float = Field(10.0, ge=0, description="UDS delay after 0x36 (0x37)")

    @field_validator("obd_request_id", "obd_response_id", mode="before")
    @classmethod
    def _parse_can_id(cls, value: Any) -> Any:
        return _can_id(value)

    @field_validator("obd_request_id")
    @classmethod
    def _check_request_id(cls, value: int) -> int:
        if value not in _OBD_REQUEST_IDS:
            raise ValueError(f"0x{value:X} is not an ISO 15765-4 physical request ID (0x7E0-0x7E7)")
        return value

    @field_validator("poll")
    @classmethod
    def _check_poll(cls, value: str | None) -> str | None:
        if value is None or value == POLL_CAN:
            return value
        kind, _, port = value.partition(":")
        if kind != POLL_ELM327 or not port.strip():
            raise ValueError(
                f"{value!r}: 'can', or 'elm327:PORT' (/dev/ttyUSB0, /dev/rfcomm0, "
                "socket://192.168.0.10:35000)"
            )
        return value

    @field_validator("sensor_dbc")
    @classmethod
    def _check_sensor_dbc(cls, path: Path | None) -> Path | None:
        if path is not None and not path.is_file():
            raise ValueError(f"sensor DBC {path} does not exist")
        return path

    @field_validator("model")
    @classmethod
    def _check_model(cls, path: Path | None) -> Path | None:
        if path is not None and not path.is_file():
            raise ValueError(f"model file {path} does not exist")
        return path

    @model_validator(mode="before")
    @classmethod
    def _second_ecu_address_when_polling(cls, data: Any) -> Any:
        # The polled engine ECU answers on 0x7E0/0x7E8: the service never does then, it takes
        # the next physical address (0x7E1/0x7E9).
        if isinstance(data, dict) and data.get("poll") is not None:
            request_id = _can_id(data.get("obd_request_id", POLLED_ECU_REQUEST_ID))
            if request_id == POLLED_ECU_REQUEST_ID:
                data = {**data, "obd_request_id": POLLED_ECU_REQUEST_ID + 1}
        return data

    @model_validator(mode="after")
    def _check_pairs(self) -> ServiceSettings:
        # Settings that only make sense together; the domain objects check the rest
        # (service/assembly.py).
        if self.obd_response_id not in (None, self.obd_request_id + 8):
            raise ValueError(
                f"setting obd_response_id: 0x{self.obd_response_id:X} must be the request ID "
                f"0x{self.obd_request_id:X} + 8 = 0x{self.obd_request_id + 8:X} (ISO 15765-4)"
            )
        if self.sensor_dbc is not None and self.sensor_signals is None:
            raise ValueError(
                "setting sensor_dbc: needs sensor_signals, the mapping of its signals to the "
                "classifier inputs"
            )
        return self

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


def _describe(error: dict[str, Any]) -> str:
    name = ".".join(str(part) for part in error.get("loc", ()))
    if not name:
        return str(error.get("msg", "invalid")).removeprefix("Value error, ")
    option = "--" + name.replace("_", "-")
    env = ENV_PREFIX + name.upper()
    message = str(error.get("msg", "invalid")).removeprefix("Value error, ")
    return f"setting {name} ({option}, {env}): {message}"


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
