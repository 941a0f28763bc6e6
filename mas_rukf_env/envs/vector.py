"""Native batched Gymnasium ``VectorEnv``: N scenarios advanced by one core call per step.

``gymnasium.make_vec("mas_rukf_env/CovarianceTuning-v0", num_envs=64,
vectorization_mode="vector_entry_point")`` creates it. Sub-environment b equals a
:class:`~mas_rukf_env.envs.gym_env.CovarianceTuningEnv` reset with the same seed, bit for bit.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ..config import ScenarioConfig
from .base import (
    DEFAULT_REWARD_MODE,
    DEFAULT_SCENARIO,
    build_core,
    check_reset_options,
    check_seed,
)
from .gym_env import central_spaces, to_core_actions
from .memory import (  # noqa: F401  (re-exported: their home before envs/memory.py)
    MEMORY_LIMIT_ENV,
    OBS_COPIES,
    check_env_memory,
    check_memory,
    default_memory_limit,
    estimate_memory,
)
from .render import RENDER_MODES, Renderer, check_render_mode
from .single import SpecBuilt
from .spec import TuningSpec, spec_of

__all__ = [
    "OBS_COPIES",
    "CovarianceTuningVectorEnv",
    "check_env_memory",
    "check_memory",
    "default_memory_limit",
    "estimate_memory",
]


class CovarianceTuningVectorEnv(SpecBuilt, VectorEnv):
    """## Description

    ``num_envs`` independent copies of :class:`~mas_rukf_env.envs.gym_env.CovarianceTuningEnv`
    (same scenario, each with its own noise streams) stepped by a single call of the batched
    closed-loop core. Spaces, rewards, episode ends and infos are the single environment's with a
    leading batch axis.

    ## Action Space

    ``batch_space(single_action_space, num_envs)``: an integer ``Box`` ``(N, A)`` for ``"move"``
    and ``"cell"`` (Gymnasium batches ``MultiDiscrete`` so), ``MultiDiscrete`` ``(N,)`` for
    ``"joint-cell"``, ``Box(-1, 1, (N, A, 2))`` for ``"continuous"``.

    ## Observation Space

    ``Box((N, A * k * 14), float32)`` with k = ``obs_history`` (see the single environment).

    ## Rewards

    ``(N,)`` float64: each scenario's mean over agents (per-agent rewards in ``infos["reward"]``,
    ``(N, A)``; :meth:`step_agents` returns them directly).

    ## Starting State

    As the single environment. ``reset(seed=int)`` seeds sub-environment b with ``seed + b``;
    ``reset(seed=[...])`` seeds each; ``None`` continues each sub-environment's seed sequence.
    ``options={"reset_mask": mask}`` resets only the masked sub-environments.

    ## Episode End

    Per sub-environment as the single environment, with Gymnasium 1.x autoreset
    (``metadata["autoreset_mode"]``): ``NEXT_STEP`` (default): the step after a termination or
    truncation resets that sub-environment and returns its reset observation with reward 0 and
    both flags False; ``SAME_STEP``: it is reset in the same step, ``infos["final_obs"]`` and
    ``infos["final_info"]`` hold the last observation and infos (masks ``"_final_obs"``,
    ``"_final_info"``); ``DISABLED``: the user resets with ``reset_mask``.

    ## Infos

    The single environment's keys, each an array with a leading ``(N,)`` axis, plus Gymnasium's
    ``"_key"`` masks (True for every sub-environment).

    ## Arguments

    ```python
    CovarianceTuningVectorEnv(num_envs=1, scenario="default/uncertain-dynamics",
                              action_mode="move", reward_mode="energy", render_mode=None,
                              autoreset_mode=AutoresetMode.NEXT_STEP, randomize=None, split=None,
                              divergence_penalty=-10.0, nis_target=2.0, max_cycles=None,
                              max_memory_gb=None, obs_history=1, tuning_spec=None, **overrides)
    CovarianceTuningVectorEnv.from_spec(spec, render_mode=None, autoreset_mode=AutoresetMode.NEXT_STEP)
    ```

    Every argument but ``render_mode`` and ``autoreset_mode`` describes the env: they make one
    :class:`~mas_rukf_env.envs.spec.TuningSpec` (``num_envs`` is its batch size; validated
    there, kept as ``tuning_spec``). ``tuning_spec=spec`` (or :meth:`from_spec`) passes a spec
    instead, with the other arguments left at their defaults; ``gymnasium.make_vec(...,
    num_envs=N, tuning_spec=spec)`` takes N when the spec's ``num_envs`` is 1 or N.

    ``max_memory_gb`` caps the estimated memory of the batch (:func:`estimate_memory`; default
    ``$MAS_RUKF_MAX_ENV_MEMORY_GB``, else min(4 GiB, half the RAM)): a larger ``num_envs`` or
    ``obs_history`` raises ``ValueError`` before anything is allocated.

    ## Version History

    * v0: initial release.
    """

    metadata: dict[str, Any] = {  # noqa: RUF012  (gymnasium declares it an instance attribute)
        "render_modes": list(RENDER_MODES),
        "render_fps": 10,
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(
        self,
        num_envs: int = 1,
        scenario: str | ScenarioConfig = DEFAULT_SCENARIO,
        action_mode: str = "move",
        reward_mode: str = DEFAULT_REWARD_MODE,
        render_mode: str | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        randomize: bool | None = None,
        split: str | None = None,
        divergence_penalty: float = -10.0,
        nis_target: float = 2.0,
        max_cycles: int | None = None,
        max_memory_gb: float | None = None,
        obs_history: int = 1,
        tuning_spec: TuningSpec | None = None,
        **overrides: Any,
    ) -> None:
        self.render_mode = check_render_mode(render_mode)
        batch = {} if tuning_spec is not None else {"num_envs": num_envs}
        spec = spec_of(
            tuning_spec, overrides, scenario=scenario, action_mode=action_mode, reward_mode=reward_mode,
            randomize=randomize, split=split, divergence_penalty=divergence_penalty, nis_target=nis_target,
            max_cycles=max_cycles, obs_history=obs_history, max_memory_gb=max_memory_gb, **batch,
        )  # fmt: skip
        if tuning_spec is not None and num_envs != spec.num_envs:
            # gymnasium.make_vec passes num_envs: it sizes a spec of one
            if spec.num_envs != 1 and num_envs != 1:
                raise ValueError(f"num_envs={num_envs!r}: the tuning_spec has num_envs={spec.num_envs}")
            if num_envs != 1:
                spec = dataclasses.replace(spec, num_envs=num_envs)
        try:
            mode = (
                autoreset_mode if isinstance(autoreset_mode, AutoresetMode) else AutoresetMode(autoreset_mode)
            )
        except ValueError:
            raise ValueError(
                f"autoreset_mode={autoreset_mode!r}: must be one of {[m.value for m in AutoresetMode]}"
            ) from None
        self.num_envs = spec.num_envs
        self.action_mode = spec.action_mode
        self.core = build_core(spec)
        self.cfg = self.core.cfg
        self.n_agents = self.cfg.n_agents
        self.autoreset_mode = mode
        self.metadata = {**type(self).metadata, "autoreset_mode": mode}
        self.single_observation_space, self.single_action_space = central_spaces(self.core, self.action_mode)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._autoreset = np.zeros(self.num_envs, dtype=bool)
        self._renderers = [Renderer(self.render_mode) for _ in range(self.num_envs)]

    @classmethod
    def from_spec(
        cls,
        spec: TuningSpec,
        render_mode: str | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
    ) -> CovarianceTuningVectorEnv:
        """The vector env of ``spec``: a batch of ``spec.num_envs``."""
        return cls(render_mode=render_mode, autoreset_mode=autoreset_mode, tuning_spec=spec)

    # ------------------------------------------------------------------ reset
    def _seeds(self, seed: int | Sequence[int | None] | None) -> list[int | None]:
        N = self.num_envs
        if seed is None:
            return [None] * N
        if isinstance(seed, int | np.integer) and not isinstance(seed, bool | np.bool_):
            return [check_seed(int(seed) + b) for b in range(N)]
        if isinstance(seed, str | bytes) or not isinstance(seed, Sequence | np.ndarray):
            raise ValueError(f"seed={seed!r}: must be None, an integer or a sequence of num_envs={N} seeds")
        seeds = list(seed)
        if len(seeds) != N:
            raise ValueError(f"seed: a list of seeds must have length num_envs={N}, got {len(seeds)}")
        return [check_seed(s) for s in seeds]

    def reset(
        self, *, seed: int | Sequence[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        seeds = self._seeds(seed)
        mask = check_reset_options(options, ("reset_mask",)).get("reset_mask")
        if mask is not None:
            mask = np.asarray(mask)
            if mask.shape != (self.num_envs,) or mask.dtype != np.bool_ or not mask.any():
                raise ValueError(
                    f"options['reset_mask']: expected a bool array of shape ({self.num_envs},) with "
                    f"at least one True, got {mask!r}"
                )
            if not self.core.started and not mask.all():
                raise RuntimeError("the first reset must reset every sub-environment")
            idx = np.flatnonzero(mask)
        else:
            idx = np.arange(self.num_envs)
        # everything is validated: only now change gymnasium's RNG and the core
        super().reset(seed=seed if isinstance(seed, int | np.integer) else None)
        _, infos = self.core.reset(idx, [seeds[b] for b in idx])
        self._autoreset[idx] = False
        return self._obs(), self._vector_infos(infos, idx)

    # ------------------------------------------------------------------ step
    def step_agents(
        self, actions: Any, with_infos: bool = True
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """:meth:`step` with per-agent results: ``obs (N, A, k * 14)``, ``rewards (N, A)``, flags ``(N,)``.

        With ``SAME_STEP`` autoreset, ``infos["final_obs"]`` is ``(N, A, k * 14)`` (zeros where not final).
        ``with_infos=False`` (the SB3 adapter, which passes on only the final observations):
        ``infos`` holds ``final_obs`` (and its mask) alone, and the per-period infos are not built.
        """
        core = self.core
        N, A = self.num_envs, self.n_agents
        if not core.started:
            raise RuntimeError("step() before reset()")
        acts = to_core_actions(core, self.action_mode, actions, N)
        full = core.check_actions(acts, N)  # validate everything before anything changes
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            reset_idx = np.flatnonzero(self._autoreset)
        else:
            reset_idx = np.zeros(0, dtype=np.int64)
            if self.autoreset_mode == AutoresetMode.DISABLED and not core.ready.all():
                bad = np.flatnonzero(~core.ready).tolist()
                raise RuntimeError(
                    f"step() on sub-environments {bad} whose episode ended: reset them with "
                    "options={'reset_mask': mask} (autoreset_mode=DISABLED)"
                )
        parts: list[tuple[np.ndarray, dict[str, np.ndarray]]] = []
        if not reset_idx.size:  # every scenario steps: the core's arrays are the batch's
            _, rewards, term, trunc, sinfo = core.step(full, None, with_infos, checked=True)
            parts.append((np.arange(N), sinfo))
        else:
            stepping = np.ones(N, dtype=bool)
            stepping[reset_idx] = False
            step_idx = np.flatnonzero(stepping)
            rewards = np.zeros((N, A))
            term = np.zeros(N, dtype=bool)
            trunc = np.zeros(N, dtype=bool)
            _, rinfo = core.reset(reset_idx)
            parts.append((reset_idx, rinfo))
            if step_idx.size:
                _, r, te, tr, sinfo = core.step(full[step_idx], step_idx, with_infos, checked=True)
                rewards[step_idx] = r
                term[step_idx] = te
                trunc[step_idx] = tr
                parts.append((step_idx, sinfo))
        infos: dict[str, Any] = self._merge(parts) if with_infos else {}
        done = term | trunc
        if self.autoreset_mode == AutoresetMode.SAME_STEP and done.any():
            didx = np.flatnonzero(done)
            final_obs = np.zeros((N, A, core.obs_dim), dtype=np.float32)
            final_obs[didx] = core.obs[didx]
            final_info = {k: v.copy() for k, v in infos.items()}
            _, rinfo = core.reset(didx)
            if with_infos:
                for k, v in rinfo.items():
                    infos[k][didx] = v
                infos["final_info"] = self._with_masks(final_info, done)
                infos["_final_info"] = done.copy()
            infos["final_obs"] = final_obs
            infos["_final_obs"] = done.copy()
        self._autoreset = done if self.autoreset_mode == AutoresetMode.NEXT_STEP else np.zeros(N, dtype=bool)
        if with_infos:
            infos = self._with_masks(infos, np.ones(N, dtype=bool))
        return core.obs.copy(), rewards, term, trunc, infos

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        obs, rewards, term, trunc, infos = self.step_agents(actions)
        if "final_obs" in infos:
            infos["final_obs"] = infos["final_obs"].reshape(self.num_envs, self.n_agents * self.core.obs_dim)
        return (
            obs.reshape(self.num_envs, self.n_agents * self.core.obs_dim),
            np.add.reduce(rewards, axis=1) / self.n_agents,  # rewards.mean(axis=1), without its checks
            term,
            trunc,
            infos,
        )

    # ------------------------------------------------------------------ helpers
    def _obs(self) -> np.ndarray:
        return self.core.obs.reshape(self.num_envs, self.n_agents * self.core.obs_dim).copy()

    def _merge(self, parts: list[tuple[np.ndarray, dict[str, np.ndarray]]]) -> dict[str, np.ndarray]:
        if len(parts) == 1 and parts[0][0].size == self.num_envs:
            return parts[0][1]
        out: dict[str, np.ndarray] = {}
        for idx, info in parts:
            for k, v in info.items():
                if k not in out:
                    out[k] = np.zeros((self.num_envs, *v.shape[1:]), dtype=v.dtype)
                out[k][idx] = v
        return out

    @staticmethod
    def _with_masks(infos: dict[str, Any], mask: np.ndarray) -> dict[str, Any]:
        keys = [k for k in infos if not k.startswith("_") and f"_{k}" not in infos]
        # one array, a row per key: every mask is its own memory, made in one call
        rows = np.broadcast_to(mask, (len(keys), mask.size)).copy()
        for k, row in zip(keys, rows):
            infos[f"_{k}"] = row
        return infos

    def _vector_infos(self, infos: dict[str, np.ndarray], idx: np.ndarray) -> dict[str, Any]:
        full = self._merge([(idx, infos)])
        mask = np.zeros(self.num_envs, dtype=bool)
        mask[idx] = True
        return self._with_masks(full, mask)

    def state(self) -> np.ndarray:
        """Each sub-environment's current observation, ``(N, A * k * 14)`` float32 (a centralised state)."""
        return self._obs()

    def render(self) -> tuple[Any, ...] | None:
        """One frame (or text) per sub-environment; ``"human"`` shows sub-environment 0."""
        if not self.core.started:
            raise RuntimeError("render() before reset()")
        if self.render_mode is None:
            return None
        if self.render_mode == "human":
            self._renderers[0].render(self.core, 0)
            return None
        return tuple(self._renderers[b].render(self.core, b) for b in range(self.num_envs))

    def close_extras(self, **kwargs: Any) -> None:
        for r in self._renderers:
            r.close()
