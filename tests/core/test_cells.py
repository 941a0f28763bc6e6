"""The compiled cells of a period (``core.cells.period_cells``) and the compiled move rules of
``core.grid`` against numpy oracles: the moves (this file's ``_np_apply_move``,
``_np_neighbour_moves``: the numpy forms of the earlier releases), ``grid.index_cell``,
``wiring.moves_from_draw`` and the env's move inference, the cell tables and the [-1, 1] map,
bit for bit."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mas_rukf_env import get_scenario
from mas_rukf_env.config import as_array
from mas_rukf_env.core import grid as G
from mas_rukf_env.core import wiring
from mas_rukf_env.core.cells import PROBE_KINDS, PROBE_NEIGHBOUR, CellTables, cell_tables, period_cells
from mas_rukf_env.envs.base import TuningCore


def _grid_cfg(C: int, D: int, probe: str):  # type: ignore[no-untyped-def]
    cfg = get_scenario("default/uncertain-dynamics")
    grid = dataclasses.replace(
        cfg.grid, q_values=tuple(np.geomspace(1e-4, 1e-1, C)), r_values=tuple(np.geomspace(1e-3, 1.0, D)),
        init_cell=(0, 0),
    )  # fmt: skip
    return dataclasses.replace(cfg, grid=grid, tuning=dataclasses.replace(cfg.tuning, probe=probe))


def _tables(cfg) -> CellTables:  # type: ignore[no-untyped-def]
    C, D = cfg.grid.shape
    span = np.array([C - 1.0, D - 1.0])
    scale = np.where(span > 0, 2.0 / np.where(span > 0, span, 1.0), 0.0)
    return cell_tables(cfg.grid, scale, np.where(span > 0, -1.0, 0.0))


def _np_apply_move(cells: np.ndarray, moves: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    new = cells + G.MOVES[np.asarray(moves, dtype=np.int64)]
    return np.minimum(np.maximum(new, 0), np.array([shape[0] - 1, shape[1] - 1]))


def _np_neighbour_moves(cells: np.ndarray, u: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    new = cells[..., None, :] + G.MOVES[None, :4]  # (..., 4, 2): up, down, left, right
    ok = (new[..., 0] >= 0) & (new[..., 0] < shape[0]) & (new[..., 1] >= 0) & (new[..., 1] < shape[1])
    n_ok = ok.sum(axis=-1)
    k = np.minimum((np.asarray(u) * n_ok).astype(np.int64), np.maximum(n_ok - 1, 0))
    rank = np.cumsum(ok, axis=-1) - 1
    pick = np.argmax(ok & (rank == k[..., None]), axis=-1)
    return np.where(n_ok > 0, pick, 4).astype(np.int64)


@pytest.mark.parametrize("shape", [(4, 4), (1, 5), (3, 1), (1, 1)])
def test_grid_move_rules_equal_numpy_oracles(shape) -> None:  # type: ignore[no-untyped-def]
    C, D = shape
    rng = np.random.default_rng(C * 7 + D)
    cells = np.stack([rng.integers(0, C, (5, 6)), rng.integers(0, D, (5, 6))], -1)
    moves = rng.integers(0, 5, (5, 6))
    u = rng.random((5, 6))
    u[0, :2] = [0.0, np.nextafter(1.0, 0.0)]
    for c, m in (
        (cells, moves),
        (cells[0, 0], moves[0, 0]),
        (cells[0], moves[0, 0]),
        (cells[0, 0], moves[0]),
    ):
        np.testing.assert_array_equal(G.apply_move(c, m, shape), _np_apply_move(c, m, shape))
    got = G.neighbour_moves(cells, u, shape)
    assert got.dtype == np.int64
    np.testing.assert_array_equal(got, _np_neighbour_moves(cells, u, shape))
    assert G.move_cell(0, 0, 1, C, D) == (0, 0)  # "down" off the grid stays put


def _numpy(prev, act, by_cell, literal, cfg, raw, t):  # type: ignore[no-untyped-def]
    """The numpy path the env took before the compiled pass."""
    shape = cfg.grid.shape
    out = G.index_cell(act, shape) if by_cell else _np_apply_move(prev, act, shape)
    if literal:
        probe = out
        pm = TuningCore._infer_move(prev, out) if by_cell else act.copy()
    else:
        if cfg.tuning.probe == "random-neighbour":
            pm = _np_neighbour_moves(out, raw, shape)
        else:
            pm = wiring.moves_from_draw(cfg, raw, out)
        probe = _np_apply_move(out, pm, shape)
    Qo, Ro = G.cell_matrices(cfg.grid, out)
    Qp, Rp = G.cell_matrices(cfg.grid, probe)
    lq, lr = np.log10(as_array(cfg.grid.q_values)), np.log10(as_array(cfg.grid.r_values))
    log = lambda c: np.stack([lq[c[..., 0]], lr[c[..., 1]]], -1)  # noqa: E731
    point = lambda c: c * t.scale + t.shift  # noqa: E731
    return out, log(out), pm, probe, log(probe), point(out), point(probe), Qo, Ro, Qp, Rp


@pytest.mark.parametrize("shape", [(4, 4), (1, 5), (3, 1), (2, 6)])
@pytest.mark.parametrize("probe", list(PROBE_KINDS))
@pytest.mark.parametrize("by_cell", [False, True])
@pytest.mark.parametrize("literal", [False, True])
def test_period_cells_is_the_numpy_rules(shape, probe, by_cell, literal) -> None:  # type: ignore[no-untyped-def]
    C, D = shape
    cfg = _grid_cfg(C, D, probe)
    t = _tables(cfg)
    rng = np.random.default_rng(C * 10 + D)
    n, A = 9, 6
    prev = np.stack([rng.integers(0, C, (n, A)), rng.integers(0, D, (n, A))], -1)
    act = rng.integers(0, C * D, (n, A)) if by_cell else rng.integers(0, len(G.MOVES), (n, A))
    raw = {"random-move": rng.integers(0, 5, (n, A)), "random-neighbour": rng.random((n, A))}.get(probe)
    # a uniform at the edges of [0, 1) picks the first and the last valid move
    if probe == "random-neighbour":
        raw[0, :3] = 0.0
        raw[1, :3] = np.nextafter(1.0, 0.0)
    got = period_cells(prev, act, by_cell, literal, PROBE_KINDS[probe], raw, t)
    want = _numpy(prev, act, by_cell, literal, cfg, raw, t)
    names = ["out_cell", "out_log", "probe_moves", "probe_cell", "probe_log", "out_point", "probe_point"]
    for name, g, w in zip(names + ["Q_out", "R_out", "Q_probe", "R_probe"], got, want):
        assert g.shape == w.shape, name
        np.testing.assert_array_equal(g, w, err_msg=name)
        assert g.dtype == (np.int64 if name in ("out_cell", "probe_moves", "probe_cell") else np.float64), (
            name
        )


def test_a_lone_cell_has_no_neighbour_and_stays() -> None:
    """A 1x1 grid: every move is off the grid; the neighbour probe says "stay" (4)."""
    cfg = _grid_cfg(1, 1, "random-neighbour")
    got = period_cells(np.zeros((2, 6, 2), dtype=np.int64), np.zeros((2, 6), dtype=np.int64), False, False,
                       PROBE_NEIGHBOUR, np.full((2, 6), 0.7), _tables(cfg))  # fmt: skip
    assert np.all(got.probe_moves == 4)
    assert np.all(got.probe_cell == 0)
