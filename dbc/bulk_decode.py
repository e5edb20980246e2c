"""Decode many frames of one message at once, from the DBC's signal layout (pure, numpy).

:class:`BulkMessageDecoder` reads each signal's bit position, length, byte order, sign, IEEE
float flag, scale and offset from cantools' database objects once, and decodes an ``(F, 8)``
array of payloads into one float64 array per signal: the values ``Message.decode(payload,
decode_choices=False, scaling=True)`` gives frame by frame (``raw * scale + offset``, the raw
value as cantools extracts it), bit for bit (tests/dbc/test_bulk_decode.py compares the two
on random payloads of every layout). :func:`bulk_checksums` is :func:`dbc.codec.frame_checksum`
over many payloads.

Only what a plain classic-CAN message holds: up to 8 bytes, no multiplexing, not a container;
:class:`UnsupportedMessage` says which and why for any other (the per-frame path handles it).
"""

from __future__ import annotations

from dataclasses import dataclass

import cantools
import numpy as np
from numpy.typing import NDArray

from dbc.codec import crc8_table

__all__ = [
    "PAYLOAD_BYTES",
    "BulkMessageDecoder",
    "SignalLayout",
    "UnsupportedMessage",
    "bulk_checksums",
]

PAYLOAD_BYTES = 8
"""Classic CAN: payloads are given padded (or cut) to this many bytes."""

_CRC8 = np.array(crc8_table(), dtype=np.uint8)


class UnsupportedMessage(ValueError):
    """A message whose frames cannot be decoded in bulk; the message says why."""


@dataclass(frozen=True)
class SignalLayout:
    """Where one signal sits in a payload read as a 64-bit integer, and its scaling."""

    name: str
    shift: int
    """Right shift of the payload as an integer (little- or big-endian, ``big_endian``)."""
    length: int
    big_endian: bool
    signed: bool
    is_float: bool
    scale: float
    offset: float
    scaled: bool
    """False for cantools' identity conversion (the raw value is the value)."""

    @classmethod
    def of(cls, signal: cantools.database.can.Signal) -> SignalLayout:
        length = int(signal.length)
        big = signal.byte_order == "big_endian"
        if big:
            # The DBC gives a big-endian signal's MSB in the sawtooth numbering; counted from
            # the first byte's MSB, the signal takes `length` bits from there.
            msb = 8 * (signal.start // 8) + (7 - signal.start % 8)
            shift = 8 * PAYLOAD_BYTES - msb - length
        else:
            shift = int(signal.start)
        if shift < 0 or length < 1 or shift + length > 8 * PAYLOAD_BYTES:
            raise UnsupportedMessage(f"signal {signal.name} lies outside 8 bytes")
        conversion = signal.conversion
        scaled = type(conversion).__name__ != "IdentityConversion"
        return cls(
            name=str(signal.name),
            shift=shift,
            length=length,
            big_endian=big,
            signed=bool(signal.is_signed),
            is_float=bool(signal.is_float),
            scale=float(signal.scale),
            offset=float(signal.offset),
            scaled=scaled,
        )

    def decode(self, little: NDArray[np.uint64], big: NDArray[np.uint64]) -> NDArray[np.float64]:
        """The signal's physical values from the payloads as little- and big-endian ints."""
        words = big if self.big_endian else little
        mask = np.uint64((1 << self.length) - 1)
        raw = (words >> np.uint64(self.shift)) & mask
        values: NDArray[np.float64]
        if self.is_float:
            if self.length == 32:
                with np.errstate(invalid="ignore"):  # a signalling NaN stays a NaN
                    values = raw.astype(np.uint32).view(np.float32).astype(np.float64)
            elif self.length == 64:
                values = raw.view(np.float64).copy()
            else:
                raise UnsupportedMessage(f"float signal {self.name} of {self.length} bits")
        elif self.signed:
            signed = raw.view(np.int64).copy() if self.length == 64 else raw.astype(np.int64)
            if self.length < 64:
                negative = (raw >> np.uint64(self.length - 1)) & np.uint64(1)
                signed -= negative.astype(np.int64) << np.int64(self.length)
            values = signed.astype(np.float64)
        else:
            values = raw.astype(np.float64)
        if not self.scaled:
            return values
        return values * self.scale + self.offset


class BulkMessageDecoder:
    """Decode the payloads of one message's frames, all signals at once."""

    def __init__(self, message: cantools.database.can.Message) -> None:
        name = f"{message.name} (0x{message.frame_id:03X})"
        if message.is_container:
            raise UnsupportedMessage(f"{name} is a container message")
        if message.is_multiplexed():
            raise UnsupportedMessage(f"{name} is multiplexed")
        if message.length > PAYLOAD_BYTES:
            raise UnsupportedMessage(f"{name} has {message.length} bytes (CAN FD)")
        self.message = message
        self.length = int(message.length)
        self.signals = {s.name: SignalLayout.of(s) for s in message.signals}

    def decode(
        self, payloads: NDArray[np.uint8], names: tuple[str, ...] | None = None
    ) -> dict[str, NDArray[np.float64]]:
        """Physical values of the signals ``names`` (default all) of ``(F, 8)`` payloads."""
        data = np.ascontiguousarray(payloads, dtype=np.uint8).reshape(-1, PAYLOAD_BYTES)
        little = data.view("<u8").reshape(-1).astype(np.uint64)
        big = data.view(">u8").reshape(-1).astype(np.uint64)
        wanted = tuple(self.signals) if names is None else names
        return {name: self.signals[name].decode(little, big) for name in wanted}


def bulk_checksums(frame_id: int, payloads: NDArray[np.uint8], length: int) -> NDArray[np.uint8]:
    """:func:`dbc.codec.frame_checksum` of each of ``(F, 8)`` payloads of ``length`` bytes:
    the CRC-8 over bytes 1 .. length-1 and the 11-bit ID as two big-endian bytes."""
    data = np.asarray(payloads, dtype=np.uint8)
    crc = np.full(data.shape[0], 0xFF, dtype=np.uint8)
    for column in range(1, length):
        crc = _CRC8[crc ^ data[:, column]]
    for byte in frame_id.to_bytes(2, "big"):
        crc = _CRC8[crc ^ np.uint8(byte)]
    return crc ^ np.uint8(0xFF)
