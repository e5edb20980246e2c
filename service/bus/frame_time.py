"""Frame time stamps as a person reads them in the service's log.

The classifier's clock is the frames' time stamps (sampling.py). Which clock that is depends
on the interface: a simulator on python-can's virtual bus stamps engine time from 0 s, while
SocketCAN and a python-can-remote hub stamp the wall clock in seconds since the epoch, which
printed as ``t=1797324540.50 s`` says nothing to a reader. So a stamp past
:data:`WALL_CLOCK_FROM_S` is printed as the UTC time it is, any other as engine time.
"""

from __future__ import annotations

import math
from datetime import UTC, datetime

__all__ = ["WALL_CLOCK_FROM_S", "stamp_text"]

# 1e8 s is 3 years after the epoch and 3 years of engine time: no engine run lasts that long,
# and no receive stamp of a computer's clock is that early.
WALL_CLOCK_FROM_S = 1e8


def stamp_text(t_s: float) -> str:
    """``t=12.50 s`` for engine time, ``2026-12-15 09:48:30.09 UTC`` for a wall-clock stamp."""
    if not math.isfinite(t_s):
        return "before the first sample"
    if t_s >= WALL_CLOCK_FROM_S:
        moment = datetime.fromtimestamp(t_s, tz=UTC)
        return moment.strftime("%Y-%m-%d %H:%M:%S.") + f"{moment.microsecond // 10_000:02d} UTC"
    return f"t={t_s:.2f} s"
