"""The stepwise episode: :func:`mas_rukf_env.simulate` as a Python loop of ``sim.step`` calls.

The readable reference of the compiled episode (:func:`mas_rukf_env.core.episode.run_episode`):
one :func:`mas_rukf_env.core.sim.step` per decision period, the Q-learner between periods in
numpy (:mod:`mas_rukf_env.core.qlearning`'s array API), the wiring of
:mod:`mas_rukf_env.core.wiring` around each period. ``tests/core/test_fastpath.py`` holds the
compiled episode equal to it bit for bit; ``benchmarks/bench_episode.py`` times it (what a
front end that runs the learner between periods pays). It is an oracle, not a package path:
no call of the package runs it.
"""

from __future__ import annotations

import time

import numpy as np

from mas_rukf_env.config import ScenarioConfig
from mas_rukf_env.core import grid as G
from mas_rukf_env.core import qlearning as QL
from mas_rukf_env.core import sim, wiring
from mas_rukf_env.core.layout import OUT
from mas_rukf_env.core.rewards import probe_advantage
from mas_rukf_env.resolver import resolve
from mas_rukf_env.results import SimResult, make_result
from mas_rukf_env.scenarios import get_scenario
from mas_rukf_env.simulate import _fixed_matrices, _start

__all__ = ["simulate_stepwise"]


def simulate_stepwise(
    cfg: ScenarioConfig | str,
    estimator: str = "rukf",
    seed: int = 0,
    record: bool = True,
    q_table: np.ndarray | None = None,
) -> SimResult:
    """:func:`mas_rukf_env.simulate` as a Python loop with one ``sim.step`` per period."""
    if isinstance(cfg, str):
        cfg = get_scenario(cfg)
    found = resolve(estimator, cfg)
    cfg, kind = found.kernel(cfg)
    cell = found.cell
    A = cfg.n_agents
    C, D = cfg.grid.shape
    streams, state, table = _start(cfg, kind, seed, q_table)
    n_periods = cfg.n_periods
    cells = np.full((n_periods, A, 2), -1, dtype=np.int64)
    probe_cells = np.full((n_periods, A, 2), -1, dtype=np.int64)
    rewards = np.zeros((n_periods, A))
    nis = np.zeros((n_periods, A))
    nll = np.zeros((n_periods, A))
    nees = np.zeros((n_periods, A))
    recs_x, recs_xh, recs_u, recs_n = [], [], [], []

    s_out = np.broadcast_to(np.array(cfg.grid.init_cell), (A, 2)).copy()
    fixed_choice = None
    if kind != "rukf":
        Q, R = _fixed_matrices(cfg, state, kind, cell)
        fixed_choice = sim.FilterChoice(Q, R, Q, R)
    tuning = cfg.tuning
    t0 = time.perf_counter()
    n_done = 0
    for p in range(n_periods):
        if fixed_choice is not None:
            state, out = sim.step(
                state, fixed_choice, streams, cfg, run_nominal=False, run_probe=False, record=record
            )
            if cell is not None:
                cells[p] = cell
        else:
            if tuning.mode == "literal":
                # Algorithm 1 lines 7-8: explore, move; grid UKF and output filter both use s'
                a = QL.epsilon_greedy(table, s_out, tuning.epsilon, streams[0].policy)
                s_next = G.apply_move(s_out, a, (C, D))
                probe = s_next
                out_cell = s_next
            else:
                # safe: the probe tries s + a (a uniform), the output filter keeps s this period
                a = wiring.probe_moves(cfg, streams, s_out[None])[0]
                probe = G.apply_move(s_out, a, (C, D))
                out_cell = s_out
            state = wiring.before_period(cfg, state)
            Qo, Ro = G.cell_matrices(cfg.grid, out_cell[None])
            Qp, Rp = G.cell_matrices(cfg.grid, probe[None])
            state, out = sim.step(state, sim.FilterChoice(Qo, Ro, Qp, Rp), streams, cfg, record=record)
            r = probe_advantage(out, cfg)[0]
            alive = not out.diverged[0] or out.steps[0] > 0
            if alive:
                table = QL.q_update(table, s_out, a, r, tuning.alpha, tuning.gamma)
            cells[p] = out_cell
            probe_cells[p] = probe
            rewards[p] = r
            state = wiring.after_period(cfg, state)
            if tuning.mode == "literal":
                s_out = s_next
            else:
                s_out = G.apply_move(s_out, QL.greedy(table, s_out), (C, D))
        nis[p] = out.nis[0, :, OUT]
        nll[p] = out.nll[0, :, OUT]
        nees[p] = out.nees[0]
        n = int(out.steps[0])
        if record and n > 0:
            assert out.x is not None and out.x_hat is not None and out.u is not None
            recs_x.append(out.x[0, :n])
            recs_xh.append(out.x_hat[0, :n])
            recs_u.append(out.u[0, :n])
            recs_n.append(n)
        n_done += n
        if out.diverged[0]:
            break
    wall = time.perf_counter() - t0
    n_p = p + 1
    recs = None
    if record and recs_x:
        recs = (np.concatenate(recs_x), np.concatenate(recs_xh), np.concatenate(recs_u))
    return make_result(
        cfg, estimator, seed, state, table if kind == "rukf" else None, n_p, n_done, cells, probe_cells,
        rewards, nis, nll, nees, recs, wall,
    )  # fmt: skip
