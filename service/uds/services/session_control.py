"""0x10 DiagnosticSessionControl, 0x3E TesterPresent, 0x11 ECUReset."""

from __future__ import annotations

from dbc.uds import P2_SERVER_MAX_MS, P2_STAR_SERVER_MAX_MS
from service.bus.pending import DeferredAnswer
from service.uds import nrc
from service.uds.nrc import Rejected
from service.uds.spec import ServerContext

__all__ = ["session_control", "tester_present", "ecu_reset", "SOFT_RESET"]

SOFT_RESET = 0x03


def _exact_length(request: bytes, length: int) -> None:
    if len(request) != length:
        raise Rejected(nrc.INCORRECT_LENGTH_OR_FORMAT, f"expected {length} bytes")


def session_control(request: bytes, server: ServerContext) -> bytes:
    """``10 SS`` -> ``50 SS P2(ms, 2 bytes) P2*(10 ms, 2 bytes)`` (ISO 14229-2 timing)."""
    _exact_length(request, 2)
    session = request[1] & 0x7F
    server.session.change(session)
    timing = P2_SERVER_MAX_MS.to_bytes(2, "big") + (P2_STAR_SERVER_MAX_MS // 10).to_bytes(2, "big")
    return bytes((0x50, session)) + timing


def tester_present(request: bytes, server: ServerContext) -> bytes:
    """``3E 00`` -> ``7E 00``: keeps a non-default session alive (the S3 timer restarted)."""
    _exact_length(request, 2)
    return b"\x7e\x00"


def ecu_reset(request: bytes, server: ServerContext) -> DeferredAnswer:
    """``11 03`` softReset: the state is saved before the answer (longer than P2: NRC 0x78
    first), the pipeline restarts after it, in the default session, security locked."""
    _exact_length(request, 2)
    actions = server.actions

    def work() -> bytes:
        actions.save_state()
        return bytes((0x51, SOFT_RESET))

    def after() -> None:
        server.reset()
        actions.restart()

    return DeferredAnswer(0x11, work, after)
