"""The (Q, R) design grid of Fig. 1(a): cells, moves and the matrices they stand for.

The move rules are compiled functions of one cell (:func:`move_cell`, :func:`neighbour_move`);
the array API (:func:`apply_move`, :func:`neighbour_moves`), the env's compiled cells pass
(:mod:`mas_rukf_env.core.cells`) and the compiled episode run them. ``tests/core/test_cells.py``
holds them to numpy oracles.
"""

from __future__ import annotations

import numpy as np

from ..config import GridConfig, as_array
from ._jit import njit

__all__ = [
    "MOVES",
    "MOVE_NAMES",
    "apply_move",
    "cell_index",
    "cell_matrices",
    "index_cell",
    "log_range",
    "move_cell",
    "neighbour_move",
    "neighbour_moves",
    "scale_matrices",
]

# Action order of the "move" action mode. "up"/"down" change the Q index, "left"/"right" the R
# index (Fig. 1(a) draws Q along rows and R along columns); "stay" is the fifth action the
# paper's text allows ("move to adjacent states or remain in its current state").
MOVE_NAMES = ("up", "down", "left", "right", "stay")
MOVES = np.array([[1, 0], [-1, 0], [0, -1], [0, 1], [0, 0]], dtype=np.int64)


@njit(cache=True)
def move_cell(c0: int, c1: int, move: int, C: int, D: int) -> tuple[int, int]:
    """Cell (c0, c1) after move ``move`` on a C x D grid; a move off the grid stays put."""
    return min(max(c0 + MOVES[move, 0], 0), C - 1), min(max(c1 + MOVES[move, 1], 0), D - 1)


@njit(cache=True)
def neighbour_move(c0: int, c1: int, u: float, C: int, D: int) -> int:
    """A uniformly random move that stays on the grid and changes the cell, from a draw ``u`` in
    [0, 1): the ``k``-th on-grid move of up, down, left, right, ``k = min(int(u n_ok), n_ok - 1)``;
    4 ("stay") when none stays on the grid.

    Used by the ``"random-neighbour"`` probe: unlike a uniform draw over all 5 moves, it never
    wastes a period on a clipped move or on "stay" (which score 0 and bias the safe innovation
    reward against edge cells).
    """
    n_ok = 0
    for m in range(4):
        r, c = c0 + MOVES[m, 0], c1 + MOVES[m, 1]
        if 0 <= r < C and 0 <= c < D:
            n_ok += 1
    if n_ok == 0:
        return 4
    k = min(int(u * n_ok), n_ok - 1)
    for m in range(4):
        r, c = c0 + MOVES[m, 0], c1 + MOVES[m, 1]
        if 0 <= r < C and 0 <= c < D:
            if k == 0:
                return m
            k -= 1
    return 4  # not reached


@njit(cache=True)
def _apply_moves(cells: np.ndarray, moves: np.ndarray, C: int, D: int, out: np.ndarray) -> None:
    for k in range(cells.shape[0]):
        out[k, 0], out[k, 1] = move_cell(cells[k, 0], cells[k, 1], moves[k], C, D)


@njit(cache=True)
def _neighbour_moves(cells: np.ndarray, u: np.ndarray, C: int, D: int, out: np.ndarray) -> None:
    for k in range(cells.shape[0]):
        out[k] = neighbour_move(cells[k, 0], cells[k, 1], u[k], C, D)


def apply_move(cells: np.ndarray, moves: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Move cells ``(..., 2)`` by actions ``(...)`` (:func:`move_cell` of each)."""
    cells = np.asarray(cells, dtype=np.int64)
    moves = np.asarray(moves, dtype=np.int64)
    lead = np.broadcast_shapes(cells.shape[:-1], moves.shape)
    flat = np.ascontiguousarray(np.broadcast_to(cells, (*lead, 2)).reshape(-1, 2))
    out = np.empty_like(flat)
    _apply_moves(
        flat, np.ascontiguousarray(np.broadcast_to(moves, lead).reshape(-1)), shape[0], shape[1], out
    )
    return out.reshape(*lead, 2)


def neighbour_moves(cells: np.ndarray, u: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """:func:`neighbour_move` of cells ``(..., 2)`` with draws ``u (...)``."""
    cells = np.asarray(cells, dtype=np.int64)
    lead = cells.shape[:-1]
    out = np.empty(int(np.prod(lead, dtype=np.int64)), dtype=np.int64)
    uu = np.ascontiguousarray(np.broadcast_to(np.asarray(u, dtype=np.float64), lead).reshape(-1))
    _neighbour_moves(np.ascontiguousarray(cells.reshape(-1, 2)), uu, shape[0], shape[1], out)
    return out.reshape(lead)


def cell_index(cells: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(i, j) -> i * D + j."""
    return cells[..., 0] * shape[1] + cells[..., 1]


def index_cell(index: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """i * D + j -> (i, j)."""
    index = np.asarray(index, dtype=np.int64)
    return np.stack([index // shape[1], index % shape[1]], axis=-1)


def cell_matrices(grid: GridConfig, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cells ``(..., 2)`` -> Q ``(..., 4, 4)`` and R ``(..., 2, 2)``."""
    q = as_array(grid.q_values)[cells[..., 0]]
    r = as_array(grid.r_values)[cells[..., 1]]
    return q[..., None, None] * as_array(grid.Q_shape), r[..., None, None] * as_array(grid.R_shape)


def log_range(grid: GridConfig) -> tuple[tuple[float, float], tuple[float, float]]:
    """The log10 range of the grid's Q and R scales (continuous action mode)."""
    q = np.log10(as_array(grid.q_values))
    r = np.log10(as_array(grid.r_values))
    return (float(q[0]), float(q[-1])), (float(r[0]), float(r[-1]))


def scale_matrices(grid: GridConfig, log_q: np.ndarray, log_r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Continuous log10 scales ``(...)`` -> Q ``(..., 4, 4)`` and R ``(..., 2, 2)``."""
    q = np.power(10.0, np.asarray(log_q, dtype=np.float64))
    r = np.power(10.0, np.asarray(log_r, dtype=np.float64))
    return q[..., None, None] * as_array(grid.Q_shape), r[..., None, None] * as_array(grid.R_shape)
