"""A replaying ECU for the scan-tool tests, and the client's wire behaviour against it.

``ReplayEcu`` answers the requests of a recording with the recorded CAN frames, byte for
byte, as the recorded vehicles did: a single frame at once, a first frame, then (after the
tester's flow control) the consecutive frames; interleaved answers of two ECUs replay in
their recorded order. Frames that the public recordings show shorter than 8 bytes (ELM327
output drops the padding) are padded with 0x00 on the wire.

Recordings used (public traces of real vehicles):
- ``7E8 04 43 01 01 28 AA AA AA``: one confirmed DTC, P0128, 0xAA padding (the project's
  OBD reference);
- a VW: ``0100`` -> ``41 00 BE 3E A8 13``, ``0120`` -> ``41 20 80 05 B0 11``, ``0140`` ->
  ``41 40 FE D0 84 00``, ``0902`` -> VIN WVWAA7AJ1CW290753 over a first frame and two
  consecutive frames;
- a 2018 Jaguar: ``0100`` -> ``41 00 BF FE B9 93`` and ``090A`` answered by the engine
  (0x7E8, "ECM-EngineControl") and the transmission (0x7E9, "TCM-TransmisCtrl"), their
  multi-frame answers interleaved on the bus;
- the ELM327-emulator project's "car" scenario, captured from a real car: ``41 00 BE 3F A8
  13``, monitor status, live values, ``43 00``, mode 02 refused (``7F 02 12``), and mode 06
  with the EGR monitor bank 1 (``46 31 BD 17 07 47 00 63 FF FF``) and catalyst, O2 sensor and
  misfire monitors, multi-frame answers with 0x00 padding.
"""

from __future__ import annotations

import queue
import threading
import time
import uuid
from collections.abc import Iterator, Mapping, Sequence

import can
import pytest

from scantool.client import ObdClient

FUNCTIONAL_ID = 0x7DF


def frame(line: str) -> can.Message:
    """``"7E8 04 43 01 01 28 AA AA AA"`` as an 8-byte CAN frame."""
    head, *data = line.split()
    payload = bytes(int(b, 16) for b in data).ljust(8, b"\x00")
    return can.Message(arbitration_id=int(head, 16), data=payload, is_extended_id=False)


class ReplayEcu:
    """Answer recorded requests (single-frame payloads) with recorded frames on a bus.

    ``script`` maps a request payload (``bytes.fromhex("0902")``) to the recorded answer
    lines. A physical request to 0x7E0 + k replays only the lines of 0x7E8 + k. A line
    ``+0.3`` is a pause of 0.3 s (for timing tests, not from a recording).
    """

    def __init__(self, channel: str, script: Mapping[bytes, Sequence[str]]) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.script = {
            k: [float(line) if line.startswith("+") else frame(line) for line in v]
            for k, v in script.items()
        }
        self.requests: list[can.Message] = []
        self.flow_controls: list[can.Message] = []
        self.errors: list[str] = []
        self._deferred: list[can.Message] = []
        self._unused_fc: list[can.Message] = []
        self._inbox: queue.Queue[can.Message] = queue.Queue()
        self._stop = threading.Event()
        self._notifier = can.Notifier(self.bus, [self._inbox.put], timeout=0.02)
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self._notifier.stop()
        self.bus.shutdown()

    def _next(self, timeout: float) -> can.Message | None:
        if self._deferred:
            return self._deferred.pop(0)
        try:
            return self._inbox.get(timeout=timeout)
        except queue.Empty:
            return None

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self._next(0.02)
            if msg is None or not msg.data:
                continue
            if msg.data[0] >> 4 == 0x3:
                self.flow_controls.append(msg)
                continue
            is_request_id = (
                msg.arbitration_id == FUNCTIONAL_ID or 0x7E0 <= msg.arbitration_id <= 0x7E7
            )
            if not is_request_id or msg.data[0] >> 4 != 0:
                continue
            self.requests.append(msg)
            payload = bytes(msg.data[1 : 1 + (msg.data[0] & 0x0F)])
            frames = self.script.get(payload, [])
            if msg.arbitration_id != FUNCTIONAL_ID:
                ecu = msg.arbitration_id + 8
                frames = [f for f in frames if isinstance(f, float) or f.arbitration_id == ecu]
            self._replay(frames)

    def _replay(self, frames: list[can.Message | float]) -> None:
        self._unused_fc.clear()
        waiting_fc: set[int] = set()
        for msg in frames:
            if isinstance(msg, float):
                time.sleep(msg)
                continue
            ecu = msg.arbitration_id
            if msg.data[0] >> 4 == 0x2 and ecu in waiting_fc:
                if not self._await_flow_control(ecu):
                    self.errors.append(f"no flow control for 0x{ecu:03X}")
                    return
                waiting_fc.discard(ecu)
            self.bus.send(msg)
            if msg.data[0] >> 4 == 0x1:
                waiting_fc.add(ecu)

    def _await_flow_control(self, ecu: int, timeout: float = 1.0) -> bool:
        """Wait for a flow control on the ECU's physical request ID or on 0x7DF (one that
        arrived while the replay waited for another ECU's counts too)."""
        deadline = time.monotonic() + timeout
        while True:
            for i, fc in enumerate(self._unused_fc):
                if fc.arbitration_id in (ecu - 8, FUNCTIONAL_ID):
                    del self._unused_fc[i]
                    return True
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            try:
                msg = self._inbox.get(timeout=left)
            except queue.Empty:
                return False
            if msg.data[:1] and msg.data[0] >> 4 == 0x3:
                self.flow_controls.append(msg)
                self._unused_fc.append(msg)
            else:
                self._deferred.append(msg)


VW = {
    bytes.fromhex("0100"): ["7E8 06 41 00 BE 3E A8 13"],
    bytes.fromhex("0120"): ["7E8 06 41 20 80 05 B0 11"],
    bytes.fromhex("0140"): ["7E8 06 41 40 FE D0 84 00"],
    bytes.fromhex("0902"): [
        "7E8 10 14 49 02 01 57 56 57",
        "7E8 21 41 41 37 41 4A 31 43",
        "7E8 22 57 32 39 30 37 35 33",
    ],
    bytes.fromhex("03"): ["7E8 04 43 01 01 28 AA AA AA"],
}

JAGUAR = {
    bytes.fromhex("0100"): ["7E8 06 41 00 BF FE B9 93"],
    bytes.fromhex("090A"): [
        "7E8 10 17 49 0A 01 45 43 4D",
        "7E9 10 17 49 0A 01 54 43 4D",
        "7E8 21 00 2D 45 6E 67 69 6E",
        "7E8 22 65 43 6F 6E 74 72 6F",
        "7E9 21 00 2D 54 72 61 6E 73",
        "7E8 23 6C 00 00 00 00 00 00",
        "7E9 22 6D 69 73 43 74 72 6C",
        "7E9 23 00 00 00 00 00 00 00",
    ],
}

# The ELM327-emulator project's "car" scenario, answers captured from a real car's engine
# ECU (first recorded value of each request).
CAR = {
    bytes.fromhex("0100"): ["7E8 06 41 00 BE 3F A8 13"],
    bytes.fromhex("0101"): ["7E8 06 41 01 00 07 A1 00"],
    bytes.fromhex("010B"): ["7E8 03 41 0B 26"],
    bytes.fromhex("010C"): ["7E8 04 41 0C 14 5F"],
    bytes.fromhex("010F"): ["7E8 03 41 0F 39"],
    bytes.fromhex("0111"): ["7E8 03 41 11 2B"],
    bytes.fromhex("03"): ["7E8 02 43 00"],
    bytes.fromhex("07"): ["7E8 02 47 00"],
    bytes.fromhex("020200"): ["7E8 03 7F 02 12"],
    bytes.fromhex("0600"): ["7E8 06 46 00 C0 00 00 01"],
    bytes.fromhex("0601"): [
        "7E8 10 13 46 01 8E 0B 02 27",
        "7E8 21 00 A9 4D BA 01 91 8D",
        "7E8 22 01 9D 00 B4 02 2F 00",
    ],
    bytes.fromhex("0620"): ["7E8 06 46 20 80 00 80 01"],
    bytes.fromhex("0621"): ["7E8 10 0A 46 21 A9 86 02 E5", "7E8 21 02 D0 7F FF 00 00 00"],
    bytes.fromhex("0631"): ["7E8 10 0A 46 31 BD 17 07 47", "7E8 21 00 63 FF FF 00 00 00"],
    bytes.fromhex("0640"): ["7E8 06 46 40 00 00 00 01"],
    bytes.fromhex("0660"): ["7E8 06 46 60 00 00 00 01"],
    bytes.fromhex("0680"): ["7E8 06 46 80 00 00 00 01"],
    bytes.fromhex("06A0"): ["7E8 06 46 A0 F8 00 00 00"],
    bytes.fromhex("06A1"): [
        "7E8 10 13 46 A1 0B 24 00 00",
        "7E8 21 00 00 FF FF A1 0C 24",
        "7E8 22 00 00 00 00 FF FF 00",
    ],
}


@pytest.fixture(name="channel")
def channel_fixture() -> str:
    return f"scantool-{uuid.uuid4().hex[:8]}"


@pytest.fixture(name="replay")
def replay_fixture(channel: str) -> Iterator[type[ReplayEcu]]:
    started: list[ReplayEcu] = []

    def make(script: Mapping[bytes, Sequence[str]]) -> ReplayEcu:
        ecu = ReplayEcu(channel, script)
        started.append(ecu)
        return ecu

    yield make  # type: ignore[misc]
    for ecu in started:
        ecu.close()


@pytest.fixture
def client(channel: str) -> Iterator[ObdClient]:
    bus = can.Bus(interface="virtual", channel=channel)
    with ObdClient(bus, timeout=0.2) as obd:
        yield obd
    bus.shutdown()


def test_single_frame_answer_with_aa_padding(replay, client: ObdClient) -> None:
    ecu = replay(VW)
    answers = client.request(b"\x03")
    assert [(a.ecu_id, a.payload.hex()) for a in answers] == [(0x7E8, "43010128")]
    request = ecu.requests[-1]
    assert request.arbitration_id == 0x7DF
    assert len(request.data) == 8 and bytes(request.data[:2]) == b"\x01\x03"


def test_vin_over_first_and_consecutive_frames_flow_control_on_7e0(replay, client) -> None:
    ecu = replay(VW)
    answers = client.request(b"\x09\x02")
    assert len(answers) == 1
    assert answers[0].payload[3:].decode() == "WVWAA7AJ1CW290753"
    fc = ecu.flow_controls[-1]
    # Real scan tools: flow control on the physical ID, padded to 8 bytes.
    assert fc.arbitration_id == 0x7E0
    assert len(fc.data) == 8 and fc.data[0] == 0x30


def test_two_ecus_interleaved_multi_frame_answers_both_kept(replay, client) -> None:
    replay(JAGUAR)
    answers = client.request(b"\x09\x0a")
    by_ecu = {a.ecu_id: a.payload for a in answers}
    assert sorted(by_ecu) == [0x7E8, 0x7E9]
    assert by_ecu[0x7E8][3:].replace(b"\x00", b"") == b"ECM-EngineControl"
    assert by_ecu[0x7E9][3:].replace(b"\x00", b"") == b"TCM-TransmisCtrl"


def test_physical_request_goes_to_one_ecu(replay, client) -> None:
    ecu = replay(JAGUAR)
    answers = client.request(b"\x09\x0a", ecu=0x7E9)
    assert [a.ecu_id for a in answers] == [0x7E9]
    assert ecu.requests[-1].arbitration_id == 0x7E1


def test_no_answer_is_empty_after_the_window(replay, client) -> None:
    replay(VW)
    start = time.monotonic()
    assert client.request(b"\x01\x0c") == []
    assert time.monotonic() - start >= client.timeout


def test_response_pending_extends_the_window(replay, client) -> None:
    # NRC 0x78, then the answer well after the 0.2 s window (synthetic timing, not recorded).
    replay({b"\x01\x0c": ["7E8 03 7F 01 78", "+0.5", "7E8 04 41 0C 1A F8"]})
    start = time.monotonic()
    answers = client.request(b"\x01\x0c", ecu=0x7E8)
    assert [a.payload.hex() for a in answers] == ["410c1af8"]
    assert time.monotonic() - start >= 0.5


def test_multi_frame_answer_started_in_the_window_is_completed(replay, client) -> None:
    # The first frame comes in time, the consecutive frames after the window has closed.
    replay(
        {
            b"\x09\x02": [
                "7E8 10 14 49 02 01 57 56 57",
                "+0.4",
                "7E8 21 41 41 37 41 4A 31 43",
                "7E8 22 57 32 39 30 37 35 33",
            ]
        }
    )
    (answer,) = client.request(b"\x09\x02")
    assert answer.payload[3:].decode() == "WVWAA7AJ1CW290753"


def test_late_answer_is_not_taken_for_the_next_request(replay, client) -> None:
    replay({b"\x01\x0c": ["+0.35", "7E8 04 41 0C 1A F8"], b"\x01\x0b": ["7E8 03 41 0B 26"]})
    assert client.request(b"\x01\x0c", ecu=0x7E8) == []
    time.sleep(0.25)  # the late 41 0C arrives now
    assert [a.payload.hex() for a in client.request(b"\x01\x0b", ecu=0x7E8)] == ["410b26"]


def test_late_answer_inside_the_next_window_is_dropped(replay, client) -> None:
    """The late 41 0C arrives while the client waits for 01 0B's answer: it is not 01 0B's."""
    replay({b"\x01\x0c": ["+0.3", "7E8 04 41 0C 1A F8"], b"\x01\x0b": ["7E8 03 41 0B 26"]})
    assert client.request(b"\x01\x0c", ecu=0x7E8) == []  # 0.2 s window: nothing yet
    answers = client.request(b"\x01\x0b", ecu=0x7E8, timeout=0.5)
    assert [a.payload.hex() for a in answers] == ["410b26"]
    assert client.late_answers == 1
