"""The ELM327's OBD requests on a real bus, through the scan tool's ISO-TP client.

:class:`BusSender` is the ``send`` callable of :class:`scantool.elm327.interpreter.Elm327`.
Besides the client's reassembled answers it keeps the CAN frames that carried them (a
listener on the client's notifier), so that with headers on the chip's output shows the
frames as the ECUs sent them, padding included.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence

import can

from scantool.client import RESPONSE_IDS, BusWriteError, EcuAnswer, ObdClient
from scantool.elm327.frames import frame_count, frames_of_answer
from scantool.elm327.interpreter import ObdRequest, Reply

__all__ = ["BusSender"]


class _ResponseFrames(can.Listener):
    """The data fields of the frames on 0x7E8-0x7EF since the last :meth:`take`."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._frames: dict[int, list[bytes]] = {}

    def on_message_received(self, msg: can.Message) -> None:
        if msg.is_extended_id or msg.arbitration_id not in RESPONSE_IDS:
            return
        with self._lock:
            self._frames.setdefault(msg.arbitration_id, []).append(bytes(msg.data))

    def take(self) -> dict[int, list[bytes]]:
        with self._lock:
            frames, self._frames = self._frames, {}
        return frames


class BusSender:
    """Sends an ELM327's request with the scan tool's client on ``bus`` and returns every
    ECU's :class:`Reply`; :meth:`close` stops the client (the bus stays open)."""

    def __init__(self, bus: can.BusABC) -> None:
        self._seen = _ResponseFrames()
        # The frame listener comes before the client's ISO-TP stacks on the notifier, so
        # that it holds an answer's last frame by the time the stack completes the answer.
        self._notifier = can.Notifier(bus, [self._seen], timeout=0.05)
        self._client = ObdClient(bus, notifier=self._notifier).start()
        self._lock = threading.Lock()  # one request at a time, so the frames are its own
        self.bus_name = self._client.bus_name

    def _check_receiving(self) -> None:
        """A bus that failed for good (a remote hub gone, an interface unplugged) stops the
        notifier's thread: say so (``CAN ERROR``) rather than wait for answers that cannot
        come (``NO DATA``)."""
        error = self._notifier.exception
        readers = getattr(self._notifier, "_readers", [])
        alive = any(isinstance(t, threading.Thread) and t.is_alive() for t in readers)
        if error is not None and not alive:
            raise BusWriteError(f"the bus {self.bus_name} stopped receiving: {error}")

    def close(self) -> None:
        self._client.stop()
        self._notifier.stop()

    def __call__(self, request: ObdRequest) -> Sequence[Reply]:
        wanted = request.wanted_frames

        def enough(answers: list[EcuAnswer]) -> bool:
            return (
                wanted is not None and sum(frame_count(len(a.payload)) for a in answers) >= wanted
            )

        self._check_receiving()
        with self._lock:
            self._seen.take()
            answers = self._client.request(
                request.payload, request.ecu, timeout=request.timeout_s, enough=enough
            )
            seen = self._seen.take()
        return [
            Reply(a.ecu_id, a.payload, tuple(frames_of_answer(a.payload, seen.get(a.ecu_id, []))))
            for a in answers
        ]
