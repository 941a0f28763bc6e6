"""A custom reward without editing the core: a wrapper that recomputes the reward from the infos.

Every step's infos carry what a reward may need, per agent: ``nis``, ``nll``, ``logdet_s``,
``cell``, ``prev_cell``, ``probe_advantage``, the privileged true ``rmse`` and ``tracking_error``
(for a ceiling, not for a deployable tuner), ``diverged`` and ``t_div``. Here: the NIS
consistency reward -|NIS - 2| minus a penalty for every grid move (smooth tuning), and the
divergence penalty kept. The same rule wraps the Gymnasium env (centralised: the mean over agents)
and the PettingZoo env (one reward per agent).
"""

from __future__ import annotations

import os
from typing import Any

import gymnasium as gym
import numpy as np
from pettingzoo.utils import BaseParallelWrapper

import mas_rukf_env as mre

QUICK = bool(os.environ.get("MAS_RUKF_EXAMPLES_QUICK"))
HORIZON = 2.0 if QUICK else 20.0
MOVE_PENALTY = 0.1


def smooth_nis_reward(nis: np.ndarray, cell: np.ndarray, prev_cell: np.ndarray, diverged: bool) -> np.ndarray:
    """Per agent: -|NIS - 2| - MOVE_PENALTY per grid step moved; -10 in the period the loop is lost."""
    if diverged:
        return np.full(len(nis), -10.0)
    moved = np.abs(np.asarray(cell) - np.asarray(prev_cell)).sum(axis=-1)
    return -np.abs(np.asarray(nis) - 2.0) - MOVE_PENALTY * moved


class SmoothNisReward(gym.Wrapper):
    """Gymnasium (centralised) env: the mean over agents of :func:`smooth_nis_reward`."""

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, _, term, trunc, info = self.env.step(action)
        r = smooth_nis_reward(info["nis"], info["cell"], info["prev_cell"], info["diverged"])
        info["reward_env"], info["reward"] = info["reward"], r
        return obs, float(r.mean()), term, trunc, info


class SmoothNisRewardParallel(BaseParallelWrapper):
    """PettingZoo env: each agent's own :func:`smooth_nis_reward`."""

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        obs, _, terms, truncs, infos = self.env.step(actions)
        agents = list(infos)
        r = smooth_nis_reward(
            [infos[a]["nis"] for a in agents],
            [infos[a]["cell"] for a in agents],
            [infos[a]["prev_cell"] for a in agents],
            infos[agents[0]]["diverged"],
        )
        return obs, {a: float(v) for a, v in zip(agents, r)}, terms, truncs, infos


env = SmoothNisReward(gym.make(mre.ENV_ID, action_mode="move", plant__horizon=HORIZON))
obs, info = env.reset(seed=0)
total, done = 0.0, False
while not done:
    obs, reward, term, trunc, info = env.step(np.full(6, 4))  # stay: no move penalty
    total += reward
    done = term or trunc
print(
    f"Gymnasium, always stay: return {total:.2f} over {info['period']} decisions, diverged={info['diverged']}"
)

penv = SmoothNisRewardParallel(mre.parallel_env(action_mode="move", plant__horizon=HORIZON))
obs, infos = penv.reset(seed=0)
rng = np.random.default_rng(0)
returns = dict.fromkeys(penv.possible_agents, 0.0)
while penv.agents:
    obs, rewards, terms, truncs, infos = penv.step({a: int(rng.integers(5)) for a in penv.agents})
    for a, r in rewards.items():
        returns[a] += r
print(
    f"PettingZoo, random moves: per-agent returns {[round(v, 2) for v in returns.values()]}, "
    f"diverged={infos['agent_0']['diverged']}"
)
