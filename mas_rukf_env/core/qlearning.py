"""Tabular Q-learning on the (Q, R) grid, Algorithms 1-2 (pure functions on arrays).

A table has shape ``(..., C, D, 5)``: one value per grid cell (the learner's state s) and move
(:data:`mas_rukf_env.core.grid.MOVES`). The same functions serve ``simulate(estimator="rukf")``
and the ``mas_rukf_env.agents.tabular_q`` policy that drives the environments.
"""

from __future__ import annotations

import numpy as np

from .grid import MOVES, apply_move

__all__ = ["STAY", "epsilon_greedy", "greedy", "q_update", "value"]

STAY = 4
N_MOVES = MOVES.shape[0]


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

    Ties are broken at random when ``rng`` is given (Algorithm 2), else in favour of "stay" and
    then the lowest index (the safe output filter: an untried grid never moves it).
    """
    row = _row(table, cells)
    best = row.max(axis=-1, keepdims=True)
    is_best = row >= best
    if rng is None:
        stay_best = is_best[..., STAY]
        first = np.argmax(is_best, axis=-1)
        return np.where(stay_best, STAY, first)
    noise = rng.random(row.shape)
    return np.argmax(np.where(is_best, noise, -1.0), axis=-1)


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
    """Q(s,a) <- Q(s,a) + alpha (r + gamma V(s') - Q(s,a)) with s' = s + a (line 17).

    ``table (..., C, D, 5)``, ``cells (..., 2)``, ``moves (...)``, ``reward (...)``. Returns a new table.
    """
    shape = table.shape[-3:-1]
    lead = int(np.prod(table.shape[:-3], dtype=np.int64))
    if cells.reshape(-1, 2).shape[0] != lead:
        raise ValueError(f"cells: expected {lead} learners, got {cells.reshape(-1, 2).shape[0]}")
    nxt = apply_move(cells, moves, shape)
    out = table.copy()
    flat = out.reshape(-1, *table.shape[-3:])
    c = cells.reshape(-1, 2)
    m = np.asarray(moves).reshape(-1)
    r = np.asarray(reward, dtype=np.float64).reshape(-1)
    v = value(table, nxt).reshape(-1)
    idx = np.arange(lead)
    q = flat[idx, c[:, 0], c[:, 1], m]
    flat[idx, c[:, 0], c[:, 1], m] = q + alpha * (r + gamma * v - q)
    return flat.reshape(table.shape)
