"""Service 02: the freeze frame (SAE J1979 / ISO 15031-5 on CAN).

``02 PID FRAME [PID FRAME ...]`` (up to three pairs) -> ``42 PID FRAME data ...``. This ECU keeps
frame 0 only: the conditions when the first DTC was set. PIDs: 0x00, 0x20, 0x40 (bitmaps),
0x02 (the DTC that stored the frame, ``00 00`` when none is stored) and the live PIDs of
service 01 (0x0B manifold pressure, 0x0C engine speed, 0x0F intake air temperature, 0x11
throttle position, 0x33 barometric pressure, 0x46 ambient air temperature), scaled the same
way. The frozen fault size has no J1979 PID; it stays in the stored state
(service/diagnostics/memory.py), and service 06 carries the current size estimate.
"""

from __future__ import annotations

from service.obd import mode01
from service.obd.ecu_view import EcuView
from service.obd.responses import (
    NRC_SUBFUNCTION_NOT_SUPPORTED,
    POSITIVE_OFFSET,
    RequestRejected,
    is_bitmap_id,
    supported_bitmap,
)

__all__ = ["SID", "SUPPORTED_PIDS", "handle"]

SID = 0x02
MAX_PAIRS_PER_REQUEST = 3
PID_FREEZE_FRAME_DTC = 0x02
FREEZE_FRAME_NUMBER = 0

SUPPORTED_PIDS = frozenset({PID_FREEZE_FRAME_DTC} | set(mode01.LIVE_PIDS))


def _answer(pid: int, ecu: EcuView) -> bytes | None:
    frame = ecu.memory.freeze_frame
    if is_bitmap_id(pid) and (pid == 0x00 or any(p > pid for p in SUPPORTED_PIDS)):
        return supported_bitmap(pid, SUPPORTED_PIDS)
    if pid == PID_FREEZE_FRAME_DTC:
        return b"\0\0" if frame is None else frame.dtc.to_bytes()
    if pid in mode01.LIVE_PIDS and frame is not None:
        return mode01.encode_live_pid(pid, frame.live)
    return None


def handle(request: bytes, ecu: EcuView) -> bytes:
    body = request[1:]
    if len(body) % 2 or not 1 <= len(body) // 2 <= MAX_PAIRS_PER_REQUEST:
        raise RequestRejected(
            NRC_SUBFUNCTION_NOT_SUPPORTED,
            f"service 02 takes 1-3 (PID, frame) pairs, got {len(body)} bytes",
        )
    out = bytearray((SID + POSITIVE_OFFSET,))
    for pid, frame_number in zip(body[0::2], body[1::2], strict=True):
        data = _answer(pid, ecu) if frame_number == FREEZE_FRAME_NUMBER else None
        if data is not None:
            out += bytes((pid, frame_number)) + data
    if len(out) == 1:
        raise RequestRejected(
            NRC_SUBFUNCTION_NOT_SUPPORTED, f"no freeze frame data for {body.hex(' ')}"
        )
    return bytes(out)
