"""Whole-episode runs of the built-in estimators: ``simulate(cfg, estimator=..., seed=...)``.

Estimators:
    ``"nominal"``  the output filter uses the nominal (mis-specified) Q and R.
    ``"oracle"``   the output filter uses this episode's true Q and R.
    ``"fixed:i,j"`` the output filter uses grid cell (i, j).
    ``"aukf"``     the output filter is the adaptive UKF (starting from the nominal Q and R).
    ``"rukf"``     Algorithm 1 online: nominal UKF, grid UKF and output filter with a tabular
                   Q-learner per agent, wired as ``cfg.tuning.mode`` says (``literal``/``safe``).
    a policy       any object with ``act(observations, infos) -> actions`` (and optionally
                   ``reset(env)``), run through the PettingZoo environment.

Every variant calls :func:`mas_rukf_env.core.sim.step` once per decision period.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .config import ScenarioConfig
from .core import grid as G
from .core import metrics as M
from .core import qlearning as QL
from .core import sim
from .core.kernel import NOM, OUT, PROBE
from .core.rewards import probe_advantage
from .core.rng import make_streams
from .scenarios import get_scenario

__all__ = ["SimResult", "parse_estimator", "simulate"]


@dataclass
class SimResult:
    """Time series of one episode (N plant steps actually run, P periods, A agents).

    t ``(N,)``; x, x_hat ``(N, A, 4)`` true and output-filter states; u ``(N, A, 2)``;
    x0 ``(N, 2)`` leader; aem, rem ``(N,)`` AEM_est/REM_est (Eqs. 28-29, on estimates);
    aem_true, rem_true ``(N,)`` the same on true states; rmse ``(N,)`` true position estimation
    RMSE over agents; tracking ``(N,)`` true tracking error over agents;
    cells ``(P, A, 2)`` output filter's grid cell per period (-1 when not a grid cell);
    probe_cells ``(P, A, 2)``; rewards ``(P, A)`` the learner's rewards (``rukf``) or the
    env's rewards (a policy); nis, nees ``(P, A)`` output
    filter's mean NIS/NEES per period; diverged, t_div; wall_time (s, the episode loop only);
    q_table ``(A, C, D, 5)`` for ``rukf``.
    """

    estimator: str
    scenario: str
    seed: int
    t: np.ndarray
    x: np.ndarray
    x_hat: np.ndarray
    u: np.ndarray
    x0: np.ndarray
    aem: np.ndarray
    rem: np.ndarray
    aem_true: np.ndarray
    rem_true: np.ndarray
    rmse: np.ndarray
    tracking: np.ndarray
    cells: np.ndarray
    probe_cells: np.ndarray
    rewards: np.ndarray
    nis: np.ndarray
    nees: np.ndarray
    diverged: bool
    t_div: float
    wall_time: float
    q_table: np.ndarray | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def at(self, series: str, time_s: float) -> float:
        """Value of a time series at the step closest to ``time_s`` (``nan`` after divergence)."""
        arr = getattr(self, series)
        if len(self.t) == 0 or time_s > self.t[-1] + 1e-9:
            return float("nan")
        return float(arr[int(np.argmin(np.abs(self.t - time_s)))])

    def window_rms(self, series: str, t0: float, t1: float) -> float:
        """Root mean square of a series over [t0, t1] (``nan`` if the episode ended before t1)."""
        if len(self.t) == 0 or self.t[-1] < t1 - 1e-9:
            return float("nan")
        arr = getattr(self, series)
        m = (self.t >= t0 - 1e-9) & (self.t <= t1 + 1e-9)
        return float(np.sqrt(np.mean(arr[m] ** 2)))


def parse_estimator(estimator: str, cfg: ScenarioConfig) -> tuple[str, tuple[int, int] | None]:
    """Validate an estimator name; ``"fixed:i,j"`` -> ("fixed", (i, j))."""
    if estimator in ("nominal", "oracle", "aukf", "rukf"):
        return estimator, None
    if isinstance(estimator, str) and estimator.startswith("fixed:"):
        try:
            i, j = (int(v) for v in estimator[6:].split(","))
        except ValueError:
            raise ValueError(f"estimator={estimator!r}: expected 'fixed:i,j' with integers") from None
        C, D = cfg.grid.shape
        if not (0 <= i < C and 0 <= j < D):
            raise ValueError(f"estimator={estimator!r}: cell outside the {C}x{D} grid")
        return "fixed", (i, j)
    raise ValueError(
        f"estimator={estimator!r}: must be 'nominal', 'oracle', 'fixed:i,j', 'aukf', 'rukf' or a policy"
    )


def simulate(
    cfg: ScenarioConfig | str,
    estimator: Any = "rukf",
    seed: int = 0,
    record: bool = True,
    q_table: np.ndarray | None = None,
) -> SimResult:
    """Run one whole episode of ``cfg`` with ``estimator`` (see module docstring).

    ``q_table`` (``(A, C, D, 5)``) warm-starts the ``rukf`` learners (learning across episodes).
    """
    if isinstance(cfg, str):
        cfg = get_scenario(cfg)
    if not isinstance(estimator, str):
        from .policy_runner import run_policy

        return run_policy(cfg, estimator, seed)
    kind, cell = parse_estimator(estimator, cfg)
    A = cfg.n_agents
    C, D = cfg.grid.shape
    streams = [make_streams(seed)]
    state = sim.init(cfg, streams, aukf=(kind == "aukf"))
    n_periods = cfg.n_periods
    cells = np.full((n_periods, A, 2), -1, dtype=np.int64)
    probe_cells = np.full((n_periods, A, 2), -1, dtype=np.int64)
    rewards = np.zeros((n_periods, A))
    nis = np.zeros((n_periods, A))
    nees = np.zeros((n_periods, A))
    recs_x, recs_xh, recs_u, recs_n = [], [], [], []

    table = np.zeros((A, C, D, 5)) if q_table is None else np.array(q_table, dtype=np.float64)
    if table.shape != (A, C, D, 5):
        raise ValueError(f"q_table: expected shape {(A, C, D, 5)}, got {table.shape}")
    s_out = np.broadcast_to(np.array(cfg.grid.init_cell), (A, 2)).copy()
    fixed_choice = None
    if kind in ("nominal", "oracle", "aukf", "fixed"):
        if kind == "fixed":
            Q, R = G.cell_matrices(cfg.grid, np.broadcast_to(np.array(cell), (1, A, 2)))
        elif kind == "oracle":
            Q = np.broadcast_to(state.Q_true[:, None], (1, A, 4, 4))
            R = np.broadcast_to(state.R_true[:, None], (1, A, 2, 2))
        else:
            Q = np.broadcast_to(sim.core_params(cfg).Qnom, (1, A, 4, 4))
            R = np.broadcast_to(sim.core_params(cfg).Rnom, (1, A, 2, 2))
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
                a = (
                    streams[0].probe.integers(0, 5, size=A)
                    if tuning.probe == "random-move"
                    else np.full(A, 4)
                )
                probe = G.apply_move(s_out, a, (C, D))
                out_cell = s_out
                state = sim.sync_filter(state, PROBE, OUT)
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
            if tuning.mode == "literal":
                s_out = s_next
                state = sim.sync_filter(state, PROBE, NOM)  # line 20
            else:
                s_out = G.apply_move(s_out, QL.greedy(table, s_out), (C, D))
        nis[p] = out.nis[0, :, OUT]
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
    dt = cfg.plant.dt
    t = (np.arange(n_done) + 1) * dt
    if record and recs_x:
        x = np.concatenate(recs_x)
        xh = np.concatenate(recs_xh)
        u = np.concatenate(recs_u)
    else:
        x = np.zeros((0, A, 4))
        xh = np.zeros((0, A, 4))
        u = np.zeros((0, A, 2))
        t = t[:0]
    x0, _ = M.leader(t)
    n_p = p + 1
    return SimResult(
        estimator=estimator,
        scenario=cfg.name,
        seed=seed,
        t=t,
        x=x,
        x_hat=xh,
        u=u,
        x0=x0,
        aem=M.aem(xh, x0),
        rem=M.rem(xh),
        aem_true=M.aem(x, x0),
        rem_true=M.rem(x),
        rmse=M.rmse(x, xh),
        tracking=M.tracking_error(x, x0),
        cells=cells[:n_p],
        probe_cells=probe_cells[:n_p],
        rewards=rewards[:n_p],
        nis=nis[:n_p],
        nees=nees[:n_p],
        diverged=bool(state.diverged[0]),
        t_div=float(state.t_div[0]),
        wall_time=wall,
        q_table=table if kind == "rukf" else None,
        extra={
            "resets": state.resets[0].copy(),
            "Q_true": state.Q_true[0].copy(),
            "R_true": state.R_true[0].copy(),
        },
    )
