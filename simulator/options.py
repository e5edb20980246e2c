"""The argparse types of the simulation options that ``engine-sim run`` and ``fdi-service demo``
share, so that both accept the same values: one range per option.

Each raises ``argparse.ArgumentTypeError`` naming the bad text and what is expected.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from typing import TypeVar

from simulator.faults import parse_any_fault
from simulator.modes import parse_ambient_pressure, parse_ambient_temperature, parse_mode

__all__ = [
    "aged",
    "answer_time_ms",
    "pid_list",
    "ambient_pressure",
    "ambient_temperature",
    "argument_type",
    "duration",
    "fault",
    "mode",
    "noise",
    "number",
    "speed",
]

T = TypeVar("T")

MAX_NOISE_FRACTION = 0.5


def argument_type(parse: Callable[[str], T]) -> Callable[[str], T]:
    """An argparse ``type`` from a parser that raises ValueError naming what is wrong."""

    def convert(text: str) -> T:
        try:
            return parse(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    return convert


def number(text: str, what: str, *, allow_zero: bool = False) -> float:
    """A number > 0 (>= 0 with ``allow_zero``); a trailing ``s`` (seconds) is allowed."""
    try:
        value = float(text.strip().lower().removesuffix("s"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of {what}") from None
    if math.isnan(value) or value < 0 or (value == 0 and not allow_zero):
        raise argparse.ArgumentTypeError(
            f"{text!r}: {what} must be {'>=' if allow_zero else '>'} 0"
        )
    return value


def speed(text: str) -> float:
    """Times real time, or ``max`` / ``inf`` for as fast as the machine goes."""
    if text.strip().lower() in ("max", "inf"):
        return math.inf
    return number(text, "times real time")


def duration(text: str) -> float:
    """Finite simulated seconds > 0 (a run length or a fault onset)."""
    value = number(text, "simulated seconds")
    if math.isinf(value):
        raise argparse.ArgumentTypeError(f"{text!r}: simulated seconds must be finite")
    return value


def noise(text: str) -> float:
    """The measurement noise as a fraction of each signal's mean, in [0, 0.5]."""
    value = number(text, "fraction of each signal's mean", allow_zero=True)
    if value > MAX_NOISE_FRACTION:
        raise argparse.ArgumentTypeError(
            f"{text!r}: the noise is a fraction <= {MAX_NOISE_FRACTION:g}, e.g. 0.02"
        )
    return value


def aged(text: str) -> float:
    """The ageing as a displacement increase, a fraction in [0, 0.5]."""
    value = number(text, "displacement increase (a fraction)", allow_zero=True)
    if value > 0.5:
        raise argparse.ArgumentTypeError(f"{text!r}: the ageing is a fraction <= 0.5, e.g. 0.03")
    return value


def answer_time_ms(text: str) -> float:
    """The OBD ECU's answer time in ms, within 0-1000."""
    try:
        value = float(text.strip().lower().removesuffix("ms"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of milliseconds") from None
    if not 0.0 <= value <= 1000.0:  # NaN fails too
        raise argparse.ArgumentTypeError(f"{text!r}: the answer time is within 0-1000 ms")
    return value


def pid_list(text: str) -> tuple[int, ...]:
    """Comma-separated hex PIDs (``0B,0C,0F,11``), each one the ECU can serve."""
    from simulator.obd_ecu import ECU_PIDS

    pids: list[int] = []
    for part in text.split(","):
        try:
            pid = int(part.strip(), 16)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{part.strip()!r} is not a hex PID") from None
        if pid not in ECU_PIDS:
            served = ",".join(f"{p:02X}" for p in ECU_PIDS)
            raise argparse.ArgumentTypeError(f"PID {pid:02X} is not served (served: {served})")
        pids.append(pid)
    return tuple(pids)


mode = argument_type(parse_mode)
fault = argument_type(parse_any_fault)
ambient_pressure = argument_type(parse_ambient_pressure)
"""An ambient pressure profile in bar, within 0.5-1.1 (``0.8``, ``ramp:1.013:0.75:0:1200``)."""
ambient_temperature = argument_type(parse_ambient_temperature)
"""An ambient temperature profile in K, within 230-330 (``268``, ``sine:288:298:600``)."""
