"""Which OBD-II mode 01 PID feeds which classifier input when the service polls a car's engine
ECU (``fdi-service run --poll``), and what a poll's answer gives (pure: the pollers are
service/bus/pid_poller.py and service/bus/elm327_poller.py).

A real car's engine ECU gives its sensor values only when asked. The four classifier inputs
come from PIDs 0x11 (throttle position, percent of the throttle's full travel), 0x0B (MAP,
kPa), 0x0F (intake air temperature, degC) and 0x0C (engine speed, rpm); the front end's
ambient from 0x33 (barometric pressure, kPa) and 0x46 (ambient air temperature, degC) where
the ECU's support bitmaps list them. The units convert with the signal map's named units
(service/bus/signal_map.py), as a mapped DBC signal or a PID log's column does
(service/bus/pid_map.py), the throttle's percent with ``throttle_full_travel_deg``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from dbc.obd_pids import (
    LIVE_PID_SCALINGS,
    MAX_PIDS_PER_REQUEST,
    PID_AMBIENT_AIR_TEMPERATURE,
    PID_BAROMETRIC_PRESSURE,
    PID_ENGINE_SPEED,
    PID_INTAKE_AIR_TEMPERATURE,
    PID_MANIFOLD_PRESSURE,
    PID_THROTTLE_POSITION,
    THROTTLE_FULL_TRAVEL_DEG,
    Mode01Error,
    decode_pid,
    split_mode01_response,
    supported_in_bitmap,
)
from service.bus.signal_map import Conversion, unit_conversion

__all__ = [
    "AMBIENT_PIDS",
    "INPUT_PIDS",
    "PollPlan",
    "PollPlanError",
    "plan_poll",
    "supported_pids",
]

INPUT_PIDS: Mapping[int, str] = {
    PID_THROTTLE_POSITION: "throttle_deg",
    PID_MANIFOLD_PRESSURE: "manifold_pressure_bar",
    PID_INTAKE_AIR_TEMPERATURE: "manifold_temperature_k",
    PID_ENGINE_SPEED: "engine_speed_krpm",
}
"""The PIDs of the four classifier inputs: an ECU must support all of them to be polled."""

AMBIENT_PIDS: Mapping[int, str] = {
    PID_BAROMETRIC_PRESSURE: "ambient_pressure_bar",
    PID_AMBIENT_AIR_TEMPERATURE: "ambient_temperature_k",
}
"""The optional PIDs of the front end's ambient, polled where supported."""


class PollPlanError(ValueError):
    """The ECU cannot be polled for the diagnosis; the message says which PID it lacks."""


@dataclass(frozen=True)
class PollPlan:
    """The PIDs to ask in every mode 01 request and how each converts to its input."""

    pids: tuple[int, ...]
    conversions: Mapping[int, tuple[str, Conversion]]

    def describe(self) -> str:
        return ", ".join(f"0x{pid:02X} -> {self.conversions[pid][0]}" for pid in self.pids)

    def inputs(self, payload: bytes) -> dict[str, float]:
        """The inputs (classifier units) of one answer to :attr:`pids`; PIDs the answer
        leaves out are left out. Raises :class:`~dbc.obd_pids.Mode01Error`."""
        out: dict[str, float] = {}
        for pid, data in split_mode01_response(payload, self.pids).items():
            name, conversion = self.conversions[pid]
            out[name] = conversion(decode_pid(pid, data))
        return out

    def value_inputs(self, values: Mapping[int, float]) -> dict[str, float]:
        """The inputs of values already decoded to the PIDs' J1979 units (an ELM327 adapter
        through python-OBD)."""
        return {
            self.conversions[pid][0]: self.conversions[pid][1](value)
            for pid, value in values.items()
            if pid in self.conversions
        }


def plan_poll(
    supported: Sequence[int] | set[int] | frozenset[int],
    *,
    throttle_full_travel_deg: float | None = None,
    ambient: bool = True,
) -> PollPlan:
    """The plan for an ECU that supports ``supported`` (from its bitmaps): the four input
    PIDs, then the ambient PIDs it supports (unless ``ambient`` is False); at most six, one
    request. Raises :class:`PollPlanError` when an input PID is not supported."""
    missing = [pid for pid in INPUT_PIDS if pid not in supported]
    if missing:
        raise PollPlanError(
            "the engine ECU does not support PID(s) "
            + ", ".join(f"0x{pid:02X} ({INPUT_PIDS[pid]})" for pid in missing)
            + ": it cannot feed the diagnosis"
        )
    travel = (
        THROTTLE_FULL_TRAVEL_DEG if throttle_full_travel_deg is None else throttle_full_travel_deg
    )
    pids = [*INPUT_PIDS, *(p for p in AMBIENT_PIDS if ambient and p in supported)]
    assert len(pids) <= MAX_PIDS_PER_REQUEST
    names = {**INPUT_PIDS, **AMBIENT_PIDS}
    conversions = {
        pid: (names[pid], unit_conversion(names[pid], LIVE_PID_SCALINGS[pid].unit, travel))
        for pid in pids
    }
    return PollPlan(tuple(pids), conversions)


def supported_pids(bitmaps: Mapping[int, bytes]) -> set[int]:
    """The PIDs the answers to bitmap PIDs (base -> 4 bytes) mark as supported."""
    found: set[int] = set()
    for base, data in bitmaps.items():
        if len(data) != 4:
            raise Mode01Error(f"bitmap PID 0x{base:02X}: {len(data)} bytes, expected 4")
        found.update(supported_in_bitmap(base, data))
    return found
