"""The UDS server: the checks every request passes, in ISO 14229-1's order, then its service.

Order of the checks (ISO 14229-1, general server response behaviour): the service is supported
(else NRC 0x11), supported in the active session (0x7F); for a service with a sub-function the
request has one (0x13), the sub-function is supported (0x12) and supported in the active
session (0x7E); then the service's own checks (security 0x33, length 0x13, identifiers 0x31,
sequence 0x24, conditions 0x22). The suppressPosRspMsgIndicationBit (bit 7 of the
sub-function) of 0x10, 0x11, 0x27, 0x31 and 0x3E suppresses a positive answer, never a
negative one. Requests arrive on the physical request ID only (the runtime routes them there):
functional addressing stays OBD-II's.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

from service.bus.pending import DeferredAnswer
from service.uds import nrc
from service.uds.nrc import Rejected, negative
from service.uds.security import SecurityAccess, SecurityConfig, SecurityState
from service.uds.services import SERVICES
from service.uds.session import DiagnosticSession
from service.uds.spec import ServiceSpec, UdsAnswer
from service.uds.view import UdsActions, UdsView

__all__ = ["UdsServer", "is_uds_request"]

log = logging.getLogger(__name__)

SUPPRESS_BIT = 0x80


def is_uds_request(request: bytes) -> bool:
    """UDS service IDs start at 0x10; OBD-II modes are 0x01-0x0A (ISO 14229-1 Table 2)."""
    return len(request) > 0 and request[0] >= 0x10


class UdsServer:
    """The UDS state (session, security) and the dispatch of requests to the services.

    ``view`` builds the snapshot a request reads; ``clock`` is monotonic seconds (the S3
    timer), ``wall_clock`` wall seconds (the security delay, which must survive a restart).
    """

    def __init__(
        self,
        view: Callable[[], UdsView],
        actions: UdsActions,
        *,
        security: SecurityConfig | None = None,
        security_state: SecurityState | None = None,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
        random_bytes: Callable[[int], bytes] | None = None,
    ) -> None:
        self.view = view
        self.actions = actions
        config = security or SecurityConfig()
        extra = {} if random_bytes is None else {"random_bytes": random_bytes}
        self.security = SecurityAccess(config, security_state, wall_clock=wall_clock, **extra)
        self.session = DiagnosticSession(clock, on_change=lambda _s: self.security.lock())
        self.services = {
            sid: spec for sid, spec in SERVICES.items() if sid != 0x27 or config.enabled
        }
        self.routine_started: set[int] = set()
        """Routines started since the server started (results before start: NRC 0x24)."""

    def handle(self, request: bytes) -> UdsAnswer:
        """The answer to one physical UDS request (bytes, a deferred answer, or None)."""
        if not request:
            return None
        sid = request[0]
        spec = self.services.get(sid)
        if spec is None:
            return negative(sid, nrc.SERVICE_NOT_SUPPORTED)
        self.session.request_received()
        try:
            suppress = self._check(request, spec)
            answer = spec.handle(request, self)
        except Rejected as rejected:
            log.debug("UDS %s rejected: %s", request.hex(" "), rejected.reason)
            return negative(sid, rejected.nrc)
        if isinstance(answer, DeferredAnswer):
            if suppress:
                return DeferredAnswer(answer.sid, answer.work, answer.after, True)
            return answer
        if suppress and answer is not None and answer[:1] != b"\x7f":
            return None
        return answer

    def _check(self, request: bytes, spec: ServiceSpec) -> bool:
        """The generic checks; returns whether a positive answer is suppressed."""
        session = self.session.current
        if session not in spec.sessions:
            raise Rejected(nrc.SERVICE_NOT_SUPPORTED_IN_ACTIVE_SESSION, f"session 0x{session:02X}")
        if spec.subfunctions is None:
            return False
        if len(request) < 2:
            raise Rejected(nrc.INCORRECT_LENGTH_OR_FORMAT, "no sub-function")
        sub = request[1] & ~SUPPRESS_BIT if spec.suppressible else request[1]
        sessions = spec.subfunctions.get(sub)
        if sessions is None:
            raise Rejected(nrc.SUBFUNCTION_NOT_SUPPORTED, f"sub-function 0x{request[1]:02X}")
        if session not in sessions:
            raise Rejected(
                nrc.SUBFUNCTION_NOT_SUPPORTED_IN_ACTIVE_SESSION, f"session 0x{session:02X}"
            )
        return spec.suppressible and bool(request[1] & SUPPRESS_BIT)

    # --- for the services ------------------------------------------------------------

    def persisting(self, sid: int, answer: Callable[[], bytes]) -> UdsAnswer:
        """``answer()``, and the security state written first if it changed (deferred)."""
        security = self.security
        try:
            final = answer()
        except Rejected as rejected:
            final = negative(sid, rejected.nrc)
        persist = self.actions.persist_security
        if not security.changed or persist is None:
            return final
        security.changed = False
        state = security.state.to_dict()

        def work() -> bytes:
            persist(state)
            return final

        return DeferredAnswer(sid, work)

    def reset(self) -> None:
        """After an ECU reset: default session, locked, no routine running."""
        self.session.reset()
        self.security.lock()
        self.routine_started.clear()
