"""Gymnasium centralised environment: one controller picks every agent's covariances at once.

Registered as ``"mas_rukf_env/CovarianceTuning-v0"`` (``gymnasium.make``; ``gymnasium.make_vec``
with ``vectorization_mode="vector_entry_point"`` gives :class:`CovarianceTuningVectorEnv`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .base import TuningCore, build_core, check_reset_options, check_seed
from .render import RENDER_MODES
from .single import SingleEnv, check_single
from .spec import CENTRAL_ACTION_MODES, TuningSpec

__all__ = ["CENTRAL_ACTION_MODES", "CovarianceTuningEnv", "central_spaces", "to_core_actions"]


def central_spaces(core: TuningCore, action_mode: str) -> tuple[spaces.Box, spaces.Space]:
    """Observation ``Box (A * k * 14,)`` (k = ``core.obs_history``) and action space of the
    centralised view of ``core``."""
    A = core.n_agents
    low, high = core.agent_observation_space.low, core.agent_observation_space.high
    obs = spaces.Box(np.tile(low, A), np.tile(high, A), dtype=np.float32)
    C, D = core.grid_shape
    act: spaces.Space
    if action_mode == "move":
        act = spaces.MultiDiscrete(np.full(A, 5, dtype=np.int64))
    elif action_mode == "cell":
        act = spaces.MultiDiscrete(np.full(A, C * D, dtype=np.int64))
    elif action_mode == "joint-cell":
        act = spaces.Discrete(C * D)
    else:
        act = spaces.Box(-1.0, 1.0, (A, 2), dtype=np.float32)
    return obs, act


def to_core_actions(core: TuningCore, action_mode: str, actions: Any, n: int) -> Any:
    """Centralised actions of ``n`` scenarios -> the core's per-agent layout.

    ``"joint-cell"``: one cell per scenario ``(n,)`` applied to every agent; otherwise unchanged
    (``(n, A)`` or ``(n, A, 2)``). Validation happens in :meth:`TuningCore.check_actions`.
    """
    if action_mode != "joint-cell":
        return actions
    arr = np.asarray(actions)
    if arr.shape != (n,):
        raise ValueError(f"actions: expected shape {(n,)} for action_mode='joint-cell', got {arr.shape}")
    return np.repeat(arr[:, None], core.n_agents, axis=1)


class CovarianceTuningEnv(SingleEnv, gym.Env):
    """## Description

    The centralised view of :class:`mas_rukf_env.envs.parallel.MasRukfParallelEnv`: one policy
    sets the output-filter covariances of all A agents of the consensus-tracking system every
    decision period (``cfg.tuning.period`` plant steps). The dynamics, the probe wiring
    (``cfg.tuning.mode``), rewards and episode ends are the parallel environment's; see its
    docstring for the details.

    ## Action Space

    * ``"move"``: ``MultiDiscrete([5] * A)``: each agent's move (up, down, left, right, stay)
      on the (Q, R) grid from its current cell.
    * ``"cell"``: ``MultiDiscrete([C * D] * A)``: each agent's absolute cell ``i * D + j``.
    * ``"joint-cell"``: ``Discrete(C * D)``: one cell for every agent.
    * ``"continuous"``: ``Box(-1, 1, (A, 2), float32)``: log10 scales of Q and R mapped linearly
      onto the grid's ranges.

    ## Observation Space

    ``Box((A * 14,), float32)``: the agents' 14-value observations concatenated, agent-major
    (per agent: output cell (2), probe cell (2), log10 innovation energies of the output, probe
    and nominal filters (3), mean NIS of output and probe (2), last `energy` reward (under every
    reward mode), time fraction, measurement fraction, log det S of output and probe; bounds in
    :data:`mas_rukf_env.envs.base.OBS_LOW`/``OBS_HIGH``). With ``obs_history=k``:
    ``Box((A * k * 14,), float32)``, agent-major, each agent's last k periods oldest first
    (repeated at reset; see :class:`MasRukfParallelEnv`).

    ## Rewards

    The mean over agents of the per-agent rewards of ``reward_mode`` (``"energy"``, the default,
    ``"nll"``, ``"innovation"``, ``"nis"``, ``"error"``: see :class:`MasRukfParallelEnv`), a Python float; per-agent rewards are in ``info["reward"]``.
    ``divergence_penalty`` (default -10) in the period the loop diverges.

    ## Starting State

    As the parallel environment: Table 2 initial states, sampled filter errors, every agent at
    ``cfg.grid.init_cell``, episode noise from domain randomisation if enabled.

    ## Episode End

    Termination: the loop diverged (``info["t_div"]``). Truncation: ``cfg.n_periods`` steps (or
    ``max_cycles``); the environment truncates itself (registered with
    ``max_episode_steps=None``). ``step`` after the end raises ``RuntimeError``.

    ## Infos

    Scalars per scenario: ``aem_est``, ``rem_est``, ``t_div`` (``inf`` while running),
    ``diverged``, ``time``, ``period``; arrays per agent ``(A, ...)``: ``rmse``,
    ``tracking_error``, ``nis``, ``reward``, ``probe_advantage``, ``cell``, ``prev_cell``,
    ``probe_cell``, ``probe_base``, ``probe_move``, ``log_scales``, ``probe_log_scales``.

    ## Arguments

    ```python
    gymnasium.make("mas_rukf_env/CovarianceTuning-v0", scenario="default/uncertain-dynamics",
                   action_mode="move", reward_mode="energy", render_mode=None,
                   randomize=None, split=None, divergence_penalty=-10.0, nis_target=2.0,
                   max_cycles=None, obs_history=1, max_memory_gb=None,
                   tuning_spec=None, **overrides)
    CovarianceTuningEnv.from_spec(spec, render_mode=None)
    ```

    Every argument but ``render_mode`` describes the env: they make one
    :class:`~mas_rukf_env.envs.spec.TuningSpec` (validated there, kept as ``tuning_spec``).
    ``tuning_spec=spec`` (or :meth:`from_spec`) passes a spec instead; the other arguments must
    then be left at their defaults. The same spec builds the parallel and the vector env.

    ``max_memory_gb`` caps the estimated memory (:func:`~mas_rukf_env.envs.vector.estimate_memory`;
    default ``$MAS_RUKF_MAX_ENV_MEMORY_GB``, else min(4 GiB, half the RAM)): a longer
    ``obs_history`` raises ``ValueError`` before anything is allocated.

    ``overrides`` are scenario overrides (``plant__horizon=5.0``); any other keyword raises
    :class:`~mas_rukf_env.errors.UnknownArgumentError`, a ``TypeError`` (as for an unexpected
    keyword argument; TorchRL's ``GymEnv`` then retries without its ``frameskip``) and a
    ``ValueError``. ``reset`` takes no options (an unknown key is an error).

    ## Version History

    * v0: initial release; ``obs_history`` added later (its default keeps the v0 observations).
    """

    metadata: dict[str, Any] = {"render_modes": list(RENDER_MODES), "render_fps": 10}  # noqa: RUF012
    action_mode: str
    n_agents: int

    if not TYPE_CHECKING:  # the page of this class shows its own constructor (pdoc); a type
        __init__ = SingleEnv.__init__  # checker reads the inherited one, the same function

    def _build(self, spec: TuningSpec) -> None:
        check_single(spec, "CovarianceTuningEnv")
        self.action_mode = spec.action_mode
        self.core = build_core(spec)
        self.cfg = self.core.cfg
        self.n_agents = self.cfg.n_agents
        self.observation_space, self.action_space = central_spaces(self.core, self.action_mode)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        check_seed(seed)  # before anything (gymnasium's own RNG included) changes
        check_reset_options(options)
        super().reset(seed=seed)
        obs, infos = self.core.reset(seeds=[seed])
        return obs[0].reshape(self.n_agents * self.core.obs_dim), TuningCore.scenario_info(infos, 0)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if not self.core.started or not self.core.ready[0]:
            raise RuntimeError("step() after the episode ended (or before reset()): call reset() first")
        try:
            arr = np.asarray(action)
        except (TypeError, ValueError) as e:
            raise ValueError(f"action={action!r}: cannot be read as an array ({e})") from None
        if self.action_mode == "joint-cell":
            if arr.shape != ():
                raise ValueError(
                    "action: expected a scalar cell index for action_mode='joint-cell', "
                    f"got shape {arr.shape}"
                )
            batch = to_core_actions(self.core, self.action_mode, arr.reshape(1), 1)
        else:
            want = self.action_space.shape
            if arr.shape != want:  # in the env's own shape, not the core's batch of one
                raise ValueError(
                    f"action: expected shape {want} for action_mode={self.action_mode!r}, got {arr.shape}"
                )
            batch = arr[None]
        obs, r, term, trunc, infos = self.core.step(batch)
        return (
            obs[0].reshape(self.n_agents * self.core.obs_dim),
            float(r[0].mean()),
            bool(term[0]),
            bool(trunc[0]),
            TuningCore.scenario_info(infos, 0),
        )

    def state(self) -> np.ndarray:
        """The current observation (a copy); the centralised env's state for a critic."""
        return self.core.obs[0].reshape(self.n_agents * self.core.obs_dim).copy()
