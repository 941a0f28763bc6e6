"""A trained Stable-Baselines3 model as a tuner: ``simulate(cfg, estimator=SB3PolicyTuner(model))``.

The model may have been trained with parameter sharing (``sharing="shared"``: one policy over
every (scenario, agent) pair of :class:`mas_rukf_env.envs.sb3.SB3ParameterSharingVecEnv`, the
per-agent 14-value observation, or the last k periods' with ``obs_history=k``) or on the
centralised Gymnasium view (``sharing="centralised"``:
:class:`mas_rukf_env.envs.gym_env.CovarianceTuningEnv`, all agents' observations concatenated).
Either way the tuner drives the PettingZoo ``ParallelEnv`` that :func:`mas_rukf_env.simulate`
runs (with the tuner's ``obs_history``), so a trained model is evaluated exactly like every other
tuner. A recurrent model (sb3-contrib's ``RecurrentPPO``) keeps its LSTM state from one decision
period to the next within an episode; ``reset`` starts it afresh.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from .base import core_of

__all__ = ["SB3PolicyTuner"]

SHARINGS = ("shared", "centralised")


class SB3PolicyTuner:
    """Run an SB3 model (PPO, A2C, DQN, SAC, RecurrentPPO, ...) as a covariance tuner.

    Args:
        model: anything with SB3's ``predict(obs, state, episode_start, deterministic) ->
            (actions, state)`` and an ``action_space`` (a loaded ``BaseAlgorithm`` or its policy).
            A recurrent model returns its next LSTM state, which the tuner passes back at the
            next period of the episode (``episode_start`` is True at the first period only);
            for any other model the state stays ``None``.
        deterministic: greedy actions (the mode of the policy) instead of samples.
        sharing: ``"shared"`` (per-agent observations ``(A, k * 14)`` in, one action per agent
            out) or ``"centralised"`` (observation ``(A * k * 14,)`` in, all agents' actions out).
        action_mode: the training env's action mode: ``"move"``, ``"cell"``, ``"continuous"`` or,
            centralised only, ``"joint-cell"``; ``None`` infers it from the model's action space.
        obs_normalizer: the training run's ``VecNormalize`` (its ``normalize_obs`` is applied to
            every observation; statistics are not updated) or ``None``.
        obs_history: the ``obs_history`` of the training env (periods per observation, from the
            run's ``config.json``); the env the tuner runs must have the same (``run_policy``
            builds it so, and its :class:`~mas_rukf_env.envs.spec.TuningSpec` validates it).

    ``action_mode`` (read by :func:`mas_rukf_env.simulate`) is the mode of the ParallelEnv to
    run: ``"joint-cell"`` becomes ``"cell"`` with the same cell for every agent.
    ``last_actions`` holds the latest actions, ``(A,)`` or ``(A, 2)``.
    """

    def __init__(
        self,
        model: Any,
        deterministic: bool = True,
        sharing: str = "shared",
        action_mode: str | None = None,
        obs_normalizer: Any = None,
        obs_history: int = 1,
    ) -> None:
        if sharing not in SHARINGS:
            raise ValueError(f"sharing={sharing!r}: must be one of {list(SHARINGS)}")
        self.model = model
        self.deterministic = bool(deterministic)
        self.sharing = sharing
        self.obs_normalizer = obs_normalizer
        # checked where it is used: the env run_policy builds for it validates it (its TuningSpec)
        self.obs_history = obs_history
        self.train_mode = action_mode or self._infer_mode(model.action_space, sharing)
        allowed = ("move", "cell", "continuous") + (("joint-cell",) if sharing == "centralised" else ())
        if self.train_mode not in allowed:
            raise ValueError(f"action_mode={self.train_mode!r}: must be one of {list(allowed)} for {sharing}")
        self.action_mode = "cell" if self.train_mode == "joint-cell" else self.train_mode
        self.last_actions: np.ndarray | None = None
        self.state: Any = None  # the recurrent model's LSTM state within the episode
        self._episode_start = True

    @staticmethod
    def _infer_mode(space: spaces.Space, sharing: str) -> str:
        if isinstance(space, spaces.Box):
            return "continuous"
        if sharing == "shared" and isinstance(space, spaces.Discrete):
            return "move" if int(space.n) == 5 else "cell"
        if sharing == "centralised" and isinstance(space, spaces.MultiDiscrete):
            return "move" if int(space.nvec[0]) == 5 else "cell"
        if sharing == "centralised" and isinstance(space, spaces.Discrete):
            return "joint-cell"
        raise ValueError(f"cannot infer the action mode of a {sharing} model with action space {space}")

    def reset(self, env: Any) -> None:
        core = core_of(env)
        if core.action_mode != self.action_mode:
            raise ValueError(
                f"SB3PolicyTuner needs action_mode={self.action_mode!r}, the env has {core.action_mode!r}"
            )
        if core.obs_history != self.obs_history:
            raise ValueError(
                f"SB3PolicyTuner needs obs_history={self.obs_history} (the training env's), the env has "
                f"{core.obs_history}"
            )
        self.agents = list(env.possible_agents)
        self.n_agents = len(self.agents)
        C, D = core.grid_shape
        want = {"move": 5, "cell": C * D, "joint-cell": C * D, "continuous": 2}[self.train_mode]
        space = self.model.action_space
        have = (
            int(space.n)
            if isinstance(space, spaces.Discrete)
            else int(space.nvec[0])
            if isinstance(space, spaces.MultiDiscrete)
            else int(space.shape[-1])
        )
        if have != want:
            raise ValueError(f"the model's action space {space} does not fit this env ({self.train_mode})")
        self.last_actions = None
        self.state = None
        self._episode_start = True

    def _normalise(self, obs: np.ndarray) -> np.ndarray:
        if self.obs_normalizer is None:
            return obs
        return np.asarray(self.obs_normalizer.normalize_obs(obs), dtype=np.float32)

    def _predict(self, X: np.ndarray) -> np.ndarray:
        """The model's actions for the batch ``X (n, obs)`` (n = A shared, 1 centralised); a
        recurrent model's state is carried to the next call of the episode."""
        n = X.shape[0]
        acts, self.state = self.model.predict(
            self._normalise(X),
            state=self.state,
            episode_start=np.full(n, self._episode_start),
            deterministic=self.deterministic,
        )
        self._episode_start = False
        return np.asarray(acts)

    def act(self, observations: dict[str, Any], infos: dict[str, dict[str, Any]]) -> dict[str, Any]:
        A = self.n_agents
        X = np.stack([np.asarray(observations[a], dtype=np.float32) for a in self.agents])  # (A, k * 14)
        if self.sharing == "shared":
            acts = self._predict(X)
        else:
            a1 = self._predict(X.reshape(1, -1))[0]
            acts = np.full(A, int(a1)) if self.train_mode == "joint-cell" else a1
        if self.action_mode == "continuous":
            acts = np.clip(np.asarray(acts, dtype=np.float32).reshape(A, 2), -1.0, 1.0)
            self.last_actions = acts
            return {a: acts[i].copy() for i, a in enumerate(self.agents) if a in observations}
        acts = np.asarray(acts, dtype=np.int64).reshape(A)
        self.last_actions = acts
        return {a: int(acts[i]) for i, a in enumerate(self.agents) if a in observations}
