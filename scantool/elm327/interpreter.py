"""The ELM327's command interpreter: AT commands and OBD requests in, the chip's text out.

Pure: no bus, no port. Bytes come in as the client writes them (:meth:`Elm327.receive`);
what the chip would print comes back, prompt included. An OBD request is handed to the
injected ``send`` callable (:data:`SendRequest`), which puts it on the bus and returns every
ECU's answer with the frames that carried it.

Behaviour follows the ELM327 data sheet (Elm Electronics, ELM327DS): commands end with a
carriage return, spaces and case are ignored, an empty line repeats the last command; each
answer line ends with CR (CR LF with ``AT L1``), an empty line and the ``>`` prompt follow.
Only ISO 15765-4 CAN 11 bit 500 kbit/s (protocol 6) is served: it is what the bus carries.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

from scantool.client import FUNCTIONAL_REQUEST_ID, BusWriteError
from scantool.elm327.frames import SINGLE_FRAME_MAX, single_frame_payload

__all__ = [
    "ObdRequest",
    "Reply",
    "SendRequest",
    "Settings",
    "Elm327",
    "PROTOCOLS",
    "SERVED_PROTOCOL",
    "DEFAULT_TIMEOUT_CODE",
    "TIMEOUT_STEP_S",
]

VERSION = "ELM327 v1.5"
DESCRIPTION = "airpath-fdi virtual ELM327"
PROMPT = ">"
SERVED_PROTOCOL = "6"
PROTOCOLS = {
    "0": "AUTO",
    "1": "SAE J1850 PWM",
    "2": "SAE J1850 VPW",
    "3": "ISO 9141-2",
    "4": "ISO 14230-4 (KWP 5BAUD)",
    "5": "ISO 14230-4 (KWP FAST)",
    "6": "ISO 15765-4 (CAN 11/500)",
    "7": "ISO 15765-4 (CAN 29/500)",
    "8": "ISO 15765-4 (CAN 11/250)",
    "9": "ISO 15765-4 (CAN 29/250)",
    "A": "SAE J1939 (CAN 29/250)",
    "B": "USER1 (CAN 11/125)",
    "C": "USER2 (CAN 11/50)",
}
TIMEOUT_STEP_S = 0.004
"""``AT ST hh``: the answer window is hh x 4 ms (ELM327 data sheet, AT ST)."""
DEFAULT_TIMEOUT_CODE = 0x32
"""The chip's default window, 0x32 x 4 ms = 200 ms."""
PHYSICAL_REQUEST_IDS = range(0x7E0, 0x7E8)
RESPONSE_OFFSET = 8  # ISO 15765-4: ECU 0x7E0 + k answers on 0x7E8 + k


@dataclass(frozen=True)
class ObdRequest:
    """One OBD request for the bus: functional (``ecu`` None) or to the ECU answering on
    ``ecu``; ``wanted_frames`` is the response count typed after the request, if any."""

    payload: bytes
    ecu: int | None
    timeout_s: float
    wanted_frames: int | None = None


@dataclass(frozen=True)
class Reply:
    """One ECU's complete answer and the 8-byte CAN data fields that carried it, in order."""

    ecu_id: int
    payload: bytes
    frames: tuple[bytes, ...]


SendRequest = Callable[[ObdRequest], Sequence[Reply]]
"""Puts a request on the bus and returns the answers; raises BusWriteError if it cannot."""


@dataclass(frozen=True)
class Settings:
    """What the AT commands set; ``AT D`` and ``AT Z`` restore these defaults."""

    echo: bool = True
    linefeeds: bool = False
    spaces: bool = True
    headers: bool = False
    dlc: bool = False
    auto_format: bool = True  # AT CAF
    timeout_code: int = DEFAULT_TIMEOUT_CODE
    adaptive_timing: int = 1
    header: int = FUNCTIONAL_REQUEST_ID  # AT SH
    protocol: str = "0"
    auto: bool = True  # protocol chosen by searching (AT SP 0 / AT SP Ah)


@dataclass
class _State:
    settings: Settings = field(default_factory=Settings)
    stored_protocol: tuple[str, bool] = ("0", True)  # AT SP is kept over AT Z, AT TP is not
    connected: bool = False  # a search found the protocol
    last_command: str = ""
    pending: bytearray = field(default_factory=bytearray)


_SIMPLE_SWITCHES = {"E": "echo", "L": "linefeeds", "S": "spaces", "H": "headers", "D": "dlc"}
_ACCEPTED_WITHOUT_EFFECT = {"AL", "NL", "M0", "M1", "CFC0", "CFC1"}
_HEX = re.compile(r"[0-9A-F]+")


class Elm327:
    """One ELM327 session: the settings of the AT commands and the line being typed."""

    def __init__(
        self,
        send: SendRequest,
        *,
        voltage_v: float = 12.0,
        version: str = VERSION,
        description: str = DESCRIPTION,
    ) -> None:
        self._send = send
        self.voltage_v = voltage_v
        self.version = version
        self.description = description
        self._state = _State()

    @property
    def settings(self) -> Settings:
        return self._state.settings

    # -- bytes in, bytes out -------------------------------------------------------------

    def receive(self, data: bytes) -> bytes:
        """Take what the client wrote; return what the chip prints in reply (echo, answer
        lines, prompt) for every command completed by a carriage return."""
        out = bytearray()
        for byte in data:
            if byte == 0x0D:
                out += self._complete_line()
            elif byte in (0x0A, 0x00):
                continue  # the chip ignores line feeds and NULs
            elif byte == 0x08 and self._state.pending:
                self._state.pending.pop()
            else:
                self._state.pending.append(byte)
        return bytes(out)

    def _complete_line(self) -> bytes:
        typed = bytes(self._state.pending)
        self._state.pending.clear()
        echo = self.settings.echo  # AT E0 is itself echoed
        lines = self.execute(typed.decode("ascii", "replace"))
        eol = self._eol()
        text = typed.decode("ascii", "replace") + eol if echo else ""
        text += "".join(line + eol for line in lines)
        return (text + eol + PROMPT).encode("ascii", "replace")

    def _eol(self) -> str:
        return "\r\n" if self.settings.linefeeds else "\r"

    # -- one command line --------------------------------------------------------------

    def execute(self, line: str) -> list[str]:
        """The lines the chip prints for one command line (without echo and prompt)."""
        if any(not " " <= char <= "~" for char in line):
            return ["?"]
        command = line.replace(" ", "").upper()
        if not command:
            command = self._state.last_command  # a lone CR repeats the last command
            if not command:
                return []
        self._state.last_command = command
        if command.startswith("AT"):
            return self._at(command[2:])
        return self._obd(command)

    def _set(self, **changes: object) -> list[str]:
        self._state.settings = replace(self.settings, **changes)  # type: ignore[arg-type]
        return ["OK"]

    def _reset(self) -> None:
        protocol, auto = self._state.stored_protocol
        self._state.settings = Settings(protocol=protocol, auto=auto)
        self._state.connected = False

    def _at(self, body: str) -> list[str]:
        if body in ("Z", "WS"):
            self._reset()
            return ["", "", self.version]
        if body == "D":
            self._reset()
            return ["OK"]
        if body == "I":
            return [self.version]
        if body == "@1":
            return [self.description]
        if body == "RV":
            return [f"{self.voltage_v:.1f}V"]
        if body == "DP":
            return [self._protocol_name()]
        if body == "DPN":
            return [("A" if self.settings.auto else "") + self._current_protocol()]
        if body == "PC":
            self._state.connected = False
            return ["OK"]
        if body in _ACCEPTED_WITHOUT_EFFECT:
            return ["OK"]
        if len(body) == 2 and body[0] in _SIMPLE_SWITCHES and body[1] in "01":
            return self._set(**{_SIMPLE_SWITCHES[body[0]]: body[1] == "1"})
        if match := re.fullmatch(r"CAF([01])", body):
            return self._set(auto_format=match[1] == "1")
        if match := re.fullmatch(r"AT([0-2])", body):
            return self._set(adaptive_timing=int(match[1]))
        if match := re.fullmatch(r"ST([0-9A-F]{2})", body):
            code = int(match[1], 16) or DEFAULT_TIMEOUT_CODE  # ST 00 restores the default
            return self._set(timeout_code=code)
        if match := re.fullmatch(r"SH([0-9A-F]{3})", body):
            return self._set_header(int(match[1], 16))
        if match := re.fullmatch(r"(SP|TP)(A?)([0-9A-C])", body):
            return self._set_protocol(match[1], auto=bool(match[2]), number=match[3])
        return ["?"]

    def _set_header(self, can_id: int) -> list[str]:
        # The bus side speaks ISO 15765-4: the functional ID or an ECU's physical ID.
        if can_id != FUNCTIONAL_REQUEST_ID and can_id not in PHYSICAL_REQUEST_IDS:
            return ["?"]
        return self._set(header=can_id)

    def _set_protocol(self, command: str, *, auto: bool, number: str) -> list[str]:
        auto = auto or number == "0"
        if command == "SP":
            self._state.stored_protocol = (number, auto)
        self._state.connected = False
        return self._set(protocol=number, auto=auto)

    def _current_protocol(self) -> str:
        if self.settings.auto:
            return SERVED_PROTOCOL if self._state.connected else self.settings.protocol
        return self.settings.protocol

    def _protocol_name(self) -> str:
        name = PROTOCOLS[self._current_protocol()]
        if self.settings.auto:
            return name if name == "AUTO" else f"AUTO, {name}"
        return name

    # -- OBD requests ------------------------------------------------------------------

    def _obd(self, command: str) -> list[str]:
        if not _HEX.fullmatch(command):
            return ["?"]
        wanted: int | None = None
        if len(command) % 2:  # an odd last digit is the response count
            wanted = int(command[-1], 16)
            command = command[:-1]
            if wanted == 0:
                return ["?"]
        data = bytes.fromhex(command)
        payload = data if self.settings.auto_format else single_frame_payload(data)
        if not payload or len(payload) > SINGLE_FRAME_MAX:
            return ["?"]
        settings = self.settings
        if not settings.auto and settings.protocol != SERVED_PROTOCOL:
            return ["UNABLE TO CONNECT"]
        searching = settings.auto and not self._state.connected
        header = settings.header
        request = ObdRequest(
            payload=payload,
            ecu=None if header == FUNCTIONAL_REQUEST_ID else header + RESPONSE_OFFSET,
            timeout_s=settings.timeout_code * TIMEOUT_STEP_S,
            wanted_frames=wanted,
        )
        prefix = ["SEARCHING..."] if searching else []
        try:
            replies = self._send(request)
        except BusWriteError:
            return [*prefix, "CAN ERROR"]
        if not replies:
            return [*prefix, "UNABLE TO CONNECT" if searching else "NO DATA"]
        self._state.connected = True
        return prefix + [line for reply in replies for line in self._format(reply)]

    def _bytes(self, data: bytes) -> str:
        return (data.hex(" ") if self.settings.spaces else data.hex()).upper()

    def _format(self, reply: Reply) -> list[str]:
        """One ECU's answer as the chip prints it: each frame behind its CAN ID with
        headers on; without headers the data alone (``AT CAF 1``: PCI bytes and padding
        dropped, a multi-frame answer as its length and numbered lines) or each frame raw
        (``AT CAF 0``)."""
        settings = self.settings
        gap = " " if settings.spaces else ""
        if settings.headers:
            head = f"{reply.ecu_id:03X}{gap}"
            if settings.dlc:
                head += f"{len(reply.frames[0]):X}{gap}"
            return [head + self._bytes(frame) for frame in reply.frames]
        if not settings.auto_format:
            return [self._bytes(frame) for frame in reply.frames]
        if len(reply.frames) == 1:
            return [self._bytes(reply.payload)]
        lines = [f"{len(reply.payload):03X}", f"0:{gap}{self._bytes(reply.frames[0][2:])}"]
        for frame in reply.frames[1:]:
            lines.append(f"{frame[0] & 0x0F:X}:{gap}{self._bytes(frame[1:])}")
        return lines
