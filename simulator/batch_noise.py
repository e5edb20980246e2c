"""The measurement noise of a batch: every engine's own generator, drawn ahead on a thread.

Each noisy engine of a :class:`~simulator.batch.BatchSimulation` draws four normal values a
measurement from its own generator, seeded by its run's ``seed``, the stream
:class:`~simulator.simulation.EngineSimulation` draws (and two for the ambient sensors from a
generator of their own: a second :class:`BatchNoise`, of two columns). :class:`BatchNoise`
draws them a block of ticks at a time (one generator call per engine and block) on one helper
thread, the next block while the current one is used; :meth:`BatchNoise.of` gives a whole
run's draws at once instead (what :func:`~simulator.frame_traces.simulate_frames` adds after
its run).
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np

__all__ = ["BatchNoise"]

# Measurements whose noise is drawn ahead per engine (one generator call per block).
_NOISE_BLOCK = 256
# The first blocks are shorter (16, 32, ... ticks): each is drawn while the one before is
# used, so the first measurement waits only for a short one.
_FIRST_NOISE_BLOCK = 16
# One thread draws every batch's next block of noise, in the order the blocks are asked for.
_NOISE_POOL = ThreadPoolExecutor(max_workers=1, thread_name_prefix="batch-noise")


def _new_noise_pool() -> None:
    # A forked child inherits the pool but not its thread: it would wait on it for ever.
    global _NOISE_POOL
    _NOISE_POOL = ThreadPoolExecutor(max_workers=1, thread_name_prefix="batch-noise")


os.register_at_fork(after_in_child=_new_noise_pool)


class BatchNoise:
    """The scaled noise of N engines, tick after tick: ``std`` (N, C) its standard deviation
    per engine and column (C = 4 sensor columns, or 2 ambient ones), ``noisy`` the engines that
    have any, ``seeds`` every engine's (what ``np.random.default_rng`` takes)."""

    def __init__(
        self,
        seeds: Sequence[int | np.random.SeedSequence | None],
        std: np.ndarray,
        noisy: list[int],
    ) -> None:
        self.seeds = tuple(seeds)
        self.std = std
        self.noisy = noisy
        self.size = len(self.seeds)
        self.columns = int(std.shape[1])
        # made by the noise thread with the first block (they cost some 10 us each)
        self._rngs: dict[int, np.random.Generator] = {}
        # (block, engine, C), scaled: one generator call fills an engine's next block of draws
        self._block = np.zeros((0, self.size, self.columns))
        self._used = 0
        self._ticks = _FIRST_NOISE_BLOCK
        self._buffer = 1
        self._pending: Future[np.ndarray] | None = None

    def _draw_block(self, ticks: int, into: int) -> np.ndarray:
        """The next ``ticks`` of every engine's noise, scaled, tick-major: (ticks, N, C), in
        buffer ``into`` (0 or 1: one is drawn while the other is used)."""
        if not self._rngs:
            self._rngs = {k: np.random.default_rng(self.seeds[k]) for k in self.noisy}
            # reused block after block: fresh arrays this size cost as much in page faults
            self._draws = np.zeros((self.size, _NOISE_BLOCK, self.columns))
            self._scaled = np.zeros((2, _NOISE_BLOCK, self.size, self.columns))
        block = self._draws[:, :ticks]
        for j in self.noisy:
            self._rngs[j].standard_normal(out=block[j])
        # Each engine fills its own rows (its generator's stream); a tick then reads one
        # contiguous (N, C) slice instead of N rows a block apart.
        scaled = self._scaled[into, :ticks]
        for first in range(0, self.size, 64):  # in tiles: the transposed copy stays in cache
            tile = slice(first, first + 64)
            np.multiply(block[tile].transpose(1, 0, 2), self.std[tile], out=scaled[:, tile])
        return scaled

    def _submit_block(self) -> Future[np.ndarray]:
        ticks = self._ticks
        self._ticks = min(2 * ticks, _NOISE_BLOCK)
        self._buffer = 1 - self._buffer
        return _NOISE_POOL.submit(self._draw_block, ticks, self._buffer)

    def next(self) -> np.ndarray:
        """(N, C): the next measurement's noise of every engine (zero where none)."""
        if self._used == len(self._block):
            # The next block is drawn on another thread while this one is used (numpy's
            # generators release the GIL while filling); blocks follow one another per
            # engine, so each engine's stream is the one EngineSimulation draws.
            pending = self._pending or self._submit_block()
            self._block = pending.result()
            self._pending = self._submit_block()
            self._used = 0
        noise = self._block[self._used]
        self._used += 1
        return noise

    def of(self, ticks: int) -> Iterator[tuple[int, np.ndarray]]:
        """(engine, (ticks, C) scaled noise) for every noisy engine: the draws that ``ticks``
        calls of :meth:`next` would give, from a fresh generator of the engine's seed (so
        for a batch that :meth:`next` drew none from). One generator call per engine."""
        for j in self.noisy:
            draws = np.random.default_rng(self.seeds[j]).standard_normal((ticks, self.columns))
            draws *= self.std[j]
            yield j, draws
