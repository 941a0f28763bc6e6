"""Threads: how many a batch runs on (:func:`num_threads`), the pool that runs its chunks
(:func:`run_chunks`), and numba's own OpenMP pool.

Since 2026-12-24 a batched step runs as chunks of scenarios on Python threads over the
``nogil`` kernel (:func:`run_chunks`; ``docs/performance.md``, "Threads"): a numba ``prange``
over the kernel compiled the whole kernel a second time (23-28 s at the first batched step).
The package runs nothing on numba's OpenMP pool any more; it is still started at import with
the settings below, which were measured with the ``prange`` kernel and are kept as they were.

A batched step was one short parallel region (the kernel, ~2.5 ms for 64 scenarios on two
threads) after another, with ~0.4 ms of Python in between. How numba's OpenMP workers wait
between regions decided what the threads were worth. Measured on the 2-vCPU development VM
(``benchmarks/bench_threads.py``, 64 scenarios, paired 1/2-thread blocks, six processes per
setting taking turns; docs/performance.md, "Threads"):

* sleep at once (``MAS_RUKF_OMP_SPIN=0``): 1.53x on an otherwise idle machine; 4.99 ms a
  2-thread step with a CPU hog beside it (one thread: ~5.0 ms);
* spin 3 M turns of libgomp's wait loop (~45 ms), then sleep: 1.65x;
* spin 30 M turns (~0.45 s), then sleep, the default: 1.72x; 6.76 ms beside the hog;
* spin for ever (``OMP_WAIT_POLICY=ACTIVE``): 1.78x; 6.10 ms beside the hog.

A sleeping worker costs a wake-up per region (~0.3 ms on this VM); a spinning one catches the
next region awake, but where other work takes the cores a spinner that was descheduled holds
the region up. So the default (:data:`SPIN_COUNT`) spins long enough to bridge the Python
between two periods and stops soon after the last one; on a machine shared with other work,
run one thread per process (``NUMBA_NUM_THREADS=1``) or set ``MAS_RUKF_OMP_SPIN=0``.

Importing the package starts numba's pool (:func:`launch`, ~1 ms) with ``GOMP_SPINCOUNT`` =
:data:`SPIN_COUNT` and ``OMP_WAIT_POLICY=PASSIVE`` (a policy that spins that long, then sleeps)
unless the user set either variable (then their settings are libgomp's), and takes the two
variables out of the environment again: libgomp reads them once, when it loads, and torch's own
OpenMP runtime, which loads with ``import torch``, must not see them. When they leaked into it
(imported after this package), a PPO training of 16 scenarios took 40-43 s instead of 22-24 s.
``MAS_RUKF_OMP_SPIN=0`` makes the workers sleep at once (no spin), another integer sets the
spin count. A pool numba started before the package was imported keeps the settings of that
moment; the thread count and threading layer are numba's settings at the import
(``NUMBA_NUM_THREADS``, ``NUMBA_THREADING_LAYER``; ``numba.set_num_threads`` works as ever).
"""

from __future__ import annotations

import concurrent.futures
import itertools
import os
import threading
from collections.abc import Callable

import numba

from . import _numba_compat as compat

__all__ = ["SPIN_COUNT", "SPIN_VAR", "launch", "num_threads", "run_chunks"]

SPIN_VAR = "MAS_RUKF_OMP_SPIN"
SPIN_COUNT = 30_000_000
"""Turns of libgomp's wait loop before an idle worker sleeps (~15 ns each on the development VM)."""

_LOCK = threading.Lock()
_LAUNCHED = False


def _pool_settings() -> dict[str, str]:
    """The OpenMP variables numba's pool starts with: none when the user set either."""
    raw = os.environ.get(SPIN_VAR, "").strip()
    try:
        spin = SPIN_COUNT if raw == "" else int(raw)
    except ValueError:
        raise ValueError(f"{SPIN_VAR}={raw!r}: must be an integer >= 0 (turns of the wait loop)") from None
    if spin < 0:
        raise ValueError(f"{SPIN_VAR}={raw!r}: must be an integer >= 0 (turns of the wait loop)")
    if "OMP_WAIT_POLICY" in os.environ or "GOMP_SPINCOUNT" in os.environ:
        return {}  # the user's OpenMP settings, as they are
    return {"OMP_WAIT_POLICY": "PASSIVE", "GOMP_SPINCOUNT": str(spin)}


def launch() -> None:
    """Start numba's thread pool (once; the import does) and take the variables the import set
    out of the environment again (module docstring). A no-op after the first call."""
    global _LAUNCHED
    if _LAUNCHED:
        return
    with _LOCK:
        if _LAUNCHED:
            return
        compat.launch_threads()
        for k, v in _ADDED.items():
            if os.environ.get(k) == v:
                del os.environ[k]
        _LAUNCHED = True


def num_threads() -> int:
    """numba's thread count (``NUMBA_NUM_THREADS``, ``numba.set_num_threads``), the pool
    started by :func:`launch` first."""
    launch()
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


# numba's pool starts now (~1 ms), with these settings, which then leave the environment again
# (module docstring)
_ADDED = {} if compat.pool_started() else _pool_settings()
os.environ.update(_ADDED)
try:
    launch()
except ValueError:  # no threading layer (say NUMBA_THREADING_LAYER=tbb without tbb): numba
    for _k in _ADDED:  # raises again at the first parallel call, where it matters
        os.environ.pop(_k, None)
