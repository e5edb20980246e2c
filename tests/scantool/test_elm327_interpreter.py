"""The ELM327 interpreter on its own: AT commands, request parsing and the chip's formatting.

The interpreter is pure; its ``send`` here answers from frames recorded on real vehicles
(the ELM327/ELM329 data sheets' examples: a 0100 answer, a VIN over a first frame and two
consecutive frames, two ECUs answering 0904 at once) and records what it was asked.
python-OBD's own parser reads the output back where python-OBD would.
"""

from __future__ import annotations

from collections.abc import Sequence

import pytest
from obd.protocols import ISO_15765_4_11bit_500k

from scantool.client import BusWriteError
from scantool.elm327.frames import frame_count, frames_of_answer, reassemble, segment
from scantool.elm327.interpreter import TIMEOUT_STEP_S, Elm327, ObdRequest, Reply

RECORDED = {
    bytes.fromhex("0100"): [(0x7E8, ["06 41 00 BE 3F B8 13 00"])],
    bytes.fromhex("0902"): [
        (
            0x7E8,
            [
                "10 14 49 02 01 31 44 34",
                "21 47 50 30 30 52 35 35",
                "22 42 31 32 33 34 35 36",
            ],
        )
    ],
    bytes.fromhex("0904"): [
        (
            0x7E8,
            [
                "10 13 49 04 01 35 36 30",
                "21 32 38 39 34 39 41 43",
                "22 00 00 00 00 00 00 31",
            ],
        ),
        (
            0x7E9,
            [
                "10 13 49 04 01 35 36 30",
                "21 32 38 39 35 34 41 43",
                "22 00 00 00 00 00 00 00",
            ],
        ),
    ],
    bytes.fromhex("03"): [(0x7E8, ["04 43 01 01 28 AA AA AA"])],
}


class Recorded:
    """Answers a request with the recorded frames; remembers the requests."""

    def __init__(self, fail: bool = False) -> None:
        self.requests: list[ObdRequest] = []
        self.fail = fail

    def __call__(self, request: ObdRequest) -> Sequence[Reply]:
        self.requests.append(request)
        if self.fail:
            raise BusWriteError("bus off")
        replies = []
        for ecu_id, lines in RECORDED.get(request.payload, []):
            frames = tuple(bytes.fromhex(line) for line in lines)
            payload = reassemble(frames)
            assert payload is not None
            replies.append(Reply(ecu_id, payload, frames))
        return replies


def chip(*commands: str, send: Recorded | None = None) -> tuple[Elm327, list[str]]:
    elm = Elm327(send or Recorded())
    return elm, [elm.receive(c.encode() + b"\r").decode() for c in commands]


def test_reset_echo_and_prompt() -> None:
    _, out = chip("ATZ", "ATE0", "ATI", "AT@1", "ATRV")
    assert out[0] == "ATZ\r\r\rELM327 v1.5\r\r>"
    assert out[1] == "ATE0\rOK\r\r>"  # AT E0 is itself echoed
    assert out[2] == "ELM327 v1.5\r\r>"
    assert out[3] == "airpath-fdi virtual ELM327\r\r>"
    assert out[4] == "12.0V\r\r>"


def test_linefeeds_spaces_case_and_backspace() -> None:
    elm, out = chip("ATE0", "at l1", "a t d p n")
    assert out[1] == "OK\r\n\r\n>"
    assert out[2] == "A0\r\n\r\n>"
    assert elm.receive(b"ATIX\x08\r") == b"ELM327 v1.5\r\n\r\n>"


def test_unknown_commands_and_bad_requests_are_question_marks() -> None:
    send = Recorded()
    _, out = chip("ATE0", "ATXYZ", "01 0G", "01 02 03 04 05 06 07 08", "\x7f\x7f", send=send)
    assert out[1:] == ["?\r\r>"] * 4
    assert send.requests == []


def test_searching_then_protocol_6() -> None:
    _, out = chip("ATE0", "ATSP0", "ATDP", "0100", "ATDPN", "ATDP", "0100")
    assert out[2] == "AUTO\r\r>"
    assert out[3] == "SEARCHING...\r41 00 BE 3F B8 13\r\r>"
    assert out[4] == "A6\r\r>"
    assert out[5] == "AUTO, ISO 15765-4 (CAN 11/500)\r\r>"
    assert out[6] == "41 00 BE 3F B8 13\r\r>"  # searched once


def test_python_obd_reads_the_output_as_protocol_6() -> None:
    _, out = chip("ATE0", "ATH1", "ATTP6", "0100", "ATDPN")
    assert out[3] == "7E8 06 41 00 BE 3F B8 13 00\r\r>"  # the data sheet's example
    assert out[4] == "6\r\r>"
    lines = [line for line in out[3].rstrip(">").split("\r") if line]
    protocol = ISO_15765_4_11bit_500k(lines)
    (message,) = protocol(lines)
    assert bytes(message.data) == bytes.fromhex("4100BE3FB813")


def test_other_protocols_cannot_connect() -> None:
    send = Recorded()
    _, out = chip("ATE0", "ATSP8", "0100", "ATDP", send=send)
    assert out[2] == "UNABLE TO CONNECT\r\r>"
    assert out[3] == "ISO 15765-4 (CAN 11/250)\r\r>"
    assert send.requests == []


def test_no_data_unable_to_connect_and_can_error() -> None:
    _, out = chip("ATE0", "0105", "ATTP6", "0105")
    assert out[1] == "SEARCHING...\rUNABLE TO CONNECT\r\r>"
    assert out[3] == "NO DATA\r\r>"
    _, out = chip("ATE0", "ATTP6", "0100", send=Recorded(fail=True))
    assert out[2] == "CAN ERROR\r\r>"


def test_multi_frame_headers_off_as_the_chip_prints_it() -> None:
    _, out = chip("ATE0", "ATTP6", "0902", "ATS0", "0902")
    assert out[2] == (
        "014\r0: 49 02 01 31 44 34\r1: 47 50 30 30 52 35 35\r2: 42 31 32 33 34 35 36\r\r>"
    )
    assert out[4] == "014\r0:490201314434\r1:47503030523535\r2:42313233343536\r\r>"


def test_two_ecus_with_headers_read_back_by_python_obd() -> None:
    _, out = chip("ATE0", "ATH1", "ATTP6", "0904")
    lines = [line for line in out[3].rstrip(">").split("\r") if line]
    assert lines == [
        "7E8 10 13 49 04 01 35 36 30",
        "7E8 21 32 38 39 34 39 41 43",
        "7E8 22 00 00 00 00 00 00 31",
        "7E9 10 13 49 04 01 35 36 30",
        "7E9 21 32 38 39 35 34 41 43",
        "7E9 22 00 00 00 00 00 00 00",
    ]
    messages = ISO_15765_4_11bit_500k(lines)(lines)
    assert [bytes(m.data)[3:11] for m in messages] == [b"56028949", b"56028954"]


def test_headers_dlc_and_raw_frames_without_auto_formatting() -> None:
    _, out = chip("ATE0", "ATTP6", "ATH1", "ATD1", "03", "ATH0", "ATD0", "ATCAF0", "01 03")
    assert out[4] == "7E8 8 04 43 01 01 28 AA AA AA\r\r>"
    assert out[8] == "04 43 01 01 28 AA AA AA\r\r>"


def test_raw_request_needs_a_single_frame() -> None:
    send = Recorded()
    _, out = chip("ATE0", "ATTP6", "ATCAF0", "03 03", "01 03", send=send)
    assert out[3] == "?\r\r>"
    assert [r.payload for r in send.requests] == [b"\x03"]


def test_header_response_count_timeout_and_repeat() -> None:
    send = Recorded()
    elm, out = chip("ATE0", "ATTP6", "ATSH 7E0", "0100 1", "ATST19", "", "ATSH7DF", "03", send=send)
    assert out[2] == "OK\r\r>"
    assert out[5] == "OK\r\r>"  # a lone CR repeats the last command, here AT ST 19
    physical, functional = send.requests
    assert physical == ObdRequest(b"\x01\x00", 0x7E8, 0x32 * TIMEOUT_STEP_S, wanted_frames=1)
    assert functional.ecu is None and functional.timeout_s == pytest.approx(25 * 0.004)
    assert elm.receive(b"\r") == b"43 01 01 28\r\r>"
    assert [r.payload for r in send.requests] == [b"\x01\x00", b"\x03", b"\x03"]


def test_header_outside_the_obd_ids_is_refused() -> None:
    _, out = chip("ATE0", "ATSH123", "ATSH18DB33F1")
    assert out[1:] == ["?\r\r>", "?\r\r>"]


def test_defaults_restore_settings_but_keep_the_stored_protocol() -> None:
    elm, _ = chip("ATE0", "ATH1", "ATS0", "ATSP6", "ATD")
    assert elm.settings.echo and not elm.settings.headers and elm.settings.spaces
    assert elm.settings.protocol == "6" and not elm.settings.auto
    elm.receive(b"ATTP8\rATZ\r")
    assert elm.settings.protocol == "6"  # AT TP is not kept over a reset


def test_frames_segment_and_what_the_bus_carried() -> None:
    vin = [bytes.fromhex(line) for line in RECORDED[bytes.fromhex("0902")][0][1]]
    payload = reassemble(vin)
    assert payload is not None and len(payload) == 0x14
    assert segment(payload) == vin  # exact fit: no padding
    assert frame_count(len(payload)) == 3 and frame_count(7) == 1 and frame_count(8) == 2
    padded = bytes.fromhex("04 43 01 01 28 AA AA AA")
    assert frames_of_answer(bytes.fromhex("43 01 01 28"), [padded]) == [padded]
    assert frames_of_answer(bytes.fromhex("43 00"), [padded]) == [
        bytes.fromhex("02 43 00") + bytes(5)
    ]
    with pytest.raises(ValueError):
        segment(b"")
