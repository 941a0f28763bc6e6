"""Baseline tuners: a fixed cell, the nearest-cell oracle, random moves."""

from __future__ import annotations

from typing import Any

import numpy as np

from .base import core_of, require_action_mode

__all__ = ["EventOracleTuner", "FixedCellTuner", "NearestOracleTuner", "RandomTuner", "widened_grid_config"]


def _towards(cell: tuple[int, int], target: tuple[int, int]) -> int:
    """The move index that brings ``cell`` one step closer to ``target`` (Q first)."""
    i, j = cell
    ti, tj = target
    if ti > i:
        return 0
    if ti < i:
        return 1
    if tj < j:
        return 2
    if tj > j:
        return 3
    return 4


class FixedCellTuner:
    """Hold one cell: ``action_mode="cell"`` sets it at once, ``"move"`` walks there and stays."""

    def __init__(self, cell: tuple[int, int]) -> None:
        self.cell = (int(cell[0]), int(cell[1]))

    def reset(self, env: Any) -> None:
        self.mode = require_action_mode(env, ("cell", "move"), "FixedCellTuner")
        core = core_of(env)
        C, D = core.grid_shape
        if not (0 <= self.cell[0] < C and 0 <= self.cell[1] < D):
            raise ValueError(f"cell={self.cell}: outside the {C}x{D} grid")
        self.D = D

    def act(self, observations: dict[str, Any], infos: dict[str, dict[str, Any]]) -> dict[str, Any]:
        if self.mode == "cell":
            return {a: self.cell[0] * self.D + self.cell[1] for a in observations}
        return {a: _towards(tuple(infos[a]["cell"]), self.cell) for a in observations}


class NearestOracleTuner:
    """The grid cell (or, in continuous mode, the log scales) nearest the episode's true Q and R.

    Privileged: it reads the true noise of the running episode from the env's core. On the
    velocity-structured default grid the true Q is a multiple of Q_shape; where it is not (the
    paper's q*I4 grid) the scale is the geometric mean of diag(Q_true) / diag(Q_shape). The
    exact oracle (the true matrices themselves) is ``simulate(cfg, "oracle")``.
    """

    def reset(self, env: Any) -> None:
        self.mode = require_action_mode(env, ("cell", "move", "continuous"), "NearestOracleTuner")
        self.core = core_of(env)
        self.env = env

    def _target(self) -> tuple[np.ndarray, np.ndarray]:
        cfg = self.core.cfg
        st = self.core.state
        Qs = np.diag(np.asarray(cfg.grid.Q_shape))
        Rs = np.diag(np.asarray(cfg.grid.R_shape))
        q = np.diag(st.Q_true[0])
        r = np.diag(st.R_true[0])
        with np.errstate(divide="ignore"):
            lq = float(np.mean(np.log10(np.maximum(q, 1e-300) / Qs)))
            lr = float(np.mean(np.log10(np.maximum(r, 1e-300) / Rs)))
        log_q = np.log10(np.asarray(cfg.grid.q_values))
        log_r = np.log10(np.asarray(cfg.grid.r_values))
        return np.array([lq, lr]), np.array(
            [int(np.argmin(np.abs(log_q - lq))), int(np.argmin(np.abs(log_r - lr)))]
        )

    def act(self, observations: dict[str, Any], infos: dict[str, dict[str, Any]]) -> dict[str, Any]:
        logs, cell = self._target()
        if self.mode == "cell":
            D = self.core.grid_shape[1]
            return {a: int(cell[0] * D + cell[1]) for a in observations}
        if self.mode == "move":
            return {a: _towards(tuple(infos[a]["cell"]), (int(cell[0]), int(cell[1]))) for a in observations}
        lo = self.core._lo
        hi = self.core._hi
        act = np.clip(2.0 * (logs - lo) / (hi - lo) - 1.0, -1.0, 1.0).astype(np.float32)
        return {a: act.copy() for a in observations}


class RandomTuner:
    """Uniformly random actions from the env's action space, from its own seeded generator."""

    def __init__(self, seed: int | None = 0) -> None:
        self.rng = np.random.default_rng(seed)

    def reset(self, env: Any) -> None:
        self.space = env.action_space(env.possible_agents[0])
        self.mode = core_of(env).action_mode

    def act(self, observations: dict[str, Any], infos: dict[str, dict[str, Any]]) -> dict[str, Any]:
        if self.mode == "continuous":
            return {a: self.rng.uniform(-1, 1, 2).astype(np.float32) for a in observations}
        n = int(self.space.n)
        return {a: int(self.rng.integers(0, n)) for a in observations}


class EventOracleTuner:
    """The event oracle (privileged): a base (Q, R) scaled each period by the true event factor.

    A second ceiling for the benchmark's event tasks: it knows, for the coming decision period,
    each agent's true measurement-noise variance factor (the mean of ``vscale ** 2`` over the
    period's steps: sensor degradation and outliers) and the true process-noise bursts (the mean
    of ``wscale ** 2``), and sets

    * ``log10 r = log10 r0 + log10(mean vscale^2)``;
    * ``log10 q = log10(q0 + (mean wscale^2 - 1) * Q_true[2, 2])`` (the burst's added velocity
      variance on top of the base cell's q, in the grid's Q_shape units).

    It runs in ``action_mode="continuous"`` and needs a grid whose log range covers the scaled
    values (:func:`widened_grid_config`); actions outside it are clipped by the env. Without
    events it holds ``(q0, r0)``, the base cell.
    """

    action_mode = "continuous"

    def __init__(self, log_q0: float, log_r0: float) -> None:
        self.log_q0 = float(log_q0)
        self.log_r0 = float(log_r0)

    def reset(self, env: Any) -> None:
        require_action_mode(env, ("continuous",), "EventOracleTuner")
        self.core = core_of(env)
        from mas_rukf_env.core.grid import log_range

        (self.lq, self.hq), (self.lr, self.hr) = log_range(self.core.cfg.grid)
        self.T = int(self.core.cfg.tuning.period)
        self.agents = list(env.possible_agents)

    def _factor(self, scale: np.ndarray, k: int) -> np.ndarray:
        """Mean variance factor of the coming period per agent, ``(A,)``."""
        s = np.asarray(scale)
        if s.shape[0] == 1:
            return np.ones(len(self.agents))
        w = s[k : k + self.T]
        return (w**2).mean(axis=0) if w.shape[0] else np.ones(len(self.agents))

    def act(self, observations: dict[str, Any], infos: dict[str, dict[str, Any]]) -> dict[str, Any]:
        st = self.core.state
        k = int(st.k[0])
        fv = self._factor(st.vscale[0], k)
        fw = self._factor(st.wscale[0], k)
        qv = np.asarray(st.Q_true[0])[..., 2, 2]  # the true velocity variance, () or (A,)
        log_r = self.log_r0 + np.log10(fv)
        log_q = np.log10(10.0**self.log_q0 + (fw - 1.0) * qv)
        a_q = 2.0 * (log_q - self.lq) / (self.hq - self.lq) - 1.0
        a_r = 2.0 * (log_r - self.lr) / (self.hr - self.lr) - 1.0
        acts = np.clip(np.stack([a_q, a_r], axis=-1), -1.0, 1.0).astype(np.float32)
        return {a: acts[i] for i, a in enumerate(self.agents) if a in observations}


def widened_grid_config(cfg: Any, decades_q: float = 4.0, decades_r: float = 4.5) -> Any:
    """``cfg`` with its grid's Q and R ranges extended upwards by ``decades_q`` / ``decades_r``
    decades (4 values each, log-spaced from the grid's lowest value): the continuous action range
    of :class:`EventOracleTuner`. Nothing else of the scenario changes (same noise draws)."""
    import dataclasses

    g = cfg.grid
    q = np.asarray(g.q_values, dtype=np.float64)
    r = np.asarray(g.r_values, dtype=np.float64)
    qv = tuple(float(v) for v in np.logspace(np.log10(q[0]), np.log10(q[-1]) + decades_q, 4))
    rv = tuple(float(v) for v in np.logspace(np.log10(r[0]), np.log10(r[-1]) + decades_r, 4))
    return dataclasses.replace(cfg, grid=dataclasses.replace(g, q_values=qv, r_values=rv))
