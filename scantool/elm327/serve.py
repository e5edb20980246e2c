"""The virtual ELM327's ports: a pseudo-terminal (as a USB adapter's /dev/ttyUSB0) and a TCP
port (as a WiFi adapter's, 35000). Thin: bytes are moved between the port and an
:class:`~scantool.elm327.interpreter.Elm327` session, nothing else.
"""

from __future__ import annotations

import logging
import os
import select
import socketserver
import threading
import tty
from collections.abc import Callable
from pathlib import Path

from scantool.elm327.interpreter import Elm327

__all__ = ["DEFAULT_TCP_PORT", "PtyPort", "TcpPort"]

log = logging.getLogger(__name__)

DEFAULT_TCP_PORT = 35000
"""The port WiFi ELM327 adapters listen on."""
READ_SIZE = 1024
POLL_S = 0.1

SessionFactory = Callable[[], Elm327]


class PtyPort:
    """A pseudo-terminal whose far end (:attr:`path`) a client opens as a serial port.

    One chip session for the port's life, as a USB adapter keeps its settings while clients
    come and go. ``link``: also reachable as that path (a symlink), e.g. ``/tmp/elm327``.
    """

    def __init__(self, session: Elm327, link: Path | None = None) -> None:
        self._session = session
        if link is not None and (link.exists() or link.is_symlink()) and not link.is_symlink():
            raise FileExistsError(f"{link} exists and is not a symlink: not replaced")
        self._master, self._slave = os.openpty()
        # Raw, so that the terminal neither echoes what the chip prints back into its input
        # nor turns its carriage returns into line feeds.
        tty.setraw(self._slave)
        self.path = os.ttyname(self._slave)
        self.link = link
        if link is not None:
            try:
                link.unlink(missing_ok=True)  # a symlink left by an earlier run
                link.symlink_to(self.path)
            except OSError:
                os.close(self._slave)
                os.close(self._master)
                raise
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="elm327-pty", daemon=True)

    def start(self) -> PtyPort:
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self._master], [], [], POLL_S)
            if not ready:
                continue
            try:
                data = os.read(self._master, READ_SIZE)
            except OSError as exc:  # the far end went away for good
                log.info("pty %s: %s", self.path, exc)
                return
            reply = self._session.receive(data)
            if reply:
                os.write(self._master, reply)

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()
        if self.link is not None and self.link.is_symlink():
            self.link.unlink()
        os.close(self._slave)
        os.close(self._master)


class _Handler(socketserver.BaseRequestHandler):
    server: _Server

    def handle(self) -> None:
        session = self.server.new_session()
        log.info("tcp client %s connected", self.client_address)
        self.request.settimeout(POLL_S)  # to notice stop() while the client is silent
        while not self.server.stopping.is_set():
            try:
                data = self.request.recv(READ_SIZE)
            except TimeoutError:
                continue
            except OSError:
                break
            if not data:
                break
            reply = session.receive(data)
            if reply:
                self.request.sendall(reply)
        log.info("tcp client %s gone", self.client_address)


class _Server(socketserver.ThreadingTCPServer):
    allow_reuse_address = True
    daemon_threads = True

    def __init__(self, address: tuple[str, int], new_session: SessionFactory) -> None:
        self.new_session = new_session
        self.stopping = threading.Event()
        super().__init__(address, _Handler)


class TcpPort:
    """A TCP port; each connection is a fresh chip session, as a WiFi adapter resets when
    its client connects. ``port`` 0 takes a free one (see :attr:`address`)."""

    def __init__(self, new_session: SessionFactory, host: str, port: int) -> None:
        self._server = _Server((host, port), new_session)
        self.address: tuple[str, int] = self._server.server_address[:2]  # type: ignore[assignment]
        self._thread = threading.Thread(
            target=self._server.serve_forever, kwargs={"poll_interval": POLL_S}, daemon=True
        )

    def start(self) -> TcpPort:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._server.stopping.set()
        self._server.shutdown()
        self._server.server_close()

    @property
    def url(self) -> str:
        """The pyserial URL a client opens (python-OBD: ``obd.OBD("socket://...")``)."""
        host, port = self.address
        if ":" in host:
            host = f"[{host}]"
        return f"socket://{host}:{port}"
