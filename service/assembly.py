"""The service's parts built from its settings: one assembly for the live service, the replay
of a recorded log and the benchmarks.

settings -> :class:`ServiceConfig` (the domain objects the settings describe, each checking
itself; a refusal names the setting) -> the frame codec and :func:`sensor_codec_for` -> the
classifier (:func:`load_classifier`) -> the per-sample diagnosis (:func:`engine_diagnosis`)
-> the DTC memory -> the frame pipeline (service/pipeline.py) and the period recorder
(service/recorder.py), the one step from a period's outcome to what the DTC memory records.

The live service (service/runtime.py) adds the bus, its threads and locks, the state files
and the life cycle; the replay (service/replay/run.py) feeds a log's frames in one thread;
a benchmark that computes its samples itself takes :func:`offline_recorder` (no frames).
"""

from __future__ import annotations

import hashlib
import logging
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import cantools
from pydantic import ValidationError

from dbc import load_engine_database
from dbc.codec import FrameCodec
from service.bus.pid_map import PidMap, build_pid_map
from service.bus.sampling import Outcome, SampleMode
from service.bus.signal_map import SignalMap, SignalMapError, build_signal_map
from service.classifier.model_io import ModelFileError, default_model_path, load_model
from service.classifier.online import OnlineClassifier
from service.diagnostics.memory import DebounceConfig, DtcMemory
from service.diagnostics.vehicle_verdict import VEHICLE_SIZE_LIMITS_PERCENT
from service.engine_monitor import EngineDiagnosis
from service.features.ambient_monitor import AmbientMonitor, BaroSourceSetting
from service.features.baseline import BaselineConfig, BaselineTrims
from service.features.nominal_engine import NominalEngine
from service.features.residuals import ResidualFrontEnd
from service.features.vehicle_enable import VehicleEnableConditions, closed_throttle_deg
from service.obd.ecu_view import EcuIdentity
from service.pipeline import DiagnosisPipeline, PipelineCounts
from service.recorder import PeriodRecorder, RecorderCounts
from service.settings import ServiceSettings, SettingsError
from service.state_store import StateStore

__all__ = [
    "ADAPTED_MODEL_FILE",
    "AMBIENT_FILE",
    "TRIMS_FILE",
    "Assembly",
    "AssemblyCounts",
    "ServiceConfig",
    "ambient_monitor",
    "ambient_state",
    "assemble",
    "configure",
    "engine_diagnosis",
    "residual_front_end",
    "load_classifier",
    "load_sensor_database",
    "offline_recorder",
    "live_poll_settings",
    "pid_map",
    "polled_log_settings",
    "polled_settings",
    "prepare_state_dir",
    "sensor_codec_for",
]

log = logging.getLogger(__name__)

ADAPTED_MODEL_FILE = "adapted-model.npz"
TRIMS_FILE = "baseline-trims.json"
AMBIENT_FILE = "ambient.json"
"""The baro learnt from MAP at the last save (key-off) and when it was saved."""
AMBIENT_STATE_VERSION = 1

_FAULT_FRAME_ID = 0x3D0  # FdiFaultStatus in dbc/engine.dbc
_OBD_RESERVED_IDS = range(0x7DF, 0x7F0)  # ISO 15765-4: functional, physical and responses


class AssemblyCounts(PipelineCounts, RecorderCounts, Protocol):
    """What the assembled pipeline and recorder count (the service's and the replay's)."""


# --- the settings as domain objects ------------------------------------------------------------


def load_sensor_database(path: Path) -> cantools.database.can.Database:
    """The user's sensor DBC; SettingsError naming the file when it cannot be read."""
    try:
        db = cantools.database.load_file(str(path), strict=True)
    except OSError as exc:
        raise SettingsError(f"sensor DBC {path}: cannot read it: {exc.strerror}") from None
    except Exception as exc:  # cantools raises several parse error types
        raise SettingsError(f"sensor DBC {path}: not a valid DBC: {exc}") from None
    if not isinstance(db, cantools.database.can.Database):
        raise SettingsError(f"sensor DBC {path}: not a CAN database")
    return db


def signal_map(
    settings: ServiceSettings, default_database: cantools.database.can.Database | None = None
) -> SignalMap:
    """The classifier inputs' sources (default: ``engine.dbc``, or ``default_database``).

    Raises ValueError (SettingsError for an unreadable DBC) naming what is wrong.
    """
    if settings.sensor_dbc is not None:
        database = load_sensor_database(settings.sensor_dbc)
    else:
        database = default_database or load_engine_database()
    signals = (
        None
        if settings.sensor_signals is None
        else {name: entry.model_dump() for name, entry in settings.sensor_signals.items()}
    )
    where = f" ({settings.sensor_dbc})" if settings.sensor_dbc is not None else ""
    try:
        mapping = build_signal_map(
            database, signals, throttle_full_travel_deg=settings.throttle_full_travel_deg
        )
    except SignalMapError as exc:
        raise ValueError(f"setting sensor_signals{where}: {exc}") from None
    clash = [f for f in mapping.frame_ids if f in _OBD_RESERVED_IDS or f == _FAULT_FRAME_ID]
    if clash:
        raise ValueError(
            f"setting sensor_signals{where}: frame ID 0x{clash[0]:03X} is an OBD-II or "
            "FdiFaultStatus ID of this service"
        )
    return mapping


def baseline_config(settings: ServiceSettings) -> BaselineConfig:
    """The baseline trims' learning, from the settings (times in samples)."""
    period = settings.sample_period_s
    return BaselineConfig(
        warmup_samples=max(1, round(settings.trim_learning_s / period)),
        time_constant_samples=max(1.0, settings.trim_time_constant_s / period),
        bound=settings.trim_bound,
        learning_phase=settings.trim_start == "learning",
    )


def debounce_config(settings: ServiceSettings) -> DebounceConfig:
    """The DTC memory's debouncing, from the settings (on a vehicle, the size tests' limits
    of service/diagnostics/vehicle_verdict.py)."""
    limits = {}
    if settings.engine_load == "vehicle":
        limits["size_limits_percent"] = dict(VEHICLE_SIZE_LIMITS_PERCENT)
    return DebounceConfig(
        pending_after_samples=settings.pending_after_samples,
        confirmed_after_samples=settings.confirmed_after_samples,
        passed_after_samples=settings.passed_after_samples,
        mil_off_after_passes=settings.mil_off_after_passes,
        erase_after_passes=settings.erase_after_passes,
        sample_period_s=settings.sample_period_s,
        **limits,
    )


def identity(settings: ServiceSettings) -> EcuIdentity:
    """Mode 09's VIN and ECU name."""
    return EcuIdentity(vin=settings.vin, ecu_name=settings.ecu_name)


def obd_ids(settings: ServiceSettings) -> tuple[int, int]:
    """The physical request ID and the response ID (request + 8, ISO 15765-4)."""
    return settings.obd_request_id, settings.obd_request_id + 8


def nominal_engine(settings: ServiceSettings) -> NominalEngine:
    """The engine the residual front end compares with (the settings' table over the
    defaults)."""
    try:
        return NominalEngine.model_validate(settings.nominal_engine)
    except ValidationError as exc:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in exc.errors()
        )
        raise ValueError(f"setting nominal_engine: {problems}") from None


def pid_map(settings: ServiceSettings, *, source: str = "the log") -> PidMap:
    """The columns of a PID log (the ``pid_log`` table); SettingsError naming the setting,
    or saying that there is none (``source``: what needs it, for the message)."""
    table = settings.pid_log
    if table is None:
        raise SettingsError(
            f"{source} is an OBD-II PID log (CSV): it needs a [fdi-service.pid_log] table in "
            "the settings file (--config), the columns that feed the four inputs with their "
            "units (docs/hardware.md, 'Replaying an OBD-II PID log')"
        )
    try:
        return build_pid_map(
            {name: entry.model_dump() for name, entry in table.columns.items()},
            time_column=table.time_column,
            time_unit=table.time_unit,
            stale_timeout_s=table.stale_timeout_s,
            throttle_full_travel_deg=settings.throttle_full_travel_deg,
        )
    except ValueError as exc:
        raise SettingsError(f"invalid settings: setting pid_log.columns: {exc}") from None


def polled_settings(settings: ServiceSettings, stale_timeout_s: float) -> ServiceSettings:
    """The settings polled values are diagnosed with: each period takes the latest polled
    value, and an input is stale after ``stale_timeout_s``, matched to the polling, not the
    frames' 0.25 s."""
    return settings.model_copy(
        update={"sample_mode": SampleMode.LATEST.value, "stale_timeout_s": stale_timeout_s}
    )


def polled_log_settings(settings: ServiceSettings, mapping: PidMap) -> ServiceSettings:
    """The settings a PID log is diagnosed with (:func:`polled_settings`): a logger repeats a
    value in every row until its next poll (a mean would count one poll many times), and an
    input is stale after the log's own timeout (a PID is polled about every 1-2 s)."""
    return polled_settings(settings, mapping.stale_timeout_s)


def live_poll_settings(settings: ServiceSettings) -> ServiceSettings:
    """The settings of the live service polling a car's engine ECU (``poll`` set; unchanged
    otherwise): an input is stale after ``poll_stale_timeout_s``; the latest polled value is
    held until then (service/pipeline.py ``LatestValues``). Unlike a PID log's rows, every
    answer is one fresh reading, so a period averages its answers as it does frames
    (``sample_mode`` mean, the default): measured against the latest value in
    docs/polling-bench.md."""
    if settings.poll is None:
        return settings
    return settings.model_copy(update={"stale_timeout_s": settings.poll_stale_timeout_s})


def prepare_state_dir(settings: ServiceSettings) -> Path:
    """Create the state directory if missing; a clear error if it cannot be used."""
    state_dir = settings.state_dir
    try:
        state_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SettingsError(
            f"state directory {state_dir}: cannot create it: {exc.strerror}"
        ) from None
    if not os.access(state_dir, os.W_OK):
        raise SettingsError(f"state directory {state_dir}: not writable")
    return state_dir


@dataclass(frozen=True)
class ServiceConfig:
    """The domain objects the settings describe, each checked by its own constructor."""

    signal_map: SignalMap
    debounce: DebounceConfig
    baseline: BaselineConfig
    identity: EcuIdentity
    nominal_engine: NominalEngine
    sample_mode: SampleMode
    request_id: int
    response_id: int
    baro_source: BaroSourceSetting = BaroSourceSetting.AUTO


def configure(
    settings: ServiceSettings, default_database: cantools.database.can.Database | None = None
) -> ServiceConfig:
    """The settings' domain objects; :class:`SettingsError` naming the setting a part refuses
    (the commands call this first, so that a bad setting stops them before the bus opens)."""
    try:
        request_id, response_id = obd_ids(settings)
        mapping = signal_map(settings, default_database)
        baro_source = BaroSourceSetting(settings.baro_source)
        if (
            baro_source is BaroSourceSetting.SENSOR
            and "ambient_pressure_bar" not in mapping.ambient_inputs
        ):
            raise ValueError(
                "setting baro_source: 'sensor' needs a barometric pressure signal "
                "(sensor_signals.ambient_pressure_bar, or engine.dbc's Ambient frame)"
            )
        return ServiceConfig(
            signal_map=mapping,
            debounce=debounce_config(settings),
            baseline=baseline_config(settings),
            identity=identity(settings),
            nominal_engine=nominal_engine(settings),
            sample_mode=SampleMode(settings.sample_mode),
            request_id=request_id,
            response_id=response_id,
            baro_source=baro_source,
        )
    except SettingsError:
        raise
    except ValueError as exc:
        raise SettingsError(f"invalid settings: {exc}") from None


def sensor_codec_for(config: ServiceConfig, codec: FrameCodec) -> FrameCodec:
    """The codec of the sensor frames: ``codec`` (engine.dbc's), or the mapped database's
    when the settings name another DBC."""
    database = config.signal_map.database
    return codec if database is codec.database else FrameCodec(database)


# --- the classifier and the diagnosis ----------------------------------------------------------


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def load_classifier(
    settings: ServiceSettings, store: StateStore | None
) -> tuple[OnlineClassifier, str]:
    """The classifier to run and where it came from (``adapted`` or the base model's path).

    The adapted model of the state directory continues where the last run stopped, if it was
    learned from the same base model (same SHA-256); a corrupt one is set aside by name.
    Without a ``store`` (the replay of a log) the base model starts afresh.
    Raises :class:`ModelFileError` when the base model itself cannot be read.
    """
    base = settings.model or default_model_path(settings.features or "residual")
    if not base.is_file():
        raise ModelFileError(base, "no such file")
    base_sha = _sha256(base)
    adapted_path = store.path(ADAPTED_MODEL_FILE) if store is not None else None
    classifier: OnlineClassifier | None = None
    origin = str(base)
    if store is not None and adapted_path is not None and adapted_path.exists():
        try:
            adapted = load_model(adapted_path)
        except ModelFileError as exc:
            store.quarantine(ADAPTED_MODEL_FILE, exc)
        else:
            if adapted.provenance.get("base_sha256") == base_sha:
                classifier, origin = adapted, "adapted"
            else:
                log.warning(
                    "%s was adapted from another base model than %s: starting from %s",
                    adapted_path,
                    base,
                    base,
                )
    if classifier is None:
        classifier = load_model(base)
        classifier.provenance = {
            **classifier.provenance,
            "base_model": str(base),
            "base_sha256": base_sha,
            "base_threshold": classifier.threshold,
        }
    # The adapted model is saved with whatever threshold it ran with; without an override
    # the base model's own r_t applies, so a one-off --residual-threshold does not stick.
    base_threshold = classifier.provenance.get("base_threshold")
    if settings.residual_threshold is not None:
        classifier.threshold = settings.residual_threshold
    elif isinstance(base_threshold, int | float):
        classifier.threshold = float(base_threshold)
    if settings.features is not None and classifier.features != settings.features:
        raise SettingsError(
            f"setting features: {settings.features!r}, but the model {base} takes "
            f"{classifier.features!r} inputs"
        )
    return classifier, origin


def residual_front_end(settings: ServiceSettings) -> ResidualFrontEnd:
    """The residual front end the settings give (their nominal engine, sample period and
    ``engine_load``): the one the service diagnoses with and ``fdi-service calibrate`` trains
    through."""
    return ResidualFrontEnd(
        nominal_engine(settings),
        period_s=settings.sample_period_s,
        engine_load=settings.engine_load,
    )


def engine_diagnosis(
    classifier: OnlineClassifier,
    settings: ServiceSettings | None = None,
    store: StateStore | None = None,
    *,
    trims: bool = True,
) -> EngineDiagnosis:
    """The per-sample diagnosis for the classifier's inputs; with residual features, the
    front end on the settings' nominal engine (None: the defaults) and, unless ``trims`` is
    False, the trims learnt so far (a corrupt trims file is set aside by name and the
    learning phase starts again)."""
    if classifier.features == "raw":
        return EngineDiagnosis(classifier)
    if settings is None:
        front_end, config = ResidualFrontEnd(), BaselineConfig()
    else:
        front_end = residual_front_end(settings)
        config = baseline_config(settings)
    vehicle = None
    if front_end.engine_load == "vehicle":
        vehicle = VehicleEnableConditions(
            closed_throttle_deg(front_end.engine), period_s=front_end.period_s
        )
    if not trims:
        return EngineDiagnosis(classifier, front_end, vehicle=vehicle)

    def parse(data: object) -> BaselineTrims:
        learnt = BaselineTrims(config=config)
        learnt.load_dict(data)
        return learnt

    stored = None if store is None else store.load(TRIMS_FILE, parse)
    return EngineDiagnosis(
        classifier, front_end, stored or BaselineTrims(config=config), vehicle=vehicle
    )


def _parse_ambient_state(data: object) -> dict[str, float | None]:
    if not isinstance(data, dict) or data.get("version") != AMBIENT_STATE_VERSION:
        raise ValueError(f"ambient state must be version {AMBIENT_STATE_VERSION}")
    out: dict[str, float | None] = {}
    for key in ("baro_bar", "saved_unix_s"):
        value = data.get(key)
        if value is not None and (isinstance(value, bool) or not isinstance(value, int | float)):
            raise ValueError(f"ambient state {key!r} must be a number or null, got {value!r}")
        out[key] = None if value is None else float(value)
    return out


def ambient_state(monitor: AmbientMonitor, now_unix_s: float) -> dict[str, object]:
    """What :data:`AMBIENT_FILE` keeps: the baro to start the next drive cycle from and the
    wall-clock time of the save (the next start's soak time)."""
    return {
        "version": AMBIENT_STATE_VERSION,
        "baro_bar": monitor.value_to_store(),
        "saved_unix_s": now_unix_s,
    }


def ambient_monitor(
    config: ServiceConfig,
    engine: NominalEngine,
    store: StateStore | None = None,
    now_unix_s: float | None = None,
    learnt_max_age_s: float | None = 150.0,
) -> AmbientMonitor:
    """The ambient of the residuals for the mapped signals and ``baro_source``; with a
    ``store``, starting from the baro kept at the last key-off (a corrupt file is set aside)
    and the time since then (``now_unix_s``) as the soak of the cold-soak check."""
    stored = None if store is None else store.load(AMBIENT_FILE, _parse_ambient_state)
    stored_bar = engine_off_s = None
    if stored is not None:
        stored_bar = stored["baro_bar"]
        saved = stored["saved_unix_s"]
        if saved is not None and now_unix_s is not None and now_unix_s >= saved:
            engine_off_s = now_unix_s - saved
    mapped = config.signal_map.ambient_inputs
    return AmbientMonitor(
        engine,
        config.baro_source,
        has_baro_sensor="ambient_pressure_bar" in mapped,
        has_temperature_sensor="ambient_temperature_k" in mapped,
        stored_bar=stored_bar,
        engine_off_s=engine_off_s,
        learnt_max_age_s=learnt_max_age_s,
    )


def offline_recorder(
    classifier: OnlineClassifier,
    *,
    trims: bool = True,
    ambient: AmbientMonitor | None = None,
    settings: ServiceSettings | None = None,
) -> PeriodRecorder:
    """The diagnosis, a fresh DTC memory and the record step with the default settings (or
    the diagnosis of ``settings``: their nominal engine and trims), for a caller that
    computes its samples (and residuals) itself: no frames, no state files.
    ``ambient``: the vehicle's ambient monitor (None: the nominal engine's ambient)."""
    diagnosis = engine_diagnosis(classifier, settings, trims=trims)
    return PeriodRecorder(diagnosis, DtcMemory(), ambient=ambient)


# --- the whole --------------------------------------------------------------------------------


@dataclass
class Assembly:
    """The service's parts, wired: feed :attr:`pipeline` frames; give each outcome it emits
    to :attr:`recorder`."""

    settings: ServiceSettings
    config: ServiceConfig
    codec: FrameCodec
    sensor_codec: FrameCodec
    classifier: OnlineClassifier
    model_origin: str
    pipeline: DiagnosisPipeline
    recorder: PeriodRecorder

    @property
    def diagnosis(self) -> EngineDiagnosis:
        return self.recorder.diagnosis

    @property
    def memory(self) -> DtcMemory:
        return self.recorder.memory


def assemble(
    settings: ServiceSettings,
    counters: AssemblyCounts,
    emit: Callable[[Outcome], None],
    *,
    store: StateStore | None = None,
    codec: FrameCodec | None = None,
    config: ServiceConfig | None = None,
    on_frame: Callable[[], None] | None = None,
    now_unix_s: float | None = None,
) -> Assembly:
    """The parts for ``settings``; with a ``store``, the DTC memory, the adapted classifier,
    the trims and the learnt baro continue from its files, without one (a replay) all start
    afresh.

    ``emit`` receives the pipeline's outcomes, ``on_frame`` is called for each valid sensor
    frame; ``now_unix_s`` (the live service's wall clock) gives the soak since the last save.
    Raises :class:`SettingsError` or :class:`ModelFileError`.
    """
    codec = codec or FrameCodec(load_engine_database())
    # The fault frame stays in engine.dbc; the sensor frames are the mapped database's.
    config = config or configure(settings, codec.database)
    memory = DtcMemory(config.debounce) if store is None else store.load_dtc_memory(config.debounce)
    classifier, origin = load_classifier(settings, store)
    sensor_codec = sensor_codec_for(config, codec)
    pipeline = DiagnosisPipeline(
        sensor_codec,
        config.signal_map,
        counters,
        emit,
        period_s=settings.sample_period_s,
        stale_timeout_s=settings.stale_timeout_s,
        sample_mode=config.sample_mode,
        on_frame=on_frame,
        ambient_timeout_s=settings.ambient_timeout_s,
    )
    recorder = PeriodRecorder(
        engine_diagnosis(classifier, settings, store),
        memory,
        period_s=settings.sample_period_s,
        counters=counters,
        latest=pipeline.latest,
        ambient=ambient_monitor(
            config, config.nominal_engine, store, now_unix_s, settings.learnt_baro_max_age_s
        ),
        on_baro=pipeline.latest.set_learnt_baro,
    )
    return Assembly(settings, config, codec, sensor_codec, classifier, origin, pipeline, recorder)
