"""Describe one CAN frame for ``obd-scan sniff``: DBC frames decoded and checked (CRC-8,
alive counter), OBD-II diagnostic frames by their ISO-TP frame type, the rest as bytes.

Pure apart from the per-ID alive-counter state the caller keeps in :class:`FrameDescriber`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from dbc.codec import AliveCounterCheck, FrameCodec, FrameError
from dbc.j2012 import Dtc
from scantool.client import FUNCTIONAL_REQUEST_ID, RESPONSE_IDS

__all__ = ["FrameDescriber", "isotp_kind"]

_DTC_SIGNALS = ("ActiveDtc",)


def isotp_kind(data: bytes) -> str:
    """The ISO-TP frame type of a diagnostic frame, as a short text."""
    if not data:
        return "empty"
    kind = data[0] >> 4
    if kind == 0:
        return f"single frame, {data[0] & 0x0F} bytes"
    if kind == 1:
        return f"first frame, {((data[0] & 0x0F) << 8) | data[1] if len(data) > 1 else 0} bytes"
    if kind == 2:
        return f"consecutive frame {data[0] & 0x0F}"
    if kind == 3:
        return "flow control"
    return "not ISO-TP"


def _obd_role(frame_id: int) -> str | None:
    if frame_id == FUNCTIONAL_REQUEST_ID:
        return "OBD request (functional)"
    if 0x7E0 <= frame_id <= 0x7E7:
        return f"OBD request to 0x{frame_id + 8:03X}"
    if frame_id in RESPONSE_IDS:
        return f"OBD response from 0x{frame_id:03X}"
    return None


@dataclass
class FrameDescriber:
    """Turns frames into dicts (for ``--json``) and lines; counts what it saw."""

    codec: FrameCodec
    counters: dict[int, AliveCounterCheck] = field(default_factory=dict)
    frames: int = 0
    bad_frames: int = 0

    def describe(self, frame_id: int, data: bytes, timestamp: float) -> dict[str, Any]:
        self.frames += 1
        out: dict[str, Any] = {"t": round(timestamp, 6), "id": f"{frame_id:03X}"}
        if self.codec.knows(frame_id):
            message = self.codec.message(frame_id)
            out["name"] = message.name
            try:
                values = self.codec.decode(frame_id, data)
            except FrameError as exc:
                self.bad_frames += 1
                out["error"] = str(exc)
                return out
            counter_name = self.codec.counter_signal(frame_id)
            check = self.counters.setdefault(frame_id, AliveCounterCheck())
            if not check.accept(int(values[counter_name])):
                self.bad_frames += 1
                out["error"] = f"alive counter repeated ({values[counter_name]})"
            out["signals"] = {
                name: self._shown(message, name, value)
                for name, value in values.items()
                if not name.endswith(("_Checksum", "_AliveCounter"))
            }
            return out
        role = _obd_role(frame_id)
        if role is not None:
            out["name"] = role
            out["isotp"] = isotp_kind(data)
        out["data"] = data.hex(" ").upper()
        return out

    @staticmethod
    def _shown(message: Any, name: str, value: Any) -> Any:
        signal = message.get_signal_by_name(name)
        if name in _DTC_SIGNALS:
            number = int(value)
            return Dtc(number).code if number else "none"
        if signal.choices and int(value) in signal.choices:
            return str(signal.choices[int(value)])
        if signal.unit:
            return f"{value:g} {signal.unit}"
        return value

    @staticmethod
    def line(described: dict[str, Any]) -> str:
        head = f"{described['t']:.6f}  {described['id']:>3}  {described.get('name', '')}"
        if "signals" in described:
            body = "  ".join(f"{k}={v}" for k, v in described["signals"].items())
            head = f"{head}  {body}"
        if "isotp" in described:
            head = f"{head}  [{described['isotp']}]"
        if "data" in described:
            head = f"{head}  {described['data']}"
        if "error" in described:
            head = f"{head}  BAD FRAME: {described['error']}"
        return head
