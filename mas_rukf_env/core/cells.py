"""The env's grid cells of a period in one compiled pass (``TuningCore.step``, the discrete
action modes ``"move"`` and ``"cell"``).

From the cells the output filter held ``prev (n, A, 2)``, the actions and the raw probe draws,
:func:`period_cells` gives the output filter's new cells, the probe (grid UKF) moves and cells,
their log10 scales, their points on [-1, 1] for the observation, and the four covariance
matrices the kernel reads. It replaces a dozen small numpy calls (about 0.1 ms of a 64-scenario
step); the moves are :mod:`mas_rukf_env.core.grid`'s compiled rules (``move_cell``,
``neighbour_move``), and ``tests/core/test_cells.py`` holds the pass to the array rules of
:mod:`mas_rukf_env.core.grid` and :mod:`mas_rukf_env.core.wiring` (``index_cell``,
``moves_from_draw``, the env's ``_infer_move``).
"""

from typing import NamedTuple

import numpy as np

from ..config import GridConfig, as_array
from ._jit import DirectCall, c64, njit
from .grid import MOVES, cell_matrices, move_cell, neighbour_move

__all__ = ["PROBE_MOVE", "PROBE_NEIGHBOUR", "PROBE_NONE", "CellTables", "PeriodCells", "period_cells"]

PROBE_NONE, PROBE_MOVE, PROBE_NEIGHBOUR = 0, 1, 2
"""How the safe wiring's probe moves come from the raw draws: ``same`` (always "stay"), ``random-move``
(ints in [0, 5)), ``random-neighbour`` (uniforms, :func:`~.grid.neighbour_moves`)."""
PROBE_KINDS = {"same": PROBE_NONE, "random-move": PROBE_MOVE, "random-neighbour": PROBE_NEIGHBOUR}
"""``cfg.tuning.probe`` -> the probe code of :func:`period_cells`."""


class CellTables(NamedTuple):
    """What a config fixes: ``Q (C, 4, 4)`` and ``R (D, 2, 2)`` of every grid index, the log10
    scales ``log (C, D, 2)`` of every cell, and the affine map ``point = cell * scale + shift``
    (``(2,)`` each) onto [-1, 1]."""

    Q: np.ndarray
    R: np.ndarray
    log: np.ndarray
    scale: np.ndarray
    shift: np.ndarray


def cell_tables(grid: GridConfig, scale: np.ndarray, shift: np.ndarray) -> CellTables:
    """The :class:`CellTables` of ``grid`` (``grid.cell_matrices`` of every index, the log10
    scales of every cell), with the point map ``cell * scale + shift``."""
    C, D = grid.shape
    Q, _ = cell_matrices(grid, np.stack([np.arange(C), np.zeros(C, dtype=np.int64)], -1))
    _, R = cell_matrices(grid, np.stack([np.zeros(D, dtype=np.int64), np.arange(D)], -1))
    lq, lr = np.log10(as_array(grid.q_values)), np.log10(as_array(grid.r_values))
    log = np.stack(np.meshgrid(lq, lr, indexing="ij"), axis=-1)
    return CellTables(Q, R, log, c64(scale), c64(shift))


class PeriodCells(NamedTuple):
    """:func:`period_cells`' result for ``n`` scenarios of ``A`` agents."""

    out_cell: np.ndarray  # (n, A, 2) int64
    out_log: np.ndarray  # (n, A, 2)
    probe_moves: np.ndarray  # (n, A) int64, -1 where no single move gives the probe's cell
    probe_cell: np.ndarray  # (n, A, 2) int64
    probe_log: np.ndarray  # (n, A, 2)
    out_point: np.ndarray  # (n, A, 2), the observation's features 0-1
    probe_point: np.ndarray  # (n, A, 2), features 2-3
    Q_out: np.ndarray  # (n, A, 4, 4)
    R_out: np.ndarray  # (n, A, 2, 2)
    Q_probe: np.ndarray  # (n, A, 4, 4)
    R_probe: np.ndarray  # (n, A, 2, 2)


@njit(cache=True)
def _run(prev, act, by_cell, literal, probe, raw, C, D, Qt, Rt, lt, scale, shift, res):  # type: ignore[no-untyped-def]
    out_cell, out_log, pm, probe_cell, probe_log, p_out, p_probe, Qo, Ro, Qp, Rp = res
    n, A = act.shape
    for b in range(n):
        for a in range(A):
            # the output filter's cell: index_cell (cell mode) or apply_move (move mode)
            if by_cell:
                o0, o1 = act[b, a] // D, act[b, a] % D
            else:
                o0, o1 = move_cell(prev[b, a, 0], prev[b, a, 1], act[b, a], C, D)
            # the probe's move and cell (wiring: literal probes the output's cell; safe moves off it)
            if literal:
                g0, g1 = o0, o1
                if by_cell:
                    m = -1
                    for j in range(MOVES.shape[0]):
                        if o0 - prev[b, a, 0] == MOVES[j, 0] and o1 - prev[b, a, 1] == MOVES[j, 1]:
                            m = j
                            break
                else:
                    m = act[b, a]
            else:
                if probe == PROBE_MOVE:
                    m = int(raw[b, a])
                elif probe == PROBE_NEIGHBOUR:
                    m = neighbour_move(o0, o1, raw[b, a], C, D)
                else:
                    m = 4
                g0, g1 = move_cell(o0, o1, m, C, D)
            out_cell[b, a, 0], out_cell[b, a, 1] = o0, o1
            probe_cell[b, a, 0], probe_cell[b, a, 1] = g0, g1
            pm[b, a] = m
            for d in range(2):
                out_log[b, a, d] = lt[o0, o1, d]
                probe_log[b, a, d] = lt[g0, g1, d]
            p_out[b, a, 0] = o0 * scale[0] + shift[0]
            p_out[b, a, 1] = o1 * scale[1] + shift[1]
            p_probe[b, a, 0] = g0 * scale[0] + shift[0]
            p_probe[b, a, 1] = g1 * scale[1] + shift[1]
            for i in range(4):  # element by element: a slice copy per (b, a) costs ~4x more
                for j in range(4):
                    Qo[b, a, i, j] = Qt[o0, i, j]
                    Qp[b, a, i, j] = Qt[g0, i, j]
            for i in range(2):
                for j in range(2):
                    Ro[b, a, i, j] = Rt[o1, i, j]
                    Rp[b, a, i, j] = Rt[g1, i, j]


def period_cells(
    prev: np.ndarray,
    actions: np.ndarray,
    by_cell: bool,
    literal: bool,
    probe: int,
    raw: np.ndarray | None,
    tables: CellTables,
) -> PeriodCells:
    """The period's cells of ``n`` scenarios (module docstring).

    ``prev (n, A, 2)`` int64: the output filter's cells before the period; ``actions (n, A)``
    int64: moves (``by_cell=False``) or cell indices ``i * D + j`` (``by_cell=True``), already
    checked; ``literal``: the literal wiring (the probe filter uses the output filter's cell and
    the move is the action, or the move that led there); else the safe wiring, whose probe
    moves come from ``raw (n, A)`` as ``probe`` (:data:`PROBE_MOVE`, :data:`PROBE_NEIGHBOUR`,
    :data:`PROBE_NONE`) says.
    """
    n, A = actions.shape
    C, D = tables.log.shape[:2]
    res = PeriodCells(
        np.empty((n, A, 2), dtype=np.int64), np.empty((n, A, 2)), np.empty((n, A), dtype=np.int64),
        np.empty((n, A, 2), dtype=np.int64), np.empty((n, A, 2)), np.empty((n, A, 2)), np.empty((n, A, 2)),
        np.empty((n, A, 4, 4)), np.empty((n, A, 2, 2)), np.empty((n, A, 4, 4)), np.empty((n, A, 2, 2)),
    )  # fmt: skip
    r = np.zeros((1, 1)) if raw is None else c64(raw)
    _RUN(
        np.ascontiguousarray(prev, dtype=np.int64), np.ascontiguousarray(actions, dtype=np.int64),
        bool(by_cell), bool(literal), int(probe) if raw is not None else PROBE_NONE, r, C, D,
        *(c64(t) for t in tables), tuple(res),
    )  # fmt: skip
    return res


_RUN = DirectCall(_run)
"""``_run`` without numba's per-call typing of its 25 arguments (~30 us of a 64-scenario step)."""
