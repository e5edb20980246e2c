"""Local worker processes, one way for the whole simulator: forked from a clean forkserver.

Both users of local processes start them here (through :mod:`infra.workers`, the mechanism
the service's fleet replay shares): the sweeps' pools (:mod:`simulator.sweep`,
``--workers N``: one pool a sweep, with the sweep's ``setup`` run once in each worker) and
:func:`~simulator.frame_traces.simulate_frames` (``workers=N``: a pool kept for the next calls,
its workers writing their rows into shared memory). docs/sweeps.md says why there are two
lifetimes and one start method.

Workers fork from a server process that has imported the simulator and numpy (a worker does
not import them again), and not from the caller: a plain fork would copy the state of the
caller's threads (a lock one of them holds) without the threads.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor

from infra import workers as _workers

__all__ = ["PRELOAD", "discard_kept_pool", "kept_pool", "new_pool"]

PRELOAD = ("simulator.frame_traces",)
"""What the server imports before it forks the first worker."""

_KEPT: dict[int, ProcessPoolExecutor] = {}


def new_pool(workers: int, initializer: Callable[[], object] | None = None) -> ProcessPoolExecutor:
    """``workers`` fresh worker processes, each running ``initializer`` first; the caller
    shuts them down (``with new_pool(...) as pool``). :func:`infra.workers.new_pool`."""
    return _workers.new_pool(workers, initializer, preload=PRELOAD)


def kept_pool(workers: int) -> ProcessPoolExecutor:
    """``workers`` worker processes, started on the first call and kept for the next ones (a
    worker's start, importing the caller's main module, costs a good part of a second); they
    end with the interpreter."""
    pool = _KEPT.get(workers)
    if pool is None:
        pool = _KEPT[workers] = new_pool(workers)
    return pool


def discard_kept_pool(workers: int) -> None:
    """Forget the kept pool of ``workers`` (one of its workers died): the next call of
    :func:`kept_pool` starts new ones."""
    _KEPT.pop(workers, None)
