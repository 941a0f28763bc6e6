"""The result of one episode, :class:`SimResult`, and the one builder every runner uses
(:func:`make_result`: the compiled and the stepwise loops of :mod:`mas_rukf_env.simulate`, and
:func:`mas_rukf_env.policy_runner.run_policy`).

A module of its own so that the runners import it without importing each other
(``simulate`` re-exports both names).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .core import metrics as M
from .core.layout import PeriodSeries

__all__ = ["SimResult"]


@dataclass
class SimResult(PeriodSeries):
    """Time series of one episode (N plant steps actually run, P periods, A agents). The first
    six fields (cells to nees) are :class:`~mas_rukf_env.core.layout.PeriodSeries`, the compiled
    episode's :class:`~mas_rukf_env.core.layout.EpisodeResults` too.

    t ``(N,)``; x, x_hat ``(N, A, 4)`` true and output-filter states; u ``(N, A, 2)``;
    x0 ``(N, 2)`` leader; aem, rem ``(N,)`` AEM_est/REM_est (Eqs. 28-29, on estimates);
    aem_true, rem_true ``(N,)`` the same on true states; rmse ``(N,)`` true position estimation
    RMSE over agents; tracking ``(N,)`` true tracking error over agents;
    cells ``(P, A, 2)`` output filter's grid cell per period (-1 when not a grid cell);
    probe_cells ``(P, A, 2)``; rewards ``(P, A)`` the learner's rewards (``rukf``) or the
    env's rewards (a policy); nis, nll, nees ``(P, A)`` output
    filter's mean NIS, innovation NLL (log det S + nu' S^-1 nu) and NEES per period; diverged, t_div; wall_time (s, the episode loop only);
    q_table ``(A, C, D, 5)`` for ``rukf``; extra: the episode's constants (``Q_true``,
    ``R_true``, ``fault_scale``, ``dynamics_scale``, ``resets``) and its noise events ``vscale``,
    ``wscale`` (``(horizon steps, A)`` multipliers of the noise's standard deviation, ``(1, 1)``
    without events; :meth:`event_flags` turns them into flags).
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

    def event_flags(self) -> np.ndarray:
        """``(N, A)`` bool: where an event (see :class:`~mas_rukf_env.config.EventsConfig`) scaled
        an agent's measurement or process noise, over the steps run."""
        n, A = self.x.shape[:2]
        on = np.zeros((n, A), dtype=bool)
        for name in ("vscale", "wscale"):
            s = np.asarray(self.extra.get(name, np.ones((1, 1))))
            if s.shape[0] > 1:
                on |= s[:n] != 1.0
        return on

    def event_rms(self) -> float:
        """True position RMSE over the (step, agent) pairs under an event:
        ``sqrt(mean ||x_i - x_hat_i||^2)`` over :meth:`event_flags` (``nan`` if there are none)."""
        on = self.event_flags()
        if not on.any():
            return float("nan")
        d = self.x[..., :2] - self.x_hat[..., :2]
        return float(np.sqrt((d**2).sum(-1)[on].mean()))

    def window_rms(self, series: str, t0: float, t1: float) -> float:
        """Root mean square of a series over [t0, t1] (``nan`` if the episode ended before t1)."""
        if len(self.t) == 0 or self.t[-1] < t1 - 1e-9:
            return float("nan")
        arr = getattr(self, series)
        m = (self.t >= t0 - 1e-9) & (self.t <= t1 + 1e-9)
        return float(np.sqrt(np.mean(arr[m] ** 2)))


def make_result(
    cfg, estimator, seed, state, q_table, n_p, n_done, cells, probe_cells, rewards, nis, nll, nees, recs, wall
):  # type: ignore[no-untyped-def]
    A = cfg.n_agents
    dt = cfg.plant.dt
    t = (np.arange(n_done) + 1) * dt
    if recs is not None:
        x, xh, u = recs
    else:
        x = np.zeros((0, A, 4))
        xh = np.zeros((0, A, 4))
        u = np.zeros((0, A, 2))
        t = t[:0]
    x0, _ = M.leader(t)
    return SimResult(
        estimator=estimator,
        scenario=cfg.name,
        seed=seed,
        t=t,
        x=x,
        x_hat=xh,
        u=u,
        x0=x0,
        **M.trajectory_metrics(x, xh, x0),
        cells=cells[:n_p],
        probe_cells=probe_cells[:n_p],
        rewards=rewards[:n_p],
        nis=nis[:n_p],
        nll=nll[:n_p],
        nees=nees[:n_p],
        diverged=bool(state.diverged[0]),
        t_div=float(state.t_div[0]),
        wall_time=wall,
        q_table=q_table,
        extra={
            "resets": state.resets[0].copy(),
            "Q_true": state.Q_true[0].copy(),
            "R_true": state.R_true[0].copy(),
            "fault_scale": float(state.fault_scale[0]),
            "dynamics_scale": float(state.dynamics_scale[0]),
            "switch_times": state.switch[0].copy(),
            "time_shift": float(state.time_shift[0]),
            # the episode's noise events, (N_total, A) std multipliers ((1, 1) without events)
            "vscale": state.vscale[0],
            "wscale": state.wscale[0],
        },
    )
