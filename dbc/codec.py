"""Encode and check the frames of ``engine.dbc``: alive counter and CRC-8 checksum.

Every frame of the database carries, in byte 0, a CRC-8 SAE J1850 (poly 0x1D, init 0xFF,
xor-out 0xFF) over bytes 1-7 followed by the 11-bit frame ID as two big-endian bytes (the ID
plays the role of AUTOSAR E2E's data ID, so a frame copied onto another ID fails the check),
and in the low nibble of byte 1 an alive counter that steps by one per frame, modulo 16.

Pure functions of bytes and dicts; the sequencing of counters across frames is the
receiver's concern (:class:`AliveCounterCheck`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import cantools

__all__ = [
    "FrameError",
    "FrameLengthError",
    "FrameChecksumError",
    "FrameDecodeError",
    "crc8_sae_j1850",
    "crc8_table",
    "frame_checksum",
    "FrameCodec",
    "AliveCounterCheck",
    "COUNTER_MODULO",
]

COUNTER_MODULO = 16


class FrameError(ValueError):
    """A received frame that must not be used."""


class FrameLengthError(FrameError):
    pass


class FrameChecksumError(FrameError):
    pass


class FrameDecodeError(FrameError):
    pass


def _crc8_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_CRC8_TABLE = _crc8_table()


def crc8_table() -> tuple[int, ...]:
    """The CRC-8 SAE J1850 lookup table (poly 0x1D): entry b is the CRC step of byte b."""
    return _CRC8_TABLE


def crc8_sae_j1850(data: bytes) -> int:
    """CRC-8 SAE J1850: poly 0x1D, init 0xFF, xor-out 0xFF; check value 0x4B."""
    crc = 0xFF
    for byte in data:
        crc = _CRC8_TABLE[crc ^ byte]
    return crc ^ 0xFF


def frame_checksum(frame_id: int, payload: bytes) -> int:
    """The checksum byte of an 8-byte ``payload`` sent on ``frame_id`` (byte 0 ignored)."""
    return crc8_sae_j1850(bytes(payload[1:]) + frame_id.to_bytes(2, "big"))


def _role_signal(message: cantools.database.can.Message, suffix: str) -> str:
    for signal in message.signals:
        if signal.name.endswith(suffix):
            return str(signal.name)
    raise KeyError(f"message {message.name} has no *{suffix} signal")


@dataclass
class FrameCodec:
    """Encode and decode-and-check the frames of one database (injected, loaded once)."""

    database: cantools.database.can.Database
    _by_id: dict[int, cantools.database.can.Message] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._by_id = {m.frame_id: m for m in self.database.messages}

    def message(self, name_or_id: str | int) -> cantools.database.can.Message:
        if isinstance(name_or_id, int):
            return self._by_id[name_or_id]
        return self.database.get_message_by_name(name_or_id)

    def knows(self, frame_id: int) -> bool:
        return frame_id in self._by_id

    def counter_signal(self, name_or_id: str | int) -> str:
        return _role_signal(self.message(name_or_id), "_AliveCounter")

    def encode(self, name_or_id: str | int, signals: Mapping[str, Any], counter: int) -> bytes:
        """Payload of a message with ``counter`` and its checksum filled in.

        ``signals`` holds the physical values of every signal except counter and checksum;
        values outside a signal's range are clamped to it, as a sensor's ADC saturates.
        """
        message = self.message(name_or_id)
        values: dict[str, Any] = {}
        for signal in message.signals:
            if signal.name.endswith("_Checksum"):
                values[signal.name] = 0
            elif signal.name.endswith("_AliveCounter"):
                values[signal.name] = counter % COUNTER_MODULO
            else:
                value = signals[signal.name]
                if isinstance(value, int | float) and not isinstance(value, bool):
                    lo, hi = signal.minimum, signal.maximum
                    if lo is not None and hi is not None:
                        value = min(max(value, lo), hi)
                values[signal.name] = value
        payload = bytearray(message.encode(values, strict=True))
        payload[0] = frame_checksum(message.frame_id, bytes(payload))
        return bytes(payload)

    def decode(self, frame_id: int, payload: bytes) -> dict[str, Any]:
        """Checked physical values of a received frame; raises a :class:`FrameError`.

        Choice values (VAL_ tables) are returned as their numbers, not their names.
        """
        message = self._by_id.get(frame_id)
        if message is None:
            raise FrameDecodeError(f"frame ID 0x{frame_id:03X} is not in the database")
        if len(payload) != message.length:
            raise FrameLengthError(
                f"{message.name} (0x{frame_id:03X}): {len(payload)} bytes, "
                f"expected {message.length}"
            )
        if payload[0] != frame_checksum(frame_id, payload):
            raise FrameChecksumError(
                f"{message.name} (0x{frame_id:03X}): checksum 0x{payload[0]:02X}, "
                f"expected 0x{frame_checksum(frame_id, payload):02X}"
            )
        try:
            decoded = message.decode(bytes(payload), decode_choices=False, scaling=True)
        except Exception as exc:  # cantools raises several types for bad payloads
            raise FrameDecodeError(f"{message.name} (0x{frame_id:03X}): {exc}") from exc
        if not isinstance(decoded, dict):  # only container messages decode to a list
            raise FrameDecodeError(f"{message.name} (0x{frame_id:03X}): not a plain message")
        return decoded


@dataclass
class AliveCounterCheck:
    """Receiver-side alive-counter supervision for one frame ID.

    A frame whose counter repeats the previous one (a frozen sender) is rejected; a jump
    (frames lost) is accepted but counted, as the new value restarts the sequence.
    """

    last: int | None = None
    repeats: int = 0
    jumps: int = 0

    def accept(self, counter: int) -> bool:
        previous, self.last = self.last, counter
        if previous is None:
            return True
        if counter == previous:
            self.repeats += 1
            return False
        if counter != (previous + 1) % COUNTER_MODULO:
            self.jumps += 1
        return True

    def reset(self) -> None:
        self.last = None
