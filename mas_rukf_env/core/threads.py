"""Threads: how many a batch runs on (:func:`num_threads`) and the pool that runs its chunks
(:func:`run_chunks`).

Since 2026-12-24 a batched step runs as chunks of scenarios on Python threads over the
``nogil`` kernel (:func:`run_chunks`; ``docs/performance.md``, "Threads"): a numba ``prange``
over the kernel compiled the whole kernel a second time (23-28 s at the first batched step).
The package runs nothing on numba's OpenMP pool, so it does not start it:
:func:`num_threads` reads numba's thread count without starting the pool
(``NUMBA_NUM_THREADS``; after ``numba.set_num_threads``, which starts numba's pool itself,
the count it set). Until 2026-12-25 the import started the pool with libgomp wait settings
(``MAS_RUKF_OMP_SPIN``, ``GOMP_SPINCOUNT``) that were measured with the ``prange`` kernel and
then took them out of the environment again, so that torch's OpenMP runtime would not see
them; ``docs/performance.md``, "Threads", keeps those measurements. ``SPIN_COUNT``,
``SPIN_VAR`` and ``launch`` still import, with a ``DeprecationWarning``.
"""

from __future__ import annotations

import concurrent.futures
import itertools
import os
import threading
import warnings
from collections.abc import Callable
from typing import Any

import numba

from . import _numba_compat as compat

__all__ = ["num_threads", "run_chunks"]

_LOCK = threading.Lock()


def num_threads() -> int:
    """numba's thread count: ``numba.get_num_threads()`` once numba's pool has started (say by
    ``numba.set_num_threads``), else ``NUMBA_NUM_THREADS`` (what the pool would start with),
    read without starting the pool. Where the pool's state cannot be told (``compat.ENABLED``
    false) it asks ``numba.get_num_threads()``, which starts the pool."""
    if compat.pool_started() or not compat.ENABLED:
        return int(numba.get_num_threads())
    return int(numba.config.NUMBA_NUM_THREADS)  # type: ignore[attr-defined]


_POOLS: dict[int, concurrent.futures.ThreadPoolExecutor] = {}
if hasattr(os, "register_at_fork"):  # a forked child has none of the parent's pool threads
    os.register_at_fork(after_in_child=_POOLS.clear)


def run_chunks(fn: Callable[[int, int], None], n: int, threads: int, per_thread: int = 1) -> None:
    """``fn(lo, hi)`` over up to ``per_thread * threads`` contiguous chunks of ``range(n)``, on
    ``threads`` threads: this one and ``threads - 1`` of a process-wide pool, each taking the
    next chunk until none is left (chunks of scenarios that diverge early cost less).

    ``fn`` must release the GIL for the work to overlap: the kernel and the draws' refill are
    compiled ``nogil``. A chunk's arithmetic does not depend on which thread runs it, so the
    result is the same for any ``threads``. ``threads <= 1`` calls ``fn(0, n)`` here."""
    if threads <= 1 or n <= 1:
        fn(0, n)
        return
    pool = _POOLS.get(threads - 1)
    if pool is None:
        with _LOCK:
            pool = _POOLS.get(threads - 1)
            if pool is None:
                pool = concurrent.futures.ThreadPoolExecutor(threads - 1, thread_name_prefix="mas-rukf")
                _POOLS[threads - 1] = pool
    k = min(n, per_thread * threads)
    nxt = itertools.count()  # next() of a count is atomic under the GIL

    def work() -> None:
        while (c := next(nxt)) < k:
            fn(c * n // k, (c + 1) * n // k)

    futures = [pool.submit(work) for _ in range(threads - 1)]
    try:
        work()
    finally:
        for f in futures:
            f.result()


_DEPRECATED = {"SPIN_COUNT": 30_000_000, "SPIN_VAR": "MAS_RUKF_OMP_SPIN", "launch": compat.launch_threads}


def __getattr__(name: str) -> Any:
    """The names of the OpenMP settings the package no longer applies (module docstring)."""
    if name in _DEPRECATED:
        warnings.warn(
            f"mas_rukf_env.core.threads.{name} is deprecated and does nothing for the package: it "
            "no longer starts numba's OpenMP pool; use numba.get_num_threads / numba.set_num_threads "
            "(which start it) and libgomp's own OMP_WAIT_POLICY / GOMP_SPINCOUNT",
            DeprecationWarning,
            stacklevel=2,
        )
        return _DEPRECATED[name]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
