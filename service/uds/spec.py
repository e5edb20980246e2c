"""What a UDS service module sees of the server (:class:`ServerContext`) and how the server
lists a service (:class:`ServiceSpec`)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from dbc.uds import SESSION_DEFAULT, SESSION_EXTENDED
from service.bus.pending import DeferredAnswer
from service.uds.security import SecurityAccess
from service.uds.session import DiagnosticSession
from service.uds.view import UdsActions, UdsView

__all__ = ["BOTH_SESSIONS", "EXTENDED_ONLY", "UdsAnswer", "ServerContext", "ServiceSpec"]

UdsAnswer = bytes | DeferredAnswer | None
BOTH_SESSIONS = frozenset({SESSION_DEFAULT, SESSION_EXTENDED})
EXTENDED_ONLY = frozenset({SESSION_EXTENDED})


class ServerContext(Protocol):
    view: Callable[[], UdsView]
    actions: UdsActions
    session: DiagnosticSession
    security: SecurityAccess
    routine_started: set[int]

    def persisting(self, sid: int, answer: Callable[[], bytes]) -> UdsAnswer: ...

    def reset(self) -> None: ...


@dataclass(frozen=True)
class ServiceSpec:
    """One service: its handler ``handle(request, server)``, the sessions it runs in, and
    for a service with a sub-function the sub-functions with their sessions."""

    handle: Callable[[bytes, ServerContext], UdsAnswer]
    sessions: frozenset[int] = BOTH_SESSIONS
    subfunctions: dict[int, frozenset[int]] | None = None
    suppressible: bool = False
