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
from .core.layout import OUT
from .envs.base import DEFAULT_REWARD_MODE
from .results import make_result

__all__ = ["run_policy"]


def run_policy(
    cfg: ScenarioConfig,
    policy: Any,
    seed: int = 0,
    action_mode: str | None = None,
    reward_mode: str = DEFAULT_REWARD_MODE,
    filter_records: bool = False,
    view: bool = False,
    obs_history: int | None = None,
) -> Any:
    """Run ``policy`` for one episode of ``cfg`` with ``seed``; returns a :class:`SimResult`.

    ``action_mode`` defaults to the policy's ``action_mode`` attribute, else ``"move"``.
    ``obs_history`` (periods per observation) defaults to the policy's ``obs_history``
    attribute, else 1; a trained run's comes from its ``config.json`` (``mas-rukf evaluate``
    passes it). The env's :class:`~mas_rukf_env.envs.spec.TuningSpec` validates it.
    ``filter_records`` also keeps, in the result's ``extra``, what the output filter saw and
    believed (N plant steps run, P periods, A agents): the measurements ``y`` ``(N, A, 2)`` and
    their mask ``y_mask`` ``(N, A)`` (False where one dropped out), its covariance at the end of
    each period ``P_hat`` ``(P, A, 4, 4)`` and its mean log det S per period ``logdet``
    ``(P, A)`` (the trajectory dataset's arrays, :mod:`mas_rukf_env.dataset`).
    ``view`` hands the policy only what a deployed tuner could know: a
    :class:`~mas_rukf_env.envs.view.TunerView` for ``reset`` and the infos less the true error
    (:mod:`mas_rukf_env.envs.view`; what ``mas-rukf benchmark`` runs).
    """
    from .envs.parallel import MasRukfParallelEnv

    if not (hasattr(policy, "act") and hasattr(policy, "reset")):
        raise ValueError(f"estimator={policy!r}: a policy needs reset(env) and act(observations, infos)")
    mode = str(action_mode or getattr(policy, "action_mode", "move"))
    env = MasRukfParallelEnv(
        scenario=cfg,
        action_mode=mode,
        reward_mode=reward_mode,
        obs_history=getattr(policy, "obs_history", 1) if obs_history is None else obs_history,
    )
    env.core.record = True
    from .envs.view import TunerView, deployable_infos

    def seen(i: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
        return deployable_infos(i) if view else i

    obs, infos = env.reset(seed=seed)
    policy.reset(TunerView(env) if view else env)
    A = cfg.n_agents
    xs, xhs, us = [], [], []
    cells, probes, rewards, nis, nll, nees = [], [], [], [], [], []
    ys, y_masks, P_hat, logdet = [], [], [], []
    t0 = time.perf_counter()
    while env.agents:
        actions = policy.act(obs, seen(infos))
        obs, rew, _, _, infos = env.step(actions)
        out = env.core.last_output
        n = int(out.steps[0])
        if n > 0:
            assert out.x is not None and out.x_hat is not None and out.u is not None
            xs.append(out.x[0, :n])
            xhs.append(out.x_hat[0, :n])
            us.append(out.u[0, :n])
            if filter_records:
                assert out.y is not None and out.y_mask is not None
                ys.append(out.y[0, :n])
                y_masks.append(out.y_mask[0, :n])
        cells.append(env.core.cells[0].copy())
        probes.append(env.core.probe_cells[0].copy())
        rewards.append(np.array([rew.get(f"agent_{i}", 0.0) for i in range(A)]))
        nis.append(out.nis[0, :, OUT].copy())
        nll.append(out.nll[0, :, OUT].copy())
        nees.append(out.nees[0].copy())
        if filter_records:
            P_hat.append(env.core.state.Pf[0, :, OUT].copy())
            logdet.append(out.logdet[0, :, OUT].copy())
    if hasattr(policy, "finish"):
        policy.finish(seen(infos))  # the last period's infos arrive after the last act
    wall = time.perf_counter() - t0
    recs = (np.concatenate(xs), np.concatenate(xhs), np.concatenate(us)) if xs else None
    n_done = 0 if recs is None else recs[0].shape[0]
    res = make_result(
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
    if filter_records:
        res.extra["y"] = np.concatenate(ys) if ys else np.zeros((0, A, 2))
        res.extra["y_mask"] = np.concatenate(y_masks) if y_masks else np.zeros((0, A), dtype=bool)
        res.extra["P_hat"] = np.array(P_hat)
        res.extra["logdet"] = np.array(logdet)
    return res
