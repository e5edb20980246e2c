"""The UDS server bound to a running service: its settings, its state directory, its view.

What the runtime needs to serve UDS, so that the runtime itself only adds a few hooks
(service/runtime.py, "UDS" section): :func:`security_config` from the settings,
:func:`build_server` with the security state of the state directory (``uds-security.json``,
written atomically through :class:`~service.state_store.StateStore` after every change, so
that a restart keeps the failed attempts and the delay), and :func:`snapshot_view`, the view
of one request from the runtime's parts.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable
from importlib import metadata
from typing import Any

from service.classifier.online import Diagnosis
from service.diagnostics.live_values import LiveValues
from service.diagnostics.memory import DtcMemory
from service.obd.ecu_view import EcuIdentity
from service.state_store import StateStore
from service.uds.security import SecurityConfig, SecurityState
from service.uds.server import UdsServer
from service.uds.view import UdsActions, UdsView

__all__ = ["SECURITY_STATE_FILE", "security_config", "build_server", "snapshot_view"]

log = logging.getLogger(__name__)

SECURITY_STATE_FILE = "uds-security.json"


def _software_version() -> str:
    try:
        return metadata.version("airpath-fdi")
    except metadata.PackageNotFoundError:  # a checkout that is not installed
        return "unknown"


SOFTWARE_VERSION = _software_version()


def security_config(settings: Any) -> SecurityConfig:
    """The security access configuration of the settings' ``uds_security_*`` fields."""
    secret = settings.uds_security_secret
    return SecurityConfig(
        secret=None if secret is None else secret.get_secret_value().encode("utf-8"),
        algorithm=settings.uds_security_algorithm,
        max_attempts=settings.uds_security_max_attempts,
        delay_s=settings.uds_security_delay_s,
    )


def build_server(
    settings: Any,
    store: StateStore,
    view: Callable[[], UdsView],
    actions: UdsActions,
) -> UdsServer:
    """The UDS server of a service; ``actions.persist_security`` is set to the store's."""
    config = security_config(settings)
    state = store.load(SECURITY_STATE_FILE, SecurityState.from_dict)

    def persist(data: dict[str, object]) -> None:
        store.write_json(SECURITY_STATE_FILE, data)

    bound = UdsActions(
        clear_diagnostics=actions.clear_diagnostics,
        save_state=actions.save_state,
        restart=actions.restart,
        relearn_trims=actions.relearn_trims,
        end_operation_cycle=actions.end_operation_cycle,
        persist_security=persist,
    )
    server = UdsServer(view, bound, security=config, security_state=state)
    if not config.enabled:
        log.info("UDS: security access disabled (no uds_security_secret): no routine runs")
    elif server.security.delay_remaining_s() > 0:
        log.warning("UDS: security access delay still running after the restart")
    return server


def snapshot_view(
    *,
    live: LiveValues,
    memory: DtcMemory,
    identity: EcuIdentity,
    provenance: dict[str, Any],
    diagnosis: Diagnosis | None,
    fault_type: int,
    size_percent: float | None,
    residuals: Iterable[float] | None,
    trims: Iterable[float] | None,
    trims_learning: bool | None,
) -> UdsView:
    """One request's view; ``diagnosis``/``residuals`` None while no sample is classified."""
    sha = provenance.get("base_sha256")
    decided = None if diagnosis is None or diagnosis.unknown else int(diagnosis.state)
    return UdsView(
        live=live,
        memory=memory,
        identity=identity,
        software_version=SOFTWARE_VERSION,
        model_sha256=bytes.fromhex(sha) if isinstance(sha, str) else b"",
        decided_state=decided,
        fault_type=fault_type if diagnosis is not None else None,
        fault_size_percent=None if diagnosis is None else size_percent,
        residuals=None if residuals is None else tuple(float(v) for v in residuals),
        trims=None if trims is None else tuple(float(v) for v in trims),
        trims_learning=trims_learning,
    )
