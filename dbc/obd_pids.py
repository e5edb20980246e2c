"""The OBD-II mode 01 PIDs of the engine's air path on the wire (SAE J1979 / ISO 15031-5): part
of the bus contract, shared by the engine ECU the simulator plays (``engine-sim run
--obd-ecu``: encodes), the service that polls it (``fdi-service run --poll``: decodes) and the
service's own mode 01 answers.

Values are in J1979's units (rpm, kPa, degC, percent); the conversion to the classifier's
units is the reader's (the service's signal map units, service/bus/signal_map.py).

====  ==============================  ======  =========================================
PID   meaning                         bytes   value
====  ==============================  ======  =========================================
0x0B  intake manifold abs. pressure   1       A kPa
0x0C  engine speed                    2       (256 A + B) / 4 rpm
0x0F  intake air temperature          1       A - 40 degC
0x11  throttle position               1       100 A / 255 %
0x33  absolute barometric pressure    1       A kPa
0x46  ambient air temperature         1       A - 40 degC
====  ==============================  ======  =========================================

A mode 01 request asks for up to six PIDs (ISO 15031-5); the answer repeats ``PID data`` for
each PID the ECU supports, in any order, and leaves out the others.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

__all__ = [
    "MODE_01",
    "MAX_PIDS_PER_REQUEST",
    "PID_MANIFOLD_PRESSURE",
    "PID_ENGINE_SPEED",
    "PID_INTAKE_AIR_TEMPERATURE",
    "PID_THROTTLE_POSITION",
    "PID_BAROMETRIC_PRESSURE",
    "PID_AMBIENT_AIR_TEMPERATURE",
    "THROTTLE_FULL_TRAVEL_DEG",
    "LIVE_PID_SCALINGS",
    "PidScaling",
    "Mode01Error",
    "bitmap_pids_for",
    "decode_pid",
    "encode_pid",
    "is_bitmap_pid",
    "mode01_request",
    "split_mode01_response",
    "support_bitmap",
    "supported_in_bitmap",
]

MODE_01 = 0x01
MAX_PIDS_PER_REQUEST = 6

PID_MANIFOLD_PRESSURE = 0x0B
PID_ENGINE_SPEED = 0x0C
PID_INTAKE_AIR_TEMPERATURE = 0x0F
PID_THROTTLE_POSITION = 0x11
PID_BAROMETRIC_PRESSURE = 0x33
PID_AMBIENT_AIR_TEMPERATURE = 0x46

THROTTLE_FULL_TRAVEL_DEG = 90.0
"""Throttle angle of 100 % position: the DBC's ThrottleAngle range is 0-90 deg from closed."""


class Mode01Error(ValueError):
    """A mode 01 answer whose bytes do not fit the layout of its PIDs."""


@dataclass(frozen=True)
class PidScaling:
    """``value = scale * raw + offset``, ``raw`` the big-endian unsigned data bytes."""

    pid: int
    length: int
    scale: float
    offset: float
    unit: str

    def encode(self, value: float) -> bytes:
        """The data bytes of ``value`` (rounded, clamped to the raw range)."""
        top = (1 << (8 * self.length)) - 1
        raw = min(top, max(0, round((value - self.offset) / self.scale)))
        return raw.to_bytes(self.length, "big")

    def decode(self, data: bytes) -> float:
        if len(data) != self.length:
            raise Mode01Error(
                f"PID 0x{self.pid:02X}: {len(data)} data bytes, expected {self.length}"
            )
        return self.scale * int.from_bytes(data, "big") + self.offset


LIVE_PID_SCALINGS: Mapping[int, PidScaling] = {
    s.pid: s
    for s in (
        PidScaling(PID_MANIFOLD_PRESSURE, 1, 1.0, 0.0, "kPa"),
        PidScaling(PID_ENGINE_SPEED, 2, 0.25, 0.0, "rpm"),
        PidScaling(PID_INTAKE_AIR_TEMPERATURE, 1, 1.0, -40.0, "degC"),
        PidScaling(PID_THROTTLE_POSITION, 1, 100.0 / 255.0, 0.0, "percent"),
        PidScaling(PID_BAROMETRIC_PRESSURE, 1, 1.0, 0.0, "kPa"),
        PidScaling(PID_AMBIENT_AIR_TEMPERATURE, 1, 1.0, -40.0, "degC"),
    )
}
"""The air path's live PIDs and their J1979 scalings."""


def encode_pid(pid: int, value: float) -> bytes:
    return LIVE_PID_SCALINGS[pid].encode(value)


def decode_pid(pid: int, data: bytes) -> float:
    return LIVE_PID_SCALINGS[pid].decode(data)


def is_bitmap_pid(pid: int) -> bool:
    """0x00, 0x20, ... 0xE0 ask which PIDs of the next 32 are supported."""
    return pid % 0x20 == 0


def support_bitmap(base: int, supported: Iterable[int]) -> bytes:
    """The 4-byte bitmap answering PID ``base`` (0x00, 0x20, ...): A bit 7 = base + 1 ...

    D bit 0 = base + 0x20, which is set whenever any PID above ``base + 0x20`` is supported,
    telling the scan tool to ask the next range.
    """
    bits = 0
    for pid in supported:
        offset = pid - base
        if 1 <= offset <= 0x20:
            bits |= 1 << (0x20 - offset)
        elif offset > 0x20:
            bits |= 1  # the next bitmap PID (base + 0x20) is then supported too
    return bits.to_bytes(4, "big")


def supported_in_bitmap(base: int, bitmap: bytes) -> list[int]:
    """The PIDs a 4-byte support bitmap marks: bit 7 of A is ``base + 1`` ... bit 0 of D is
    ``base + 0x20`` (which also says the next bitmap is supported)."""
    bits = int.from_bytes(bitmap[:4], "big")
    return [base + 1 + i for i in range(32) if bits & (1 << (31 - i))]


def bitmap_pids_for(pids: Iterable[int]) -> tuple[int, ...]:
    """The bitmap PIDs to read, in order, to learn whether each of ``pids`` is supported
    (0x00, then 0x20 ... up to the range of the highest)."""
    top = max(pids, default=0)
    return tuple(range(0, top - (top - 1) % 0x20 if top else 1, 0x20)) or (0,)


def mode01_request(pids: Sequence[int]) -> bytes:
    if not 1 <= len(pids) <= MAX_PIDS_PER_REQUEST:
        raise ValueError(f"a mode 01 request asks for 1-6 PIDs, not {len(pids)}")
    return bytes((MODE_01, *pids))


def split_mode01_response(payload: bytes, asked: Sequence[int]) -> dict[int, bytes]:
    """The data bytes of each PID in a positive mode 01 answer ``41 PID data [PID data ...]``
    to a request for ``asked`` (bitmap PIDs and :data:`LIVE_PID_SCALINGS`' only: their
    lengths are known). Raises :class:`Mode01Error` for a negative answer or bytes that do
    not fit."""
    if not payload or payload[0] != MODE_01 + 0x40:
        if len(payload) >= 3 and payload[0] == 0x7F:
            raise Mode01Error(f"negative answer, NRC 0x{payload[2]:02X}")
        raise Mode01Error(f"not a mode 01 answer: {payload.hex(' ')}")
    out: dict[int, bytes] = {}
    i = 1
    while i < len(payload):
        pid = payload[i]
        if pid not in asked:
            raise Mode01Error(f"PID 0x{pid:02X} not asked for at byte {i}: {payload.hex(' ')}")
        length = 4 if is_bitmap_pid(pid) else LIVE_PID_SCALINGS[pid].length
        data = payload[i + 1 : i + 1 + length]
        if len(data) != length:
            raise Mode01Error(f"PID 0x{pid:02X} cut short: {payload.hex(' ')}")
        out[pid] = bytes(data)
        i += 1 + length
    return out
