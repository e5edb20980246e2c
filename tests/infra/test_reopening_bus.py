"""infra/reopening_bus.py on real buses: a python-can-remote hub stopped and started again.

The hub is python-can-remote's server as an OS process on 127.0.0.1 (the bus of the Docker
stack's hub profile); the peer that checks traffic is a remote bus of its own.
"""

from __future__ import annotations

import errno
import gc
import logging
import time

import can
import pytest

from infra.reopening_bus import BusLostError, ReopeningBus, close_bus, is_gone
from tests.e2e.support import ProcessGroup, start_hub, wait_for

REQUEST_ID = 0x7E0


def _remote(channel: str, **kwargs) -> can.BusABC:
    return can.Bus(interface="remote", channel=channel, **kwargs)


def _frame(frame_id: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=frame_id, data=data, is_extended_id=False)


def _hub_port(channel: str) -> int:
    return int(channel.rstrip("/").rsplit(":", 1)[1])


@pytest.mark.parametrize(
    ("error", "gone"),
    [
        (OSError(errno.ENODEV, "No such device"), True),  # interface deleted, adapter unplugged
        (can.CanOperationError("Failed to transmit", error_code=errno.ENXIO), True),
        (BrokenPipeError(errno.EPIPE, "Broken pipe"), True),  # a hub's closed connection
        (OSError(errno.ENETDOWN, "Network is down"), False),  # link down: the socket lives on
        (can.CanOperationError("Transmit buffer full", error_code=errno.ENOBUFS), False),
    ],
)
def test_which_errors_mean_the_bus_is_gone(error, gone):
    assert is_gone(error) is gone
    wrapped = can.CanOperationError("wrapped")
    wrapped.__cause__ = error
    assert is_gone(wrapped) is gone


def test_close_bus_when_the_hub_is_already_gone(processes: ProcessGroup, caplog):
    bus_config = start_hub(processes)
    bus = _remote(bus_config.channel)
    processes.processes[0].stop()
    problem = close_bus(bus)
    assert problem is not None and "OSError" in problem
    with caplog.at_level(logging.WARNING, logger="can"):
        del bus
        gc.collect()
    assert "not properly shut down" not in caplog.text


def test_a_restarted_hub_is_reopened_and_said_once(processes: ProcessGroup):
    bus_config = start_hub(processes)
    channel = bus_config.channel
    lost: list[str] = []
    back: list[tuple[float, int]] = []
    bus = ReopeningBus(
        lambda: _remote(channel),
        on_lost=lost.append,
        on_back=lambda downtime_s, attempts: back.append((downtime_s, attempts)),
    )
    bus.set_filters([{"can_id": REQUEST_ID, "can_mask": 0x7FF, "extended": False}])
    try:
        processes.processes[0].stop()

        def lost_yet() -> bool | None:
            try:
                bus.recv(0.05)
            except can.CanError:
                pass  # receive errors come up until the loss is declared
            except Exception as exc:
                raise AssertionError(f"receive error not as a CanError: {exc!r}") from exc
            return True if bus.lost else None

        wait_for("the bus to be declared lost", lost_yet, timeout_s=10, every_s=0)
        with pytest.raises(BusLostError):
            bus.send(_frame(0x123, b"\x01"))
        assert bus.recv(0.2) is None
        time.sleep(1.0)  # down for a while: several reopen attempts fail
        assert back == []

        start_hub(processes, _hub_port(channel))
        peer = _remote(channel)
        try:
            deadline = time.monotonic() + 10
            received = None
            while received is None and time.monotonic() < deadline:
                peer.send(_frame(REQUEST_ID, b"\x02"))
                received = bus.recv(0.05)
            assert received is not None, "no frame after the hub came back"
            assert received.arbitration_id == REQUEST_ID
            bus.send(_frame(0x7E8, b"\x06\x41\x00"))
            answer = peer.recv(2.0)
            while answer is not None and answer.arbitration_id != 0x7E8:
                answer = peer.recv(2.0)
            assert answer is not None and bytes(answer.data) == b"\x06\x41\x00"
        finally:
            peer.shutdown()
        assert len(lost) == 1 and "WebsocketClosed" in lost[0]
        assert len(back) == 1 and back[0][0] > 1.0 and back[0][1] >= 2
        assert bus.losses == 1 and not bus.lost
    finally:
        bus.shutdown()
    assert bus.shutdown_problem is None


def test_shutdown_while_lost_says_so(processes: ProcessGroup):
    bus_config = start_hub(processes)
    bus = ReopeningBus(lambda: _remote(bus_config.channel), lost_after_s=0)
    processes.processes[0].stop()
    with pytest.raises(can.CanError):
        bus.recv(0.1)
    assert bus.lost
    bus.shutdown()
    assert bus.shutdown_problem == "lost and not reopened"


def test_bad_back_off_is_refused():
    with pytest.raises(ValueError, match="backoff_s"):
        ReopeningBus(lambda: can.Bus(interface="virtual", channel="x"), backoff_s=(1.0, 0.5))
