"""``simulate(cfg, estimator=<tuner>)``: a whole episode of a policy through the ParallelEnv.

The tuner (``reset(env)``, ``act(observations, infos) -> actions`` and optionally
``finish(infos)`` after the episode's last step, see :mod:`agents`) drives
:class:`mas_rukf_env.envs.parallel.MasRukfParallelEnv`; the env's core records the per-step
trajectories so that the result has the same time series as the built-in estimators.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from .config import ScenarioConfig
from .core.kernel import OUT
from .envs.base import DEFAULT_REWARD_MODE
from .results import _result

__all__ = ["run_policy"]


def run_policy(
    cfg: ScenarioConfig,
    policy: Any,
    seed: int = 0,
    action_mode: str | None = None,
    reward_mode: str = DEFAULT_REWARD_MODE,
) -> Any:
    """Run ``policy`` for one episode of ``cfg`` with ``seed``; returns a :class:`SimResult`.

    ``action_mode`` defaults to the policy's ``action_mode`` attribute, else ``"move"``; the env's
    ``obs_history`` is the policy's ``obs_history`` attribute, else 1.
    """
    from .envs.parallel import MasRukfParallelEnv

    if not (hasattr(policy, "act") and hasattr(policy, "reset")):
        raise ValueError(f"estimator={policy!r}: a policy needs reset(env) and act(observations, infos)")
    mode = str(action_mode or getattr(policy, "action_mode", "move"))
    env = MasRukfParallelEnv(
        scenario=cfg,
        action_mode=mode,
        reward_mode=reward_mode,
        obs_history=int(getattr(policy, "obs_history", 1)),
    )
    env.core.record = True
    obs, infos = env.reset(seed=seed)
    policy.reset(env)
    A = cfg.n_agents
    xs, xhs, us = [], [], []
    cells, probes, rewards, nis, nll, nees = [], [], [], [], [], []
    t0 = time.perf_counter()
    while env.agents:
        actions = policy.act(obs, infos)
        obs, rew, _, _, infos = env.step(actions)
        out = env.core.last_output
        n = int(out.steps[0])
        if n > 0:
            assert out.x is not None and out.x_hat is not None and out.u is not None
            xs.append(out.x[0, :n])
            xhs.append(out.x_hat[0, :n])
            us.append(out.u[0, :n])
        cells.append(env.core.cells[0].copy())
        probes.append(env.core.probe_cells[0].copy())
        rewards.append(np.array([rew.get(f"agent_{i}", 0.0) for i in range(A)]))
        nis.append(out.nis[0, :, OUT].copy())
        nll.append(out.nll[0, :, OUT].copy())
        nees.append(out.nees[0].copy())
    if hasattr(policy, "finish"):
        policy.finish(infos)  # the last period's infos arrive after the last act
    wall = time.perf_counter() - t0
    recs = (np.concatenate(xs), np.concatenate(xhs), np.concatenate(us)) if xs else None
    n_done = 0 if recs is None else recs[0].shape[0]
    return _result(
        cfg,
        type(policy).__name__,
        seed,
        env.core.state,
        getattr(policy, "tables", None),
        len(cells),
        n_done,
        np.array(cells),
        np.array(probes),
        np.array(rewards),
        np.array(nis),
        np.array(nll),
        np.array(nees),
        recs,
        wall,
    )
