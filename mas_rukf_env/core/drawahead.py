"""Each scenario's noise draws for its next few periods, drawn ahead in blocks.

Per period and scenario, :func:`mas_rukf_env.core.sim.step` needs ``(T, A, 4)`` process and
``(T, A, 2)`` measurement normals, ``(T, A)`` measurement-dropout and ``(T, A, A)`` link-dropout
uniforms (when those faults are on), and the safe wiring needs ``(A,)`` probe draws, each from the
scenario's own generator (:mod:`~mas_rukf_env.core.rng`). Drawn period by period, that is 3-5
numpy calls per scenario and period, ~10 us each, which for 64 scenarios was a quarter of a
vector-env step on two threads.

A generator's bulk draw equals its successive draws (numpy's generators carry any buffered bits
in their state), so :class:`DrawAhead` holds a block of the next ``K`` periods of every stream
per scenario and hands them out period by period: the same numbers as drawing per period
(``tests/envs/test_drawahead.py``). ``K`` is :data:`MAX_PERIODS`, or fewer so that a scenario's
block stays within :data:`BLOCK_BYTES` (at least one period).

When a scenario's block runs out (or it restarts with new streams), every scenario of the batch
is topped up: its unused periods move to the front of its block and the generators continue
after them. So the blocks of a batch stay in step (one refill every ``K`` periods or at a
restart), and a period of the whole batch is one contiguous slab that the kernel reads without a
copy. The refill, :func:`fill_blocks`, runs numba's generators (numpy's algorithms on the
scenarios' own bit generators), for a batch that the kernel spreads over threads
(``sim.PARALLEL_MIN_BATCH``) as chunks of scenarios on the same threads
(:func:`~.threads.run_chunks`), each scenario on one thread: the numbers do not depend on the
thread count, and one thread draws a normal in 3.4 ns against numpy's 10 ns.

The generators run up to ``K`` periods ahead of the episode, so a checkpoint of a
:class:`DrawAhead` holds its blocks (at most :data:`BLOCK_BYTES` per scenario) and cursors.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numba.typed import List

from ..config import ScenarioConfig
from . import sim
from ._jit import njit
from .layout import Draws
from .rng import NoiseStreams
from .threads import run_chunks

__all__ = ["BLOCK_BYTES", "MAX_PERIODS", "DrawAhead", "block_periods", "fill_blocks"]

MAX_PERIODS = 16
"""The most periods drawn ahead per scenario (1 draws period by period, as ``sim.step`` does)."""
BLOCK_BYTES = 64 * 1024
"""A scenario's block of draws stays within this many bytes (at least one period)."""

# the streams drawn ahead, in the order of the saved states
_STREAMS = ("process", "measurement", "meas_dropout", "link_dropout", "probe")
# fill_blocks' probe kinds
_PROBE_NONE, _PROBE_INT, _PROBE_UNIFORM = 0, 1, 2


@njit(cache=True)
def _shift(arr, b, c):  # type: ignore[no-untyped-def]
    """Periods ``c..K-1`` of scenario ``b``'s block to ``0..K-c-1`` (element loops: an array
    assignment between views of one array copies through a temporary)."""
    for k in range(arr.shape[0] - c):
        dst = arr[k, b].reshape(-1)
        src = arr[k + c, b].reshape(-1)
        for i in range(dst.size):
            dst[i] = src[i]


@njit(cache=True)
def _draw(g, arr, b, k0, normal):  # type: ignore[no-untyped-def]
    """Periods ``k0..K-1`` of scenario ``b``'s block from ``g``, in C order: standard normals
    (``normal``) or uniforms."""
    for k in range(k0, arr.shape[0]):
        flat = arr[k, b].reshape(-1)
        for i in range(flat.size):
            flat[i] = g.standard_normal() if normal else g.random()


def _fill_blocks(todo, used, gp, gm, gd, gl, gq, wz, vz, mu, lu, pint, pflt, mu_on, lu_on, probe):  # type: ignore[no-untyped-def]
    """Top up the blocks of scenarios ``todo``: scenario ``b = todo[j]``
    has used the first ``c = used[j]`` periods of its ``(K, B, ...)`` block column ``b``; the
    other ``K - c`` move to the front and the last ``c`` are drawn from the generators ``gp[b]``
    (process), ``gm[b]`` (measurement), ``gd[b]``, ``gl[b]`` (dropouts) and ``gq[b]`` (probe).
    numba's generators run numpy's algorithms on the same bit generators: the numbers, and the
    generators' states after, are those of numpy's bulk draws (tested equal)."""
    K, A = wz.shape[0], wz.shape[3]
    for j in range(todo.size):
        b = todo[j]
        c = used[j]
        _shift(wz, b, c)
        _draw(gp[b], wz, b, K - c, True)
        _shift(vz, b, c)
        _draw(gm[b], vz, b, K - c, True)
        if mu_on:
            _shift(mu, b, c)
            _draw(gd[b], mu, b, K - c, False)
        if lu_on:
            _shift(lu, b, c)
            _draw(gl[b], lu, b, K - c, False)
        if probe == _PROBE_INT:
            _shift(pint, b, c)
            vals = gq[b].integers(0, 5, c * A)
            for k in range(c):
                for a in range(A):
                    pint[K - c + k, b, a] = vals[k * A + a]
        elif probe == _PROBE_UNIFORM:
            _shift(pflt, b, c)
            _draw(gq[b], pflt, b, K - c, False)


fill_blocks = njit(cache=True, nogil=True)(_fill_blocks)
"""Top up the blocks (:func:`_fill_blocks`); releases the GIL, so that :meth:`DrawAhead._refill`
runs chunks of ``todo`` on several threads (:func:`~.threads.run_chunks`, as the kernel)."""


def block_periods(cfg: ScenarioConfig) -> int:
    """``K``: the periods a scenario's block holds under :data:`MAX_PERIODS` and :data:`BLOCK_BYTES`."""
    T, A = cfg.tuning.period, cfg.n_agents
    per = 8 * T * A * 6 + 8 * A
    if cfg.measurement.dropout_prob > 0:
        per += 8 * T * A
    if cfg.fault.link_dropout_prob > 0:
        per += 8 * T * A * A
    return max(1, min(MAX_PERIODS, BLOCK_BYTES // per))


class DrawAhead:
    """Blocks of ``K`` periods of draws for a batch of ``B`` scenarios (see module docstring).

    :meth:`next` returns a period's :class:`~mas_rukf_env.core.layout.Draws` and raw probe draws
    of the scenarios ``idx``, topping up the batch when a block runs out; :meth:`restart` drops
    the blocks of scenarios whose streams were replaced (a reset).
    """

    def __init__(self, cfg: ScenarioConfig, batch_size: int) -> None:
        self.cfg = cfg
        self.batch_size = B = int(batch_size)
        self.periods = K = block_periods(cfg)
        # cursor[b]: the next period of b's block; K: used up (or never drawn)
        self.cursor = np.full(B, K, dtype=np.int64)
        T, A = cfg.tuning.period, cfg.n_agents
        # period first, (K, B, ...): the period of a batch in step is one contiguous slab
        self.wz = np.empty((K, B, T, A, 4))
        self.vz = np.empty((K, B, T, A, 2))
        self.mu = np.empty((K, B, T, A)) if cfg.measurement.dropout_prob > 0 else None
        self.lu = np.empty((K, B, T, A, A)) if cfg.fault.link_dropout_prob > 0 else None
        probe = cfg.tuning.mode == "safe" and cfg.tuning.probe in ("random-move", "random-neighbour")
        dtype = np.int64 if cfg.tuning.probe == "random-move" else np.float64
        self.pr = np.empty((K, B, A), dtype=dtype) if probe else None
        self._caches()

    def _caches(self) -> None:
        B = self.batch_size
        self._ones = (np.ones((B, 1, 1)), np.ones((B, 1, 1, 1)))
        # numba's views of the scenarios' generators, by stream and scenario (built at the first
        # refill; a scenario's entries are replaced when its streams change)
        self._gens: list[Any] | None = None
        self._held: list[list[np.random.Generator] | None] = [None] * B
        self._stale: set[int] = set(range(B))

    def _sync(self, todo: list[int], streams: Sequence[NoiseStreams | None]) -> list[Any]:
        """numba's generator lists (by stream), holding the current streams of scenarios ``todo``
        (those restarted since their last refill are replaced)."""
        if self._gens is None:
            first = streams[todo[0]]
            self._gens = [List([getattr(first, name)] * self.batch_size) for name in _STREAMS]
            self._stale.update(range(self.batch_size))
        for b in self._stale.intersection(todo):
            gens = [getattr(streams[b], name) for name in _STREAMS]
            for lst, g in zip(self._gens, gens):
                lst[b] = g
            self._held[b] = gens  # keeps the generators numba's lists point to alive
            self._stale.discard(b)
        return self._gens

    def _refill(self, streams: Sequence[NoiseStreams | None]) -> None:
        """Top up every scenario that has streams and has used part of its block."""
        todo = [b for b in np.flatnonzero(self.cursor > 0).tolist() if streams[b] is not None]
        if not todo:
            return
        gens = self._sync(todo, streams)
        p3, p4 = _DUMMY
        pr = self.pr if self.pr is not None else p3
        rows = np.asarray(todo, dtype=np.int64)
        used = self.cursor[todo]
        rest = (
            *gens, self.wz, self.vz,
            self.mu if self.mu is not None else p4, self.lu if self.lu is not None else _DUMMY5,
            pr if pr.dtype == np.int64 else _DUMMY_INT, pr if pr.dtype == np.float64 else p3,
            self.mu is not None, self.lu is not None,
            _PROBE_NONE if self.pr is None else _PROBE_INT if pr.dtype == np.int64 else _PROBE_UNIFORM,
        )  # fmt: skip
        threads = sim.thread_count(self.batch_size)
        if threads > 1 and fill_blocks.signatures:  # (the first call compiles on this thread)
            run_chunks(
                lambda j0, j1: fill_blocks(rows[j0:j1], used[j0:j1], *rest),
                rows.size,
                threads,
                sim.CHUNKS_PER_THREAD,
            )
        else:
            fill_blocks(rows, used, *rest)
        self.cursor[todo] = 0

    def restart(self, idx: np.ndarray) -> None:
        """Scenarios ``idx`` start new streams: their next period draws a new block."""
        self.cursor[idx] = self.periods
        self._stale.update(np.asarray(idx).tolist())

    def next(
        self, idx: np.ndarray, streams: Sequence[NoiseStreams | None]
    ) -> tuple[Draws, np.ndarray | None]:
        """The next period's draws of scenarios ``idx`` (``streams``: the whole batch's, by
        scenario): ``Draws`` of the whole batch whose rows ``idx`` are these (the other rows are
        not draws to use: for ``sim.step(..., active=...)``), and the raw probe draws ``(n, A)``
        of ``idx`` (``None`` when no probe is drawn). Read-only: the arrays may be views of the
        blocks."""
        cur = self.cursor[idx]
        if np.any(cur >= self.periods):
            self._refill(streams)
            cur = self.cursor[idx]
        self.cursor[idx] = cur + 1
        pr = self.pr[cur, idx] if self.pr is not None else None
        c = int(cur[0])
        if bool(np.all(cur == c)):
            pick: Any = c  # the stepping scenarios are in step: the period's slab, no copy
        else:
            rows = np.zeros(self.batch_size, dtype=np.int64)
            rows[idx] = cur
            pick = (rows, np.arange(self.batch_size))
        wz, vz = self.wz[pick], self.vz[pick]
        mu = self.mu[pick] if self.mu is not None else self._ones[0]
        lu = self.lu[pick] if self.lu is not None else self._ones[1]
        return Draws(wz, vz, mu, lu), pr

    def __getstate__(self) -> dict[str, Any]:
        # the blocks and cursors; numba's generator lists are rebuilt at the next refill
        return {k: v for k, v in self.__dict__.items() if k not in ("_ones", "_gens", "_held", "_stale")}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._caches()


# fill_blocks' stand-ins for the blocks a config does not draw (one compiled signature)
_DUMMY = (np.zeros((1, 1, 1)), np.zeros((1, 1, 1, 1)))
_DUMMY5 = np.zeros((1, 1, 1, 1, 1))
_DUMMY_INT = np.zeros((1, 1, 1), dtype=np.int64)
