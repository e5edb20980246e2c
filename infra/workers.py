"""Where independent tasks run: in this process, in local worker processes, or on the workers
of a Dask distributed cluster (``tcp://HOST:8786``; the ``dask`` extra). Shared by the
simulator's sweeps (:mod:`simulator.sweep`: data-set builds, the benchmarks' grids) and the
service's fleet replay (:mod:`service.replay.fleet`): one process-pool mechanism.

A job is split into tasks, each a pure function of its inputs; :meth:`Sweep.map` returns their
results in the order the tasks were given, so the job's result is the same whatever runs the
tasks and however many workers there are. What every worker needs before its first task (a
model to score with) is a ``setup``: a picklable callable without arguments (a module-level
function, or a ``functools.partial`` of one), run once in each worker process (also in a Dask
worker that joins later), and here for the in-process run.

Local workers fork from a clean ``forkserver`` that has imported the caller's ``preload``
modules (a worker does not import them again), not from the caller: a plain fork would copy
the state of the caller's threads (a lock one of them holds) without the threads.

Dask is imported only when a scheduler is given. This module imports no program.
"""

from __future__ import annotations

import argparse
import math
import multiprocessing
import uuid
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from contextlib import ExitStack, contextmanager, suppress
from dataclasses import dataclass
from multiprocessing.context import BaseContext
from typing import Any, TypeVar

__all__ = [
    "DEFAULT_CONNECT_TIMEOUT_S",
    "Sweep",
    "SweepError",
    "add_options",
    "new_pool",
    "open_sweep",
    "split",
    "sweep_from_options",
]

T = TypeVar("T")
R = TypeVar("R")

DEFAULT_CONNECT_TIMEOUT_S = 10.0
"""How long to try to reach a scheduler before giving up with an error naming it."""

_INSTALL = "pip install 'airpath-fdi[dask]' (dask[distributed]), here and on every worker"


class SweepError(RuntimeError):
    """The tasks cannot start: no Dask installed, or no scheduler at the address."""


def _context(preload: Sequence[str]) -> BaseContext:
    context = multiprocessing.get_context("forkserver")
    if preload:
        # the server's imports; once it runs (one per Python process), later calls change
        # nothing but its workers' start-up time
        context.set_forkserver_preload(list(preload))
    return context


def new_pool(
    workers: int,
    initializer: Callable[[], object] | None = None,
    preload: Sequence[str] = (),
) -> ProcessPoolExecutor:
    """``workers`` fresh worker processes forked from the forkserver (which imports
    ``preload`` first), each running ``initializer`` first; the caller shuts them down
    (``with new_pool(...) as pool``)."""
    return ProcessPoolExecutor(workers, mp_context=_context(preload), initializer=initializer)


class _InProcess(Executor):
    """Runs each task as it is submitted, in the caller's process."""

    def submit(self, fn: Callable[..., R], /, *args: Any, **kwargs: Any) -> Future[R]:
        future: Future[R] = Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # handed to the caller by future.result(), as a pool does
            future.set_exception(exc)
        return future

    def map(
        self,
        fn: Callable[..., R],
        *iterables: Iterable[Any],
        timeout: float | None = None,
        chunksize: int = 1,
    ) -> Iterator[R]:
        """Lazily, one task as each result is asked for (a caller's progress follows)."""
        return map(fn, *iterables)


@dataclass(frozen=True)
class Sweep:
    """An executor and how many tasks it runs at once (``workers``); ``where`` says what it
    is, for reports."""

    executor: Executor
    workers: int
    where: str

    def map(self, task: Callable[[T], R], inputs: Iterable[T], chunksize: int = 1) -> Iterator[R]:
        """``task`` of every input, yielded in the inputs' order as they are done (all are
        submitted at once; ``chunksize`` of them a message to a local worker). ``task`` must
        be a module-level function: it is pickled to the workers."""
        return self.executor.map(task, inputs, chunksize=chunksize)


@contextmanager
def open_sweep(
    workers: int = 1,
    scheduler: str | Any | None = None,
    setup: Callable[[], object] | None = None,
    *,
    connect_timeout_s: float = DEFAULT_CONNECT_TIMEOUT_S,
    preload: Sequence[str] = (),
) -> Iterator[Sweep]:
    """A :class:`Sweep`: with ``scheduler`` (an address such as ``tcp://HOST:8786``, or a
    ``distributed.LocalCluster``) the cluster's workers; else ``workers`` local processes
    (forked from a forkserver that imported ``preload``), or this process for
    ``workers == 1`` (a worker process would only add its start-up time).

    Raises :class:`SweepError` naming the address if no scheduler answers, or it has no
    worker, within ``connect_timeout_s``, or telling how to install Dask if it is missing;
    ValueError for ``workers < 1``.
    """
    if scheduler is not None:
        with _dask_sweep(scheduler, setup, connect_timeout_s) as sweep:
            yield sweep
        return
    if workers < 1:
        raise ValueError(f"workers {workers}: need at least 1")
    if workers == 1:
        if setup is not None:
            setup()
        yield Sweep(_InProcess(), 1, "in this process")
        return
    with new_pool(workers, initializer=setup, preload=preload) as pool:
        yield Sweep(pool, workers, f"{workers} local worker processes")


@contextmanager
def _dask_sweep(
    address: str | Any, setup: Callable[[], object] | None, connect_timeout_s: float
) -> Iterator[Sweep]:
    try:
        from distributed import Client, WorkerPlugin
    except ImportError:
        raise SweepError(f"a Dask cluster needs Dask: {_INSTALL}") from None

    class _Setup(WorkerPlugin):
        """Runs ``setup`` in every worker, those that join later too."""

        def setup(self, worker: object) -> None:
            if setup is not None:
                setup()

    shown = address if isinstance(address, str) else getattr(address, "scheduler_address", address)
    try:
        client = Client(address, timeout=connect_timeout_s)
    except (OSError, ValueError, TypeError) as exc:
        raise SweepError(f"cannot reach a Dask scheduler at {shown!r}: {exc}") from None
    name = f"airpath-fdi-sweep-{uuid.uuid4().hex[:8]}"
    with client:
        try:
            client.wait_for_workers(1, timeout=connect_timeout_s)
        except TimeoutError:
            raise SweepError(
                f"the Dask scheduler at {shown!r} has no workers after {connect_timeout_s:g} s "
                f"(start some: dask worker {shown})"
            ) from None
        try:
            client.register_plugin(_Setup(), name=name)
        except Exception as exc:  # raised in a worker: shown, with what usually causes it
            # the scheduler keeps a plugin that failed (for workers to come); the workers
            # where it failed do not have it
            with suppress(KeyError):
                client.unregister_worker_plugin(name)
            raise SweepError(
                f"the workers of the Dask scheduler at {shown!r} could not be set up: {exc!r} "
                "(is the project installed there, and bench/ on their PYTHONPATH?)"
            ) from None
        try:
            threads = sum(client.nthreads().values())
            yield Sweep(client.get_executor(), max(threads, 1), f"Dask cluster {shown}")
        finally:
            client.unregister_worker_plugin(name)


def split(items: Sequence[T], parts: int, at_least: int = 1) -> list[Sequence[T]]:
    """``items`` cut into at most ``parts`` consecutive chunks of near-equal size, each of at
    least ``at_least`` items (one chunk if there are fewer); their concatenation is
    ``items``."""
    count = max(1, min(parts, len(items) // max(at_least, 1)))
    size = math.ceil(len(items) / count) if items else 0
    return [items[k : k + size] for k in range(0, len(items), size)] if items else []


def add_options(parser: argparse.ArgumentParser, default_workers: int, what: str) -> None:
    """``--workers N`` and ``--scheduler ADDRESS`` on a command that runs tasks of ``what``
    (shared by ``engine-sim dataset``, ``fdi-service train --build``, ``fdi-service replay``
    and the benchmarks, so that all take the same values)."""
    parser.add_argument(
        "--workers",
        type=int,
        default=default_workers,
        metavar="N",
        help=f"local worker processes for the {what} ({default_workers}; 1: in this process)",
    )
    parser.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help=f"run the {what} on a Dask distributed cluster instead (tcp://HOST:8786; "
        "the dask extra, and the project installed on every worker)",
    )


@contextmanager
def sweep_from_options(
    parser: argparse.ArgumentParser,
    args: argparse.Namespace,
    setup: Callable[[], object] | None = None,
    preload: Sequence[str] = (),
) -> Iterator[Sweep]:
    """:func:`open_sweep` of the options of :func:`add_options`; a bad value exits through
    ``parser.error`` naming the option."""
    if args.workers < 1:
        parser.error(f"--workers {args.workers}: need at least 1")
    with ExitStack() as stack:
        try:
            sweep = stack.enter_context(
                open_sweep(args.workers, args.scheduler, setup, preload=preload)
            )
        except SweepError as exc:
            parser.error(f"--scheduler: {exc}")
        yield sweep
