"""Stable-Baselines3 ``VecEnv`` with parameter sharing: every (scenario, agent) pair is one sub-env.

One shared policy acts for all agents: the adapter wraps a
:class:`~mas_rukf_env.envs.vector.CovarianceTuningVectorEnv` of N scenarios (``SAME_STEP``
autoreset) and exposes ``num_envs = N * A`` sub-environments with the per-agent observation
``Box((k * 14,), float32)`` (k = ``obs_history``, default 1) and action space. Sub-environment ``n * A + a`` is agent a of scenario n.

Unlike SuperSuit's conversion (``pettingzoo_env_to_vec_env_v1`` + ``concat_vec_envs_v1``) it
seeds each scenario differently (``seed(seed)``, so ``PPO(..., seed=0)`` works and copies do not
share a generator) and passes time-limit truncation to SB3 (``infos[i]["TimeLimit.truncated"]``
with ``"terminal_observation"``), so PPO bootstraps at the horizon.

:func:`make_sb3_env` wraps the adapter in SB3's ``VecMonitor`` (episode returns and lengths, so
SB3 logs ``rollout/ep_rew_mean``). Counting: ``num_envs`` scenario copies of A agents are
``num_envs * A`` SB3 sub-envs (``make_sb3_env(num_envs=8)`` on a 6-agent preset: 48), one
``venv.step`` is that many timesteps, and SB3 callbacks that count calls, such as
``EvalCallback(eval_freq=...)`` and ``CheckpointCallback(save_freq=...)``, count vector steps:
pass ``eval_freq=max(1, every_timesteps // venv.num_envs)``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode

from ..config import ScenarioConfig
from .base import DEFAULT_REWARD_MODE, DEFAULT_SCENARIO, check_reset_options, check_seed
from .vector import CovarianceTuningVectorEnv

try:
    from stable_baselines3.common.vec_env import VecEnv, VecMonitor
    from stable_baselines3.common.vec_env.base_vec_env import (
        VecEnvIndices,
        VecEnvObs,
        VecEnvStepReturn,
        tile_images,
    )
except ImportError:  # pragma: no cover  (the [rl] extra is not installed)
    from .._extras import require

    require("mas_rukf_env.envs.sb3 (the Stable-Baselines3 adapter)", ["rl"], ["stable_baselines3", "torch"])
    raise

__all__ = ["SB3ParameterSharingVecEnv", "make_sb3_env"]


class SB3ParameterSharingVecEnv(VecEnv):
    """SB3 view of N scenarios x A agents (see the module docstring).

    Args:
        scenario, action_mode (``"move"``, ``"cell"``, ``"continuous"``), reward_mode,
        render_mode, **env_kwargs: as :class:`~mas_rukf_env.envs.parallel.MasRukfParallelEnv`.
        num_scenarios: N, scenario copies stepped in one core call (its memory is checked by
            :func:`~mas_rukf_env.envs.vector.estimate_memory`; ``max_memory_gb=...`` raises the cap).

    Observations ``(N * A, k * 14)`` float32 (``obs_history=k`` in ``env_kwargs``), rewards ``(N * A,)`` float32 (each agent's own),
    dones ``(N * A,)``: all agents of a scenario end together and are reset in the same step;
    the done step's infos carry ``terminal_observation`` and ``TimeLimit.truncated``.
    ``get_attr``/``set_attr``/``env_method`` act on the one wrapped vector env (``get_attr``
    returns its value once per sub-env).
    """

    def __init__(
        self,
        scenario: str | ScenarioConfig = DEFAULT_SCENARIO,
        num_scenarios: int = 1,
        action_mode: str = "move",
        reward_mode: str = DEFAULT_REWARD_MODE,
        render_mode: str | None = None,
        **env_kwargs: Any,
    ) -> None:
        if not isinstance(action_mode, str) or action_mode not in ("move", "cell", "continuous"):
            raise ValueError(
                f"action_mode={action_mode!r}: must be 'move', 'cell' or 'continuous' (one action per agent)"
            )
        self.venv = CovarianceTuningVectorEnv(
            num_envs=num_scenarios,
            scenario=scenario,
            action_mode=action_mode,
            reward_mode=reward_mode,
            render_mode=render_mode,
            autoreset_mode=AutoresetMode.SAME_STEP,
            **env_kwargs,
        )
        self.num_scenarios = self.venv.num_envs
        self.n_agents = self.venv.n_agents
        core = self.venv.core
        super().__init__(
            self.num_scenarios * self.n_agents, core.agent_observation_space, core.agent_action_space
        )
        self._actions: np.ndarray | None = None
        self._continuous = action_mode == "continuous"

    @property
    def cfg(self) -> ScenarioConfig:
        """The scenario every copy runs."""
        return self.venv.cfg

    # ------------------------------------------------------------------ seeding / reset
    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Scenario n gets ``seed + n`` at the next reset (its agents share it); returns the
        seed of every sub-env."""
        seed = check_seed(seed)
        if seed is None:
            seed = int(np.random.SeedSequence().generate_state(1)[0])  # fresh entropy
        self._seeds = [int(seed) + n for n in range(self.num_scenarios) for _ in range(self.n_agents)]
        return self._seeds

    def reset(self) -> VecEnvObs:
        seeds = [self._seeds[n * self.n_agents] for n in range(self.num_scenarios)]
        for opts in self._options:  # set_options(): this env takes none
            check_reset_options(opts or None)
        obs, _ = self.venv.reset(seed=seeds)
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return obs.reshape(self.num_envs, self.venv.core.obs_dim)

    # ------------------------------------------------------------------ stepping
    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("step_wait() without step_async()")
        acts, self._actions = self._actions, None
        N, A = self.num_scenarios, self.n_agents
        ok = ((N * A, 2),) if self._continuous else ((N * A,), (N * A, 1))
        if acts.shape not in ok:
            raise ValueError(f"actions: expected shape {ok[0]}, got {acts.shape}")
        acts = acts.reshape(N, A, 2) if self._continuous else acts.reshape(N, A)
        # only the final observations are passed on: the per-period infos are not built
        obs, rewards, term, trunc, infos = self.venv.step_agents(acts, with_infos=False)
        done = np.repeat(term | trunc, A)
        out_infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if done.any():
            final = infos["final_obs"]
            for n in np.flatnonzero(term | trunc):
                for a in range(A):
                    out_infos[n * A + a] = {
                        "terminal_observation": final[n, a].copy(),
                        "TimeLimit.truncated": bool(trunc[n] and not term[n]),
                    }
        return (
            obs.reshape(self.num_envs, self.venv.core.obs_dim),
            rewards.reshape(-1).astype(np.float32),
            done,
            out_infos,
        )

    # ------------------------------------------------------------------ VecEnv plumbing
    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        value = getattr(self.venv, attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        setattr(self.venv, attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any
    ) -> list[Any]:
        result = getattr(self.venv, method_name)(*method_args, **method_kwargs)
        return [result for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        frames = self.venv.render() if self.venv.render_mode == "rgb_array" else None
        if frames is None:
            return [None] * self.num_envs
        return [frames[n] for n in range(self.num_scenarios) for _ in range(self.n_agents)]

    def render(self, mode: str | None = None) -> np.ndarray | None:
        """``"rgb_array"``: the scenarios' frames tiled (one per scenario, not per agent)."""
        mode = mode or self.render_mode
        if mode is None:
            return None
        if mode != self.render_mode:
            raise ValueError(
                f"render(mode={mode!r}): the env was created with render_mode={self.render_mode!r}"
            )
        frames = self.venv.render()
        if mode == "rgb_array" and frames is not None:
            return tile_images(list(frames))
        return None


def make_sb3_env(
    scenario: str | ScenarioConfig = DEFAULT_SCENARIO,
    num_envs: int = 1,
    action_mode: str = "move",
    reward_mode: str = DEFAULT_REWARD_MODE,
    seed: int | None = None,
    monitor: bool = True,
    **env_kwargs: Any,
) -> VecEnv:
    """An SB3 parameter-sharing VecEnv of ``num_envs`` scenario copies, seeded with ``seed``
    (scenario n gets ``seed + n``) at its first reset.

    ``num_envs`` counts scenario copies; the result has ``num_envs * A`` sub-envs (one per
    (copy, agent) pair: ``venv.num_envs``), and each of its steps is that many SB3 timesteps.
    ``monitor``: wrap it in ``VecMonitor`` (default), so that SB3 logs ``rollout/ep_rew_mean``
    and ``ep_len_mean``; the adapter itself is ``venv.venv`` then (or ``venv.unwrapped``).
    """
    venv = SB3ParameterSharingVecEnv(scenario, num_envs, action_mode, reward_mode, **env_kwargs)
    if seed is not None:
        venv.seed(seed)
    return VecMonitor(venv) if monitor else venv
