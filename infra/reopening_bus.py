"""A python-can bus that outlives the interface beneath it: lost, it is reopened with back-off.

A long-running node must survive its bus going away and coming back: a USB adapter unplugged
and plugged in again, ``ip link delete vcan0`` and a new vcan0, a python-can-remote hub
restarted. The bus object such an event leaves behind is dead for good (a SocketCAN socket
stays bound to the deleted interface's index, a remote bus to its closed websocket), so the
only way back is to open a new one. :class:`ReopeningBus` wraps the bus that ``open_bus``
returns and, once the bus is lost, tries to open a new one on the calls of ``recv`` (the
Notifier's) and of ``send`` (a node that only sends, as the simulator), with a back-off from
``backoff_s[0]`` doubling up to ``backoff_s[1]``, and re-applies the acceptance filters.
Meanwhile ``send`` fails at once with :class:`BusLostError` and ``recv`` returns nothing: the
caller's own state (the service's DTC memory) is untouched.

When is a bus lost? On an error that says the device or the connection is gone (ENODEV,
ENXIO, EPIPE, ECONNRESET, ENOTCONN, EBADF), and on receive errors that keep coming for
``lost_after_s`` without one good receive in between (a hub's closed websocket raises on every
call). A link that is only down (ENETDOWN, ``ip link set vcan0 down``) is not lost: its
socket works again once the link is up.
"""

from __future__ import annotations

import errno
import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import can

__all__ = ["GONE_ERRNOS", "BusLostError", "ReopeningBus", "close_bus", "is_gone"]

log = logging.getLogger(__name__)

GONE_ERRNOS = frozenset(
    {errno.ENODEV, errno.ENXIO, errno.EPIPE, errno.ECONNRESET, errno.ENOTCONN, errno.EBADF}
)


class BusLostError(can.CanOperationError):
    """A frame not sent because the bus is lost and not reopened yet."""


def is_gone(exc: BaseException) -> bool:
    """Does this error say that the device or the connection under the bus is gone?"""
    seen: set[int] = set()
    current: BaseException | None = exc
    while current is not None and id(current) not in seen:  # CanError wraps the OSError
        seen.add(id(current))
        if isinstance(current, OSError) and current.errno in GONE_ERRNOS:
            return True
        code = getattr(current, "error_code", None)
        if isinstance(code, int) and code in GONE_ERRNOS:
            return True
        current = current.__cause__ or current.__context__
    return False


def close_bus(bus: can.BusABC) -> str | None:
    """Shut ``bus`` down; if its device or connection is already gone, say why, not raise.

    A bus whose interface failed to shut down is still marked as shut down, so that python-can
    does not try again when the object is collected ("... was not properly shut down").
    Returns None on a clean shutdown, else the error's text.
    """
    try:
        bus.shutdown()
    except Exception as exc:  # any interface's error: the bus is being given up either way
        can.BusABC.shutdown(bus)
        return f"{type(exc).__name__}: {exc}"
    return None


class ReopeningBus(can.BusABC):
    """A bus that reopens itself when lost (see the module's docstring)."""

    def __init__(
        self,
        open_bus: Callable[[], can.BusABC],
        *,
        lost_after_s: float = 0.5,
        backoff_s: tuple[float, float] = (0.1, 1.0),
        on_lost: Callable[[str], None] | None = None,
        on_back: Callable[[float, int], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
        **kwargs: Any,
    ) -> None:
        if not 0 < backoff_s[0] <= backoff_s[1]:
            raise ValueError(f"backoff_s={backoff_s}: need 0 < first <= longest")
        if lost_after_s < 0:
            raise ValueError(f"lost_after_s={lost_after_s} must not be negative")
        self._open_bus = open_bus
        self._lost_after_s = lost_after_s
        self._backoff_s = backoff_s
        self.on_lost = on_lost  # settable later: the service that logs it needs the bus first
        self.on_back = on_back
        self._clock = clock
        self._lock = threading.Lock()  # the inner bus: swapped on loss and return, used by send
        self._reopen_lock = threading.Lock()
        self._inner: can.BusABC | None = open_bus()  # the first open's error is the caller's
        self._failing_since: float | None = None
        self._lost_at: float | None = None
        self._next_try = 0.0
        self._delay = backoff_s[0]
        self._attempts = 0
        self._filters: can.typechecking.CanFilters | None = None
        self.losses = 0
        self.shutdown_problem: str | None = None
        super().__init__(channel=self._inner.channel_info, **kwargs)
        self.channel_info = self._inner.channel_info

    @property
    def lost(self) -> bool:
        return self._lost_at is not None

    # --- python-can's bus interface -------------------------------------------------------

    def _apply_filters(self, filters: can.typechecking.CanFilters | None) -> None:
        self._filters = filters
        with self._lock:
            if self._inner is not None:
                self._inner.set_filters(filters)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The inner bus's next frame (filtered by it); None while lost or reopening.

        Straight to the inner bus, without a second round of python-can's receive loop and
        software filters: on every frame of a busy bus that costs a slow machine its margin.
        Receive errors of any interface come up as :class:`can.CanError`.
        """
        if self._lost_at is not None:
            self._reopen_when_due(0.1 if timeout is None else timeout)
            return None
        inner = self._inner
        if inner is None:  # lost by a send in another thread meanwhile
            return None
        try:
            msg = inner.recv(timeout)
        except Exception as exc:
            self._receive_failed(exc)
            if isinstance(exc, can.CanError):
                raise
            raise can.CanOperationError(f"{type(exc).__name__}: {exc}") from exc
        self._failing_since = None
        return msg

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.recv(timeout), True

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._lost_at is not None:
            self._try_reopen()
        with self._lock:
            inner = self._inner
            if inner is None:
                raise BusLostError("bus lost: reopening")
            try:
                inner.send(msg, timeout)
                return
            except Exception as exc:
                failure = exc
                lost = is_gone(exc) and self._declare_lost_locked()
        if lost:
            self._tell_lost(failure)
        if isinstance(failure, can.CanError):
            raise failure
        raise can.CanOperationError(f"{type(failure).__name__}: {failure}") from failure

    def shutdown(self) -> None:
        """Close the bus beneath; what went wrong, if anything, is left in
        :attr:`shutdown_problem` (the bus was lost, or its interface failed to close)."""
        with self._lock:
            inner, self._inner = self._inner, None
        if inner is not None:
            self.shutdown_problem = close_bus(inner)
        elif self._lost_at is not None:
            self.shutdown_problem = "lost and not reopened"
        super().shutdown()

    # --- loss and return -----------------------------------------------------------------

    def _receive_failed(self, exc: Exception) -> None:
        now = self._clock()
        if self._failing_since is None:
            self._failing_since = now
        if is_gone(exc) or now - self._failing_since >= self._lost_after_s:
            with self._lock:
                lost = self._declare_lost_locked()
            if lost:
                self._tell_lost(exc)

    def _declare_lost_locked(self) -> bool:
        """Give the inner bus up (with ``_lock`` held); False if that was done already."""
        if self._inner is None:
            return False
        inner, self._inner = self._inner, None
        self._lost_at = self._next_try = self._clock()
        self._delay = self._backoff_s[0]
        self._attempts = 0
        self.losses += 1
        problem = close_bus(inner)
        log.debug("lost bus closed: %s", problem or "cleanly")
        return True

    def _tell_lost(self, exc: BaseException) -> None:
        # Outside ``_lock``: the callback may take its caller's locks, held around send().
        if self.on_lost is not None:
            self.on_lost(f"{type(exc).__name__}: {exc}")

    def _reopen_when_due(self, timeout: float) -> None:
        wait = self._next_try - self._clock()
        if wait > 0:
            time.sleep(min(wait, timeout))
        else:
            self._try_reopen()

    def _try_reopen(self) -> None:
        """One attempt to open the bus anew, if its back-off has passed and none is under way."""
        if self._clock() < self._next_try or not self._reopen_lock.acquire(blocking=False):
            return
        try:
            if self._lost_at is None or self._clock() < self._next_try:
                return
            self._attempts += 1
            try:
                bus = self._open_bus()
            except Exception as exc:  # the interface is not back yet, whatever it says
                log.debug("reopen attempt %d failed: %s", self._attempts, exc)
                self._next_try = self._clock() + self._delay
                self._delay = min(2 * self._delay, self._backoff_s[1])
                return
            try:
                bus.set_filters(self._filters)
            except (can.CanError, NotImplementedError) as exc:
                log.debug("filters not set on the reopened bus: %s", exc)
            lost_at = self._lost_at
            with self._lock:
                self._inner = bus
                self._lost_at = None
                self._failing_since = None
        finally:
            self._reopen_lock.release()
        if self.on_back is not None:
            self.on_back(self._clock() - lost_at, self._attempts)
