"""``fdi-service run``: the diagnostic service on a CAN bus, until SIGINT or SIGTERM.

The bus is configured the python-can way (``--interface/--channel/--bitrate``,
``CAN_INTERFACE`` / ``CAN_CHANNEL`` / ``CAN_BITRATE``, python-can config files); the service's
own options are the fields of :class:`service.settings.ServiceSettings`, one flag each
(``--state-dir``, ``--model``, ``--sample-period-s`` ...), over ``FDI_*`` variables and a
``--config`` file.
"""

from __future__ import annotations

import argparse
import enum
import json
import logging
import signal
import sys
import threading
import time
import types
import typing
from pathlib import Path
from typing import Any

import can
import can.cli
import pydantic

from infra.reopening_bus import ReopeningBus
from service.assembly import ServiceConfig, configure
from service.bus.obd_server import OBD_FUNCTIONAL_ID
from service.classifier.model_io import ModelFileError
from service.runtime import Service, sensor_filters
from service.settings import (
    POLL_CAN,
    POLLED_ECU_REQUEST_ID,
    ServiceSettings,
    SettingsError,
    load_settings,
)
from service.state_store import StateFileError

__all__ = [
    "add_parser",
    "add_settings_arguments",
    "acceptance_filters",
    "settings_from_args",
    "run",
    "JsonFormatter",
]

log = logging.getLogger(__name__)


class JsonFormatter(logging.Formatter):
    """One JSON object per log record (for journald/ELK-style collection)."""

    def format(self, record: logging.LogRecord) -> str:
        entry = {
            "time": time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(record.created))
            + f".{int(record.msecs):03d}Z",
            "level": record.levelname.lower(),
            "logger": record.name,
            "message": record.getMessage(),
        }
        if record.exc_info:
            entry["exception"] = self.formatException(record.exc_info)
        return json.dumps(entry)


def _field_type(annotation: Any) -> Any:
    """The argparse type of a settings field (``Path | None`` -> ``Path``)."""
    if isinstance(annotation, types.UnionType) or typing.get_origin(annotation) is typing.Union:
        annotation = next(a for a in typing.get_args(annotation) if a is not type(None))
    return annotation


def _integer(text: str) -> int:
    """An integer option, decimal or hex (``0x7E1``, as CAN IDs are written)."""
    return int(text, 0)


def add_settings_arguments(parser: argparse.ArgumentParser, *, skip: tuple[str, ...] = ()) -> None:
    """One flag per :class:`ServiceSettings` field; unset flags leave env/file/default."""
    group = parser.add_argument_group(
        "service settings (also FDI_<NAME> variables or a --config file)"
    )
    group.add_argument("--config", type=Path, metavar="FILE", help="settings file, TOML or JSON")
    for name, field in ServiceSettings.model_fields.items():
        if name in skip:
            continue
        kind = _field_type(field.annotation)
        default = field.get_default(call_default_factory=True)
        if isinstance(default, enum.Enum):
            default = default.value
        options: dict[str, Any] = {
            "dest": name,
            "default": None,
            "help": field.description
            if "default" in (field.description or "")
            else f"{field.description} (default: {default})",
        }
        if isinstance(kind, type) and issubclass(kind, enum.Enum):
            options["choices"] = [member.value for member in kind]
        elif typing.get_origin(kind) is typing.Literal:
            options["choices"] = list(typing.get_args(kind))
        elif typing.get_origin(kind) is dict or (
            isinstance(kind, type) and issubclass(kind, pydantic.BaseModel)
        ):
            options.update(type=json.loads, metavar="JSON")  # a table of the settings file
        else:
            options["type"] = _integer if kind is int else kind
            options["metavar"] = (
                name.rsplit("_", 1)[-1].upper()
                if kind in (int, float)
                else ("DIR" if name.endswith("_dir") else "FILE" if kind is Path else "TEXT")
            )
        group.add_argument("--" + name.replace("_", "-"), **options)


def settings_from_args(args: argparse.Namespace, **overrides: Any) -> ServiceSettings:
    """Settings from the parsed flags (those given), the environment and ``--config``."""
    given = {name: getattr(args, name, None) for name in ServiceSettings.model_fields}
    given.update(overrides)
    return load_settings(args.config, **given)


def add_parser(sub: Any, summary: str) -> argparse.ArgumentParser:
    parser: argparse.ArgumentParser = sub.add_parser(
        "run",
        help=summary,
        description=(
            "Decode the engine's sensor frames, diagnose and adapt on every sample, keep the "
            "DTC memory, broadcast FdiFaultStatus and answer OBD-II requests (0x7DF/0x7E0 -> "
            "0x7E8 by default) until SIGINT/SIGTERM, which save the state and stop cleanly."
        ),
        epilog="example: fdi-service run -i socketcan -c vcan0 --state-dir /var/lib/airpath-fdi",
    )
    can.cli.add_bus_arguments(parser)
    add_settings_arguments(parser, skip=("poll",))
    parser.add_argument(
        "--poll",
        nargs="?",
        const=POLL_CAN,
        metavar="can|elm327:PORT",
        help=str(ServiceSettings.model_fields["poll"].description)
        + " (--poll alone: 'can'; also FDI_POLL or poll in --config)",
    )
    parser.add_argument("--log-json", action="store_true", help="log one JSON object per line")
    parser.add_argument(
        "--relearn",
        action="store_true",
        help="forget the learnt baseline trims first (after a repair): a new learning phase, "
        "during which the air-path monitors do not run",
    )
    parser.set_defaults(func=run)
    return parser


def _configure_logging(args: argparse.Namespace) -> None:
    # A service reports its status line and DTC events at INFO even without -v.
    if not getattr(args, "verbose", 0):
        logging.getLogger("service").setLevel(logging.INFO)
    if args.log_json:
        for handler in logging.getLogger().handlers:
            handler.setFormatter(JsonFormatter())


def acceptance_filters(
    config: ServiceConfig, settings: ServiceSettings | None = None
) -> list[can.typechecking.CanFilter]:
    """The frames the service reads (its sensor frames, the OBD request IDs), given to the bus
    when it is opened: then the rest of the traffic never reaches this process (on SocketCAN
    the kernel drops it, on a python-can-remote bus the hub does, which ``set_filters`` on an
    open remote bus cannot arrange). Polling the engine ECU on CAN, its answers' ID rather
    than the sensor frames."""
    poll = None if settings is None else settings.poll
    sensor_ids: tuple[int, ...] = config.signal_map.frame_ids
    if poll == POLL_CAN:
        sensor_ids = (POLLED_ECU_REQUEST_ID + 8,)
    elif poll is not None:
        sensor_ids = ()  # an ELM327 adapter: the car is not on this bus
    return sensor_filters((OBD_FUNCTIONAL_ID, config.request_id), sensor_ids)


def run(args: argparse.Namespace) -> int:
    _configure_logging(args)
    try:
        settings = settings_from_args(args)
        config = configure(settings)
    except SettingsError as exc:
        print(f"fdi-service run: {exc}", file=sys.stderr)
        return 2
    try:
        # Lost while running (adapter unplugged, interface deleted, hub restarted), the bus
        # is opened anew with the same options and filters: see infra/reopening_bus.py.
        filters = acceptance_filters(config, settings)
        bus = ReopeningBus(lambda: can.cli.create_bus_from_namespace(args, can_filters=filters))
    except (can.CanError, ValueError, OSError, ImportError) as exc:
        print(f"fdi-service run: cannot open the CAN bus: {exc}", file=sys.stderr)
        return 2
    try:
        try:
            service = Service(bus, settings)
        except (ModelFileError, StateFileError, SettingsError) as exc:
            print(f"fdi-service run: {exc}", file=sys.stderr)
            return 2
        bus.on_lost, bus.on_back = service.bus_lost, service.bus_back
        stop = threading.Event()

        def on_signal(signum: int, _frame: types.FrameType | None) -> None:
            log.info("%s received: stopping", signal.Signals(signum).name)
            stop.set()

        previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
        if args.relearn:
            service.relearn()
        service.start()
        try:
            while not stop.wait(0.5):
                pass
        finally:
            service.stop()
            for sig, handler in previous.items():
                signal.signal(sig, handler)
    finally:
        bus.shutdown()
        if bus.shutdown_problem is not None:
            log.info("bus already gone at shutdown (%s); state saved", bus.shutdown_problem)
    return 0
