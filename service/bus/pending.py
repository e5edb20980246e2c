"""Answers that may take longer than P2: ISO 14229-1's "response pending" (NRC 0x78).

A handler that has I/O to do before it can answer (save the state before an ECU reset, write
the DTC memory after a clear, persist a failed security attempt) returns a
:class:`DeferredAnswer` instead of bytes. :func:`run_deferred` runs its ``work`` in a thread
of its own; if no answer is ready within ``pending_after_s`` (inside P2server = 50 ms) it
sends ``7F SID 78`` and repeats it every ``repeat_s`` (inside P2*server = 5 s) until the work
is done, then the final answer. With ``suppress_positive`` (the request's
suppressPosRspMsgIndicationBit) a positive answer is not sent, unless NRC 0x78 was: then the
tester waits for it, and ISO 14229-1 has the server send it. ``after`` runs once the answer
has been handed to the transport, before the next request (the ECU reset's restart).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass

__all__ = ["DeferredAnswer", "run_deferred", "PENDING_AFTER_S", "PENDING_REPEAT_S"]

PENDING_AFTER_S = 0.025
"""Send NRC 0x78 when the work has not finished this long after the request (P2 = 50 ms)."""
PENDING_REPEAT_S = 2.0
"""Repeat NRC 0x78 this often while the work goes on (P2* = 5 s)."""
RESPONSE_PENDING = 0x78


@dataclass(frozen=True)
class DeferredAnswer:
    sid: int
    work: Callable[[], bytes | None]
    """Does the I/O and returns the final answer (positive or negative), or None."""
    after: Callable[[], object] | None = None
    suppress_positive: bool = False


def run_deferred(
    answer: DeferredAnswer,
    send: Callable[[bytes], None],
    *,
    pending_after_s: float = PENDING_AFTER_S,
    repeat_s: float = PENDING_REPEAT_S,
    on_error: Callable[[BaseException], bytes | None] | None = None,
) -> bytes | None:
    """Run ``answer.work``, sending NRC 0x78 through ``send`` while it is slow; returns the
    final answer to send (None: none). A work that raises is ``on_error``'s answer."""
    result: list[bytes | None] = []
    failure: list[BaseException] = []

    def target() -> None:
        try:
            result.append(answer.work())
        except BaseException as exc:  # reported through on_error, in the caller's thread
            failure.append(exc)

    worker = threading.Thread(target=target, name=f"uds-0x{answer.sid:02X}-work", daemon=True)
    worker.start()
    worker.join(pending_after_s)
    pending_sent = False
    while worker.is_alive():
        send(bytes((0x7F, answer.sid, RESPONSE_PENDING)))
        pending_sent = True
        worker.join(repeat_s)
    final = result[0] if not failure else None
    if failure and on_error is not None:
        final = on_error(failure[0])
    positive = final is not None and final[:1] != b"\x7f"
    if positive and answer.suppress_positive and not pending_sent:
        return None
    return final
