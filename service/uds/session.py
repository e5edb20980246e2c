"""The diagnostic session (ISO 14229-1 DiagnosticSessionControl) and its S3 timeout.

The default session is always active after start and reset; the extended session lasts while
requests keep coming: a non-default session without any UDS request for ``S3server`` (5 s,
ISO 14229-2) falls back to default, and every change of session (the timeout included) locks
security access again. Pure: the clock is injected (monotonic seconds), and the timeout is
evaluated whenever the session is read, which is all that can observe it.
"""

from __future__ import annotations

from collections.abc import Callable

from dbc.uds import S3_SERVER_MS, SESSION_DEFAULT, SESSION_EXTENDED

__all__ = ["SUPPORTED_SESSIONS", "DiagnosticSession"]

SUPPORTED_SESSIONS = frozenset({SESSION_DEFAULT, SESSION_EXTENDED})


class DiagnosticSession:
    """The active session; ``on_change`` is called on every transition (security relocks)."""

    def __init__(
        self,
        clock: Callable[[], float],
        *,
        s3_s: float = S3_SERVER_MS / 1000.0,
        on_change: Callable[[int], None] | None = None,
    ) -> None:
        if not s3_s > 0:
            raise ValueError(f"S3 timeout must be > 0, got {s3_s!r}")
        self._clock = clock
        self.s3_s = s3_s
        self._on_change = on_change
        self._session = SESSION_DEFAULT
        self._last_request_s = clock()
        self.timeouts = 0
        """Non-default sessions ended by the S3 timeout."""

    @property
    def current(self) -> int:
        if self._session != SESSION_DEFAULT and self._clock() - self._last_request_s > self.s3_s:
            self.timeouts += 1
            self._enter(SESSION_DEFAULT)
        return self._session

    def request_received(self) -> None:
        """A UDS request for this server arrived: the S3 timer starts again (after the
        timeout, if it had expired, has been applied)."""
        _ = self.current
        self._last_request_s = self._clock()

    def change(self, session: int) -> None:
        """DiagnosticSessionControl: every transition, to the same session too, is one."""
        if session not in SUPPORTED_SESSIONS:
            raise ValueError(f"session 0x{session:02X} not supported")
        self._last_request_s = self._clock()
        self._enter(session)

    def reset(self) -> None:
        """After an ECU reset: the default session."""
        self._enter(SESSION_DEFAULT)

    def _enter(self, session: int) -> None:
        self._session = session
        if self._on_change is not None:
            self._on_change(session)
