"""The grid Q-learner of Algorithms 1-2 as a policy over the ParallelEnv.

One table ``Q (C, D, 5)`` per agent (or one shared by all agents) over grid cells x moves.

* literal wiring (``cfg.tuning.mode == "literal"``): the agent's move a takes the output cell s
  to s'; the grid UKF and the output filter both use s' (Algorithm 1 lines 7-8, 13, 15), the
  reward is the env's ``probe_advantage`` (line 14), Q(s, a) is updated with V(s') (lines
  17-18) and the next move is epsilon-greedy with random ties (Algorithm 2).
* safe wiring: the env's probe tries s + a_p with a_p uniform; the learner updates
  Q(s, a_p) with ``probe_advantage`` (the probe's advantage over the output filter) and moves
  the output filter greedily along argmax_a Q(s, a) (ties: stay). Exploration never reaches
  the controller.

Learning is online within an episode (as in the paper) and carries across episodes: the
tables persist across ``reset``; :func:`save_q_tables`/:func:`load_q_tables` store them.
"""

from __future__ import annotations

import json
import os
from typing import Any

import numpy as np

from mas_rukf_env.atomic import atomic_write
from mas_rukf_env.core import qlearning as QL

from .base import core_of, require_action_mode

__all__ = ["FORMAT_VERSION", "TabularQTuner", "load_q_tables", "save_q_tables"]

FORMAT_VERSION = 1


class TabularQTuner:
    """Tabular Q-learning tuner (needs ``action_mode="move"``).

    Args:
        shared: one table for all agents instead of one per agent.
        alpha, gamma, epsilon: learning rate, discount, exploration of the literal wiring; ``None``
            takes the scenario's ``cfg.tuning`` values.
        learn: update the tables (``False`` for a frozen evaluation).
        seed: seed of the learner's own generator (epsilon-greedy draws and random ties).
    """

    def __init__(
        self,
        shared: bool = False,
        alpha: float | None = None,
        gamma: float | None = None,
        epsilon: float | None = None,
        learn: bool = True,
        seed: int | None = 0,
    ) -> None:
        for name, v in (("alpha", alpha), ("gamma", gamma), ("epsilon", epsilon)):
            if v is not None and not (0.0 <= float(v) <= 1.0):
                raise ValueError(f"{name}={v!r}: must lie in [0, 1]")
        self.shared = bool(shared)
        self._alpha, self._gamma, self._epsilon = alpha, gamma, epsilon
        self.learn = bool(learn)
        self.rng = np.random.default_rng(seed)
        self.tables: np.ndarray | None = None
        self.mode = "safe"

    def reset(self, env: Any) -> None:
        require_action_mode(env, ("move",), "TabularQTuner")
        core = core_of(env)
        cfg = core.cfg
        C, D = core.grid_shape
        n = 1 if self.shared else core.n_agents
        if self.tables is None:
            self.tables = np.zeros((n, C, D, 5))
        elif self.tables.shape != (n, C, D, 5):
            raise ValueError(f"tables: shape {self.tables.shape} does not fit this env ({(n, C, D, 5)})")
        self.mode = cfg.tuning.mode
        self.alpha = cfg.tuning.alpha if self._alpha is None else float(self._alpha)
        self.gamma = cfg.tuning.gamma if self._gamma is None else float(self._gamma)
        self.epsilon = cfg.tuning.epsilon if self._epsilon is None else float(self._epsilon)
        self.agents = list(env.possible_agents)
        self._last_move: np.ndarray | None = None

    def _per_agent(self) -> np.ndarray:
        assert self.tables is not None
        return (
            np.broadcast_to(self.tables, (len(self.agents), *self.tables.shape[1:]))
            if self.shared
            else self.tables
        )

    def _update(self, s: np.ndarray, a: np.ndarray, r: np.ndarray) -> None:
        assert self.tables is not None
        if self.shared:
            # agents update the shared table one after another (deterministic order)
            for k in range(s.shape[0]):
                self.tables = QL.q_update(
                    self.tables, s[k : k + 1], a[k : k + 1], r[k : k + 1], self.alpha, self.gamma
                )
        else:
            self.tables = QL.q_update(self.tables, s, a, r, self.alpha, self.gamma)

    def _learn(self, live: list[str], idx: list[int], infos: dict[str, dict[str, Any]]) -> None:
        """The Q update for the period whose infos these are (Algorithm 1 lines 17-18)."""
        if not self.learn or not all(infos[a].get("period", 0) > 0 for a in live):
            return
        if self.mode == "literal":
            if self._last_move is not None:
                s = np.array([infos[a]["prev_cell"] for a in live], dtype=np.int64)
                r = np.array([infos[a]["probe_advantage"] for a in live])
                self._update(s, self._last_move[idx], r)
        else:
            s = np.array([infos[a]["probe_base"] for a in live], dtype=np.int64)
            pm = np.array([infos[a]["probe_move"] for a in live], dtype=np.int64)
            r = np.array([infos[a]["probe_advantage"] for a in live])
            ok = pm >= 0
            if ok.any():
                self._update(s[ok], pm[ok], r[ok])

    def finish(self, infos: dict[str, dict[str, Any]]) -> None:
        """Learn from the episode's last period (its infos arrive after the last ``act``)."""
        live = [a for a in self.agents if a in infos]
        self._learn(live, [self.agents.index(a) for a in live], infos)
        self._last_move = None

    def act(self, observations: dict[str, Any], infos: dict[str, dict[str, Any]]) -> dict[str, Any]:
        live = [a for a in self.agents if a in observations]
        idx = [self.agents.index(a) for a in live]
        cell = np.array([infos[a]["cell"] for a in live], dtype=np.int64)
        self._learn(live, idx, infos)
        if self.mode == "literal":
            tables = self._per_agent()[idx]
            moves = QL.epsilon_greedy(tables, cell, self.epsilon, self.rng)
            full = np.full(len(self.agents), 4, dtype=np.int64)
            full[idx] = moves
            self._last_move = full
        else:
            tables = self._per_agent()[idx]
            moves = QL.greedy(tables, cell)
        return {a: int(m) for a, m in zip(live, moves)}


def save_q_tables(path: str, tuner: TabularQTuner, meta: dict[str, Any] | None = None) -> None:
    """Write the tuner's tables atomically (temporary file, then rename) as ``.npz``."""
    if tuner.tables is None:
        raise ValueError("tuner has no tables yet: run it on an env first")
    header = {
        "format_version": FORMAT_VERSION,
        "shared": tuner.shared,
        "shape": list(tuner.tables.shape),
        **(meta or {}),
    }
    tables = tuner.tables
    atomic_write(path, lambda f: np.savez(f, tables=tables, header=np.array(json.dumps(header))))


def load_q_tables(path: str, tuner: TabularQTuner | None = None) -> TabularQTuner:
    """Read tables written by :func:`save_q_tables` into ``tuner`` (a new one by default).

    Raises ``ValueError`` for a missing, truncated or corrupt file or one of another format
    version; nothing is half-loaded.
    """
    if not isinstance(path, str | os.PathLike):
        raise ValueError(f"path={path!r}: must be a str or os.PathLike")
    if not os.path.isfile(path):
        raise ValueError(f"{path}: no such Q-table file")
    try:
        with np.load(path, allow_pickle=False) as z:
            header = json.loads(str(z["header"]))
            tables = np.array(z["tables"], dtype=np.float64)
    except Exception as e:  # zipfile.BadZipFile, KeyError, EOFError, json errors, ...
        raise ValueError(f"{path}: not a readable Q-table file ({type(e).__name__}: {e})") from None
    if not isinstance(header, dict):
        raise ValueError(f"{path}: header {header!r} is not a JSON object")
    version = header.get("format_version")
    if type(version) is not int or version != FORMAT_VERSION:
        raise ValueError(f"{path}: format version {version!r}, expected {FORMAT_VERSION}")
    shared = header.get("shared", False)
    if not isinstance(shared, bool):
        raise ValueError(f"{path}: header field shared={shared!r} is not a bool")
    if list(tables.shape) != header.get("shape") or tables.ndim != 4 or tables.shape[-1] != 5:
        raise ValueError(
            f"{path}: table shape {tables.shape} does not match its header {header.get('shape')}"
        )
    if shared and tables.shape[0] != 1:
        raise ValueError(f"{path}: a shared table must have shape (1, C, D, 5), got {tables.shape}")
    if not np.all(np.isfinite(tables)):
        raise ValueError(f"{path}: tables contain non-finite values")
    # everything is checked: only now touch the tuner
    tuner = tuner or TabularQTuner(shared=shared)
    tuner.shared = shared
    tuner.tables = tables
    return tuner
