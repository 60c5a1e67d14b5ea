"""Every sub-environment's own stream of uniform random numbers, for the compiled step.

Each sub-environment draws from its own ``numpy`` generator (the scalar env's ``np_random``;
the vector env's sub-environment ``i`` from ``seed + i``), so that a vector env of ``N`` equals
``N`` scalar envs. The compiled kernels cannot call a list of generators, so the generators
fill a pool of uniforms per sub-environment ahead of use, and the kernels consume the pool in
order: a sub-environment's numbers are the same, in the same order, whichever batch it is in.
A pool is refilled (from its generator, in Python) before a step or a reset could run it dry.
"""

from __future__ import annotations

import numpy as np

from drone_rad_env.scenarios import MAX_UNIFORMS_PER_SCENE

__all__ = ["RandomStreams", "UNIFORMS_PER_READING", "POOL_SIZE", "RESERVE"]

UNIFORMS_PER_READING = 2
"""Uniforms one reading consumes (the two of :func:`~drone_rad_env.radiation.poisson_count`)."""
RESERVE = MAX_UNIFORMS_PER_SCENE + UNIFORMS_PER_READING
"""The most a step can consume: a new scene and its first reading."""
POOL_SIZE = 2 * RESERVE


class RandomStreams:
    """``n`` pools of uniforms ``[n, POOL_SIZE]`` with their cursors ``[n]``, each refilled from its own generator."""

    def __init__(self, n: int):
        self.pool = np.zeros((n, POOL_SIZE))
        self.cursor = np.full(n, POOL_SIZE, dtype=np.int64)  # empty until seeded
        self.generators: list[np.random.Generator | None] = [None] * n
        self.deepest = POOL_SIZE
        """The largest cursor, as the last kernel call left it (the kernels return it), so that a
        step whose pools are all full enough skips the refill check's array operations."""

    def seed(self, index, generators: list[np.random.Generator]) -> None:
        """Give sub-environments ``index`` new generators; their pools start afresh."""
        for i, generator in zip(np.arange(len(self.generators))[index], generators):
            self.generators[i] = generator
            self.cursor[i] = POOL_SIZE
        self.deepest = POOL_SIZE

    def ensure(self) -> None:
        """Refill every pool that could run dry in the next step (or reset)."""
        if self.deepest <= POOL_SIZE - RESERVE:
            return
        for i in np.flatnonzero(self.cursor > POOL_SIZE - RESERVE).tolist():
            generator = self.generators[i]
            if generator is None:
                raise RuntimeError("call reset() before step()")
            generator.random(out=self.pool[i])
            self.cursor[i] = 0
        self.deepest = int(self.cursor.max())
