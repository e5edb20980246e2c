"""Where a sweep's tasks run: in this process, in local worker processes, or on the workers of
a Dask distributed cluster (``tcp://HOST:8786``; the ``dask`` extra).

The mechanism is :mod:`infra.workers` (shared with the service's fleet replay); this module
is the simulator's face of it: the same names, with the local workers forked from a server
that has imported the simulator (:mod:`simulator.processes`). docs/sweeps.md.

Dask is imported only when a scheduler is given: the service never loads it.
"""

from __future__ import annotations

from functools import partial

from infra.workers import (
    DEFAULT_CONNECT_TIMEOUT_S,
    Sweep,
    SweepError,
    add_options,
    split,
)
from infra.workers import open_sweep as _open_sweep
from infra.workers import sweep_from_options as _sweep_from_options
from simulator.processes import PRELOAD

__all__ = [
    "DEFAULT_CONNECT_TIMEOUT_S",
    "Sweep",
    "SweepError",
    "add_options",
    "open_sweep",
    "sweep_from_options",
    "split",
]


open_sweep = partial(_open_sweep, preload=PRELOAD)
""":func:`infra.workers.open_sweep`, the local workers preloaded with the simulator."""
sweep_from_options = partial(_sweep_from_options, preload=PRELOAD)
""":func:`infra.workers.sweep_from_options`, the local workers preloaded with the simulator."""
