"""Tabular Q-learning on the (Q, R) grid, Algorithms 1-2.

A table has shape ``(..., C, D, 5)``: one value per grid cell (the learner's state s) and move
(:data:`mas_rukf_env.core.grid.MOVES`). The rules are compiled functions of one learner
(:func:`~.grid.move_cell`, :func:`greedy_stay`, :func:`greedy_noise`, :func:`q_update_row`), which the
compiled episode (:mod:`mas_rukf_env.core.episode`) calls directly and the array API below
(:func:`greedy`, :func:`epsilon_greedy`, :func:`q_update`) runs over many learners, for
``simulate``'s stepwise loop and the ``mas_rukf_env.agents.tabular_q`` policy that drives the
environments. ``tests/core/test_qlearning.py`` holds them to numpy oracles.
"""

from __future__ import annotations

import numpy as np

from ._jit import njit
from .grid import MOVES, move_cell

__all__ = [
    "STAY",
    "epsilon_greedy",
    "greedy",
    "greedy_noise",
    "greedy_stay",
    "q_update",
    "q_update_row",
    "row_max",
    "value",
]

STAY = 4
N_MOVES = MOVES.shape[0]


@njit(cache=True)
def row_max(row: np.ndarray) -> float:
    """max_a Q(s, a) of one table row ``(5,)``: V(s) (Algorithm 1 line 18), the first maximum
    in index order (NaN entries never win)."""
    best = row[0]
    for a in range(1, row.shape[0]):
        if row[a] > best:
            best = row[a]
    return best


@njit(cache=True)
def greedy_stay(row: np.ndarray) -> int:
    """argmax of ``row (5,)`` with ties to "stay", then to the first (the safe output filter:
    an untried grid never moves it)."""
    best = row_max(row)
    if row[STAY] >= best:
        return STAY
    for a in range(row.shape[0]):
        if row[a] >= best:
            return a
    return 0


@njit(cache=True)
def greedy_noise(row: np.ndarray, noise: np.ndarray) -> int:
    """argmax of ``row (5,)`` with random ties (Algorithm 2): among the maxima, the move with the
    largest ``noise (5,)`` draw in [0, 1)."""
    best = row_max(row)
    pick = 0
    top = -2.0
    for a in range(row.shape[0]):
        v = noise[a] if row[a] >= best else -1.0
        if v > top:
            top = v
            pick = a
    return pick


@njit(cache=True)
def q_update_row(
    table: np.ndarray, c0: int, c1: int, move: int, reward: float, alpha: float, gamma: float
) -> None:
    """Q(s,a) <- Q(s,a) + alpha (r + gamma V(s') - Q(s,a)), s' = s + a (line 17), of one
    learner's table ``(C, D, 5)`` in place."""
    C = table.shape[0]
    D = table.shape[1]
    n0, n1 = move_cell(c0, c1, move, C, D)
    v = row_max(table[n0, n1])
    q = table[c0, c1, move]
    table[c0, c1, move] = q + alpha * (reward + gamma * v - q)


@njit(cache=True)
def _greedy_rows(rows: np.ndarray, noise: np.ndarray, random_ties: bool, out: np.ndarray) -> None:
    for k in range(rows.shape[0]):
        out[k] = greedy_noise(rows[k], noise[k]) if random_ties else greedy_stay(rows[k])


@njit(cache=True)
def _q_update_rows(
    tables: np.ndarray, cells: np.ndarray, moves: np.ndarray, reward: np.ndarray, alpha: float, gamma: float
) -> None:
    for k in range(tables.shape[0]):
        q_update_row(tables[k], cells[k, 0], cells[k, 1], moves[k], reward[k], alpha, gamma)


def value(table: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """V(s) = max_a Q(s, a) (Algorithm 1 line 18) for cells ``(..., 2)``."""
    return np.take_along_axis(
        table.reshape(*table.shape[:-3], -1, N_MOVES),
        (cells[..., 0] * table.shape[-2] + cells[..., 1])[..., None, None],
        axis=-2,
    )[..., 0, :].max(axis=-1)


def _row(table: np.ndarray, cells: np.ndarray) -> np.ndarray:
    flat = table.reshape(*table.shape[:-3], -1, N_MOVES)
    idx = cells[..., 0] * table.shape[-2] + cells[..., 1]
    return np.take_along_axis(flat, idx[..., None, None], axis=-2)[..., 0, :]


def greedy(table: np.ndarray, cells: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
    """argmax_a Q(s, a) for cells ``(..., 2)``.

    Ties are broken at random when ``rng`` is given (Algorithm 2; one ``rng.random((..., 5))``
    draw), else in favour of "stay" and then the lowest index (:func:`greedy_stay`).
    """
    row = _row(table, cells)
    rows = np.ascontiguousarray(row.reshape(-1, N_MOVES), dtype=np.float64)
    out = np.empty(rows.shape[0], dtype=np.int64)
    if rng is None:
        _greedy_rows(rows, rows, False, out)
    else:
        noise = rng.random(row.shape).reshape(-1, N_MOVES)
        _greedy_rows(rows, noise, True, out)
    return out.reshape(row.shape[:-1])


def epsilon_greedy(
    table: np.ndarray, cells: np.ndarray, epsilon: float, rng: np.random.Generator
) -> np.ndarray:
    """Algorithm 2: a random move with probability epsilon, else greedy with random ties."""
    explore = rng.random(cells.shape[:-1]) < epsilon
    rand = rng.integers(0, N_MOVES, size=cells.shape[:-1])
    return np.where(explore, rand, greedy(table, cells, rng))


def q_update(
    table: np.ndarray, cells: np.ndarray, moves: np.ndarray, reward: np.ndarray, alpha: float, gamma: float
) -> np.ndarray:
    """:func:`q_update_row` of every learner: ``table (..., C, D, 5)``, ``cells (..., 2)``,
    ``moves (...)``, ``reward (...)``. Returns a new table."""
    lead = int(np.prod(table.shape[:-3], dtype=np.int64))
    if cells.reshape(-1, 2).shape[0] != lead:
        raise ValueError(f"cells: expected {lead} learners, got {cells.reshape(-1, 2).shape[0]}")
    out = np.array(table, dtype=np.float64, order="C")
    _q_update_rows(
        out.reshape(-1, *table.shape[-3:]),
        np.ascontiguousarray(cells.reshape(-1, 2), dtype=np.int64),
        np.ascontiguousarray(np.asarray(moves).reshape(-1), dtype=np.int64),
        np.ascontiguousarray(np.broadcast_to(np.asarray(reward, dtype=np.float64).reshape(-1), (lead,))),
        float(alpha),
        float(gamma),
    )
    return out
