"""The (Q, R) design grid of Fig. 1(a): cells, moves and the matrices they stand for."""

from __future__ import annotations

import numpy as np

from ..config import GridConfig, as_array

__all__ = [
    "MOVES",
    "MOVE_NAMES",
    "apply_move",
    "cell_index",
    "cell_matrices",
    "index_cell",
    "log_range",
    "scale_matrices",
]

# Action order of the "move" action mode. "up"/"down" change the Q index, "left"/"right" the R
# index (Fig. 1(a) draws Q along rows and R along columns); "stay" is the fifth action the
# paper's text allows ("move to adjacent states or remain in its current state").
MOVE_NAMES = ("up", "down", "left", "right", "stay")
MOVES = np.array([[1, 0], [-1, 0], [0, -1], [0, 1], [0, 0]], dtype=np.int64)


def apply_move(cells: np.ndarray, moves: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Move cells ``(..., 2)`` by actions ``(...)``; a move off the grid stays put."""
    new = cells + MOVES[np.asarray(moves, dtype=np.int64)]
    return np.minimum(np.maximum(new, 0, out=new), np.array([shape[0] - 1, shape[1] - 1]), out=new)


def neighbour_moves(cells: np.ndarray, u: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """A uniformly random move that stays on the grid and changes the cell, from draws ``u`` in [0, 1).

    ``cells (..., 2)``, ``u (...)``. Used by the ``"random-neighbour"`` probe: unlike a uniform
    draw over all 5 moves, it never wastes a period on a clipped move or on "stay" (which score 0
    and bias the safe innovation reward against edge cells).
    """
    new = cells[..., None, :] + MOVES[None, :4]  # (..., 4, 2): up, down, left, right
    ok = (new[..., 0] >= 0) & (new[..., 0] < shape[0]) & (new[..., 1] >= 0) & (new[..., 1] < shape[1])
    n_ok = ok.sum(axis=-1)
    k = np.minimum((np.asarray(u) * n_ok).astype(np.int64), np.maximum(n_ok - 1, 0))
    # the k-th valid move: the first index whose running count of valid moves exceeds k
    rank = np.cumsum(ok, axis=-1) - 1
    pick = np.argmax(ok & (rank == k[..., None]), axis=-1)
    return np.where(n_ok > 0, pick, 4).astype(np.int64)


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
