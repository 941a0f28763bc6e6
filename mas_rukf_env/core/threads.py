"""Threads: how many a batch runs on (:func:`num_threads`) and the pool that runs its chunks
(:func:`run_chunks`).

A batched step runs as chunks of scenarios on Python threads over the ``nogil`` kernel
(:func:`run_chunks`; ``docs/performance.md``, "Threads"): a numba ``prange`` over the kernel
compiled the whole kernel a second time (23-28 s at the first batched step). The thread count
is numba's (``NUMBA_NUM_THREADS``, ``numba.set_num_threads``), read through numba's public
``numba.get_num_threads``.

The package runs nothing on numba's OpenMP pool and sets none of its variables. Until
2026-12-25 it started that pool at import with ``GOMP_SPINCOUNT`` = 30 M turns (~0.45 s of
spinning after each parallel region, measured for the former ``prange`` kernel). With the kernel
on Python threads that setting bought nothing and cost a core: any ``prange`` code of the
user's (or of ``benchmarks/bench_threads.py``'s former busy loop) left OpenMP workers spinning
into the next env step, whose second thread then had no core (paired 2-thread speed-up of the
64-scenario vector env 1.00x beside a ``prange`` loop, 1.77x beside the same loop on this
pool; docs/performance.md). ``MAS_RUKF_OMP_SPIN``, its switch, is ignored with one warning.
"""

from __future__ import annotations

import concurrent.futures
import itertools
import logging
import os
import threading
from collections.abc import Callable

import numba

__all__ = ["SPIN_VAR", "num_threads", "run_chunks"]

SPIN_VAR = "MAS_RUKF_OMP_SPIN"
"""The removed OpenMP spin switch: set, it is ignored with one warning."""

_LOCK = threading.Lock()
_WARNED = False


def _warn_spin_gone() -> None:
    global _WARNED
    if os.environ.get(SPIN_VAR) is not None and not _WARNED:
        _WARNED = True
        logging.getLogger("mas_rukf_env.compile").warning(
            "%s is gone: the package runs nothing on numba's OpenMP pool and leaves its settings "
            'alone (docs/performance.md, "Threads")',
            SPIN_VAR,
        )


def num_threads() -> int:
    """numba's thread count (``NUMBA_NUM_THREADS``, ``numba.set_num_threads``)."""
    return numba.get_num_threads()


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


_warn_spin_gone()
