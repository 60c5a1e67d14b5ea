"""One compiled kernel in two builds, serial and parallel, and the choice between them at run time.

A batch kernel whose outer loop is a ``prange`` runs over numba's threads when compiled with
``parallel=True`` (``NUMBA_NUM_THREADS`` or ``numba.set_num_threads``) and as a plain loop
without it. A small batch runs faster serially (the threads' start-up costs more than they
save), and the parallel build must not run at all when numba's threading layer cannot be called
from several Python threads at once, so the batched simulation and the batched belief both
compile their kernel twice and choose per call.
"""

from __future__ import annotations

import os
import threading
import types

import numba
import numpy as np
from numba import njit, prange

__all__ = ["PARALLEL_BATCH", "serial_and_parallel", "parallel_is_safe"]

PARALLEL_BATCH = 64
"""The parallel build runs batches with at least this many problems that need the belief updated."""

_THREADSAFE_LAYERS = ("tbb", "omp")
_PARALLEL_CHECKED: list[bool] = []
_CHECKING = threading.Lock()  # the first check may run a parallel region: one thread at a time


def serial_and_parallel(function):
    """``(serial, parallel)``: ``function`` compiled (and cached) without and with ``parallel=True``."""
    return njit(cache=True)(function), njit(cache=True, parallel=True)(_renamed(function, f"{function.__name__}_parallel"))


def _renamed(function, name: str):
    """The same function under another name: numba caches compilations by name, and the serial
    and the parallel compilation of one kernel must not share a cache entry."""
    copy = types.FunctionType(function.__code__, function.__globals__, name, function.__defaults__, function.__closure__)
    copy.__qualname__ = name
    copy.__doc__ = function.__doc__
    return copy


def parallel_is_safe() -> bool:
    """Whether a parallel kernel may run: numba's threading layer must allow calls from several
    Python threads at once (tbb or omp; the workqueue layer aborts the process if two collide)."""
    if not _PARALLEL_CHECKED:
        with _CHECKING:
            if not _PARALLEL_CHECKED:
                try:
                    layer = numba.threading_layer()
                except ValueError:  # no parallel region has run yet: run a trivial one to choose the layer
                    _touch_threads(np.zeros(2))
                    layer = numba.threading_layer()
                _PARALLEL_CHECKED.append(layer in _THREADSAFE_LAYERS)
    return _PARALLEL_CHECKED[0]


def _after_fork_in_child() -> None:
    """GNU OpenMP cannot run in a process forked from one that has used it (it terminates the
    child): there the serial builds run (the same results, on one thread)."""
    try:
        layer = numba.threading_layer()
    except ValueError:
        return  # no parallel region ran before the fork: the child chooses its own layer
    if layer == "omp":
        _PARALLEL_CHECKED[:] = [False]


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_after_fork_in_child)


@njit(cache=True, parallel=True)
def _touch_threads(x):
    for i in prange(x.shape[0]):
        x[i] += 1.0
