"""The compiled cells of a period (``core.cells.period_cells``) against the rules it twins:
``grid.apply_move``, ``grid.index_cell``, ``wiring.moves_from_draw`` (``grid.neighbour_moves``)
and the env's move inference, the cell tables and the [-1, 1] map, bit for bit."""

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


def _numpy(prev, act, by_cell, literal, cfg, raw, t):  # type: ignore[no-untyped-def]
    """The numpy path the env took before the compiled pass."""
    shape = cfg.grid.shape
    out = G.index_cell(act, shape) if by_cell else G.apply_move(prev, act, shape)
    if literal:
        probe = out
        pm = TuningCore._infer_move(prev, out) if by_cell else act.copy()
    else:
        pm = wiring.moves_from_draw(cfg, raw, out)
        probe = G.apply_move(out, pm, shape)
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
