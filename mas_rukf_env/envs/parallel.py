"""PettingZoo ``ParallelEnv``: one covariance tuner per agent of the consensus-tracking MAS.

Module functions follow the PettingZoo convention: :func:`parallel_env` (this class),
:func:`raw_env` (its AEC conversion) and :func:`env` (the AEC conversion with
``OrderEnforcingWrapper``).
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any

import numpy as np
from gymnasium import spaces
from pettingzoo import AECEnv, ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec_wrapper
from pettingzoo.utils.wrappers import OrderEnforcingWrapper

from .base import TuningCore, build_core, check_reset_options
from .render import RENDER_MODES
from .single import SingleEnv, check_single
from .spec import ACTION_MODES, TuningSpec

__all__ = ["MasRukfParallelEnv", "env", "parallel_env", "raw_env"]


class MasRukfParallelEnv(SingleEnv, ParallelEnv):
    """## Description

    Each of the A agents of the leader-following consensus-tracking system (a CNN + terminal
    sliding mode controller fed by an unscented Kalman filter, Section IV of the RUKF paper) owns a
    tuner that picks the noise covariances Q and R of its *output filter* (the UKF whose
    estimate feeds the controller) once per decision period (``cfg.tuning.period`` plant steps
    of 0.01 s). Each agent also runs a nominal UKF and a grid (probe) UKF, wired as
    ``cfg.tuning.mode`` says:

    * ``"literal"`` (Algorithm 1 as written): the probe uses the same cell as the output filter
      and is reset to the nominal UKF after every period.
    * ``"safe"``: the probe uses the output cell moved by a uniform random move (from the
      scenario's own ``probe`` noise stream; ``cfg.tuning.probe == "same"``: no move) and is
      reset to the output filter at the start of every period. In continuous mode the probe is
      the output point moved one grid step in log space (clipped to the range).

    The infos carry the probe move and cell, so a tabular learner can update
    ``Q(probe_base, probe_move)`` with ``probe_advantage`` (``s' = probe_cell``).

    ## Action Space

    Per agent, by ``action_mode``:

    * ``"move"``: ``Discrete(5)``: up, down, left, right, stay
      (:data:`mas_rukf_env.core.grid.MOVES`; up/down change the Q index, left/right the R index;
      a move off the grid stays) from the agent's current output cell.
    * ``"cell"``: ``Discrete(C * D)``: the absolute cell ``i * D + j``.
    * ``"continuous"``: ``Box(-1, 1, (2,), float32)`` mapped linearly onto the grid's log10
      ranges of the Q and R scales (:func:`mas_rukf_env.core.grid.log_range`).

    ## Observation Space

    Per agent ``Box(low, high, (14,), float32)``; values are clipped into the bounds and never
    contain the true state:

    | index | observation | bounds |
    |---|---|---|
    | 0-1 | output cell (i, j) normalised to [-1, 1] (continuous: normalised log10 q, log10 r) | [-1, 1] |
    | 2-3 | probe cell, normalised the same way | [-1, 1] |
    | 4-6 | log10 mean innovation energy nu'nu per measurement: output, probe, nominal UKF | [-10, 10] |
    | 7-8 | mean NIS of the output filter and of the probe over the period | [0, 100] |
    | 9 | this agent's last `energy` reward (under every reward mode: no observation depends on the reward mode) | [-100, 100] |
    | 10 | fraction of the episode elapsed | [0, 1] |
    | 11 | fraction of the period's steps with a measurement | [0, 1] |
    | 12-13 | mean log det S of the output filter and of the probe (NIS + log det S = the NLL) | [-50, 50] |

    At reset the innovation, NIS, log det S and reward features are 0 and the measurement
    fraction is 1.

    With ``obs_history=k`` (default 1: the table above) each observation holds the last k
    periods: ``Box((k * 14,), float32)``, the 14 features of period t-k+1 first and of period t
    last (the bounds tiled k times). At reset the reset features fill all k slots (repeated,
    not zero-padded: Gymnasium's ``FrameStackObservation(padding_type="reset")`` convention), so
    the first observations look like k periods at the initial cell.

    ``state()`` (for a centralised critic) concatenates all agents' observations
    (``(A * k * 14,)`` float32, ``state_space``).

    ## Rewards

    By ``reward_mode`` (per agent, Python floats, clipped to +-1e6). Each uses only what a
    deployed filter sees, except ``"error"``; ``docs/rewards.md`` measures how well each one
    ranks the grid cells by their true estimation error.

    * ``"energy"`` (default): ``-log(mean nu' nu)`` of the output filter over the period: small
      one-step prediction errors of the measurement (the prediction-error criterion; the
      optimal gain minimises the innovation variance). Its reward-maximising fixed cell is within
      4 % of the lowest-error cell on every ``default/*`` preset, fixed and randomised noise.
    * ``"nll"``: minus the output filter's mean innovation negative log-likelihood per
      measurement, ``-(log det S_k + nu_k' S_k^-1 nu_k)`` (without ``m log 2 pi``): the
      maximum-likelihood criterion of adaptive Kalman filtering. It also asks the predicted S to
      match the innovations, i.e. the right *scale* of (Q, R), which the error does not depend
      on: a lower rank correlation with the true error than ``"energy"``.
    * ``"innovation"``: literal mode: :func:`mas_rukf_env.core.rewards.probe_advantage` (how much
      lower the chosen cell's innovation energy was than the nominal UKF's, in the paper's or the
      log-ratio form per ``cfg.tuning.reward``); safe mode: minus ``probe_advantage`` (the output
      filter beating its random neighbouring probe).
    * ``"nis"``: ``-|mean NIS of the output filter - m|`` with ``m = nis_target`` (2).
    * ``"error"``: privileged: minus the true position RMSE of the output filter over the period.

    In the period the loop diverges every agent gets ``divergence_penalty`` (default -10).

    ## Starting State

    True states from Table 2 of the paper, filters started at ``x(0) + N(0, P0)``, every agent's
    output cell at ``cfg.grid.init_cell``; domain randomisation (``cfg.randomization``) draws the
    episode's true noise levels and fault scale from the scenario's ``domain`` stream.

    ## Episode End

    * Termination (all agents): the closed loop diverged (an agent farther than
      ``cfg.plant.divergence_bound`` from the leader, or a non-finite value); infos carry ``t_div``.
    * Truncation (all agents): after ``cfg.n_periods`` steps (the horizon), or ``max_cycles``.

    After either, ``agents`` is empty; ``step`` then raises ``RuntimeError`` until ``reset``.
    ``reset(seed=None, options=None)`` takes no options: an unknown key raises
    :class:`~mas_rukf_env.errors.UnknownArgumentError` (PettingZoo's API test's probe
    ``options={"options": 1}`` is accepted).

    ## Infos

    Per agent: ``rmse`` (true position RMSE over the period; at reset the initial error),
    ``aem_est``, ``rem_est`` (Eqs. 28-29 on the output estimates at the end of the period),
    ``tracking_error`` (true ``||x_i - x0||``), ``nis``, ``nll`` (mean innovation NLL), ``logdet_s``
    (mean log det S), ``reward``, ``probe_advantage``, ``cell``,
    ``prev_cell``, ``probe_cell``, ``probe_base``, ``probe_move`` (-1: none), ``log_scales``,
    ``probe_log_scales`` (log10 q, log10 r), ``t_div`` (s, ``inf`` while running), ``diverged``,
    ``time`` (s), ``period``.

    ## Arguments

    ```python
    mas_rukf_env.parallel_env(scenario="default/uncertain-dynamics", action_mode="move",
                              reward_mode="energy", render_mode=None, randomize=None,
                              split=None, divergence_penalty=-10.0, nis_target=2.0,
                              max_cycles=None, obs_history=1, max_memory_gb=None,
                              tuning_spec=None, **overrides)
    MasRukfParallelEnv.from_spec(spec, render_mode=None)
    ```

    Every argument but ``render_mode`` describes the env: they make one
    :class:`~mas_rukf_env.envs.spec.TuningSpec` (validated there, kept as ``tuning_spec``);
    ``tuning_spec=spec`` (or :meth:`from_spec`) passes a spec instead, with the other arguments
    left at their defaults.

    ``max_memory_gb`` caps the estimated memory (:func:`~mas_rukf_env.envs.vector.estimate_memory`;
    default ``$MAS_RUKF_MAX_ENV_MEMORY_GB``, else min(4 GiB, half the RAM)): a longer
    ``obs_history`` raises ``ValueError`` before anything is allocated.

    ``obs_history``: the periods per observation (an integer >= 1, see the observation space);
    ``scenario``: a preset name (:func:`mas_rukf_env.list_scenarios`) or a ``ScenarioConfig``;
    ``overrides``: ``get_scenario`` keys such as ``plant__horizon=2.0``; ``randomize``/``split``
    override ``cfg.randomization.enabled``/``split``; ``render_mode``: ``None``, ``"human"``,
    ``"rgb_array"`` or ``"ansi"``.

    ## Version History

    * v0: initial release; ``obs_history`` added later (its default keeps the v0 observations).
    """

    metadata: dict[str, Any] = {  # noqa: RUF012  (PettingZoo declares it an instance attribute)
        "name": "mas_rukf_v0",
        "render_modes": list(RENDER_MODES),
        "is_parallelizable": True,
        "render_fps": 10,
    }
    possible_agents: list[str]
    agents: list[str]
    state_space: spaces.Box

    if not TYPE_CHECKING:  # the page of this class shows its own constructor (pdoc); a type
        __init__ = SingleEnv.__init__  # checker reads the inherited one, the same function

    def _build(self, spec: TuningSpec) -> None:
        if spec.action_mode not in ACTION_MODES:  # one action per agent: no joint-cell
            raise ValueError(f"action_mode={spec.action_mode!r}: must be one of {list(ACTION_MODES)}")
        check_single(spec, "MasRukfParallelEnv")
        self.core = build_core(spec)
        self.cfg = self.core.cfg
        self.possible_agents = [f"agent_{i}" for i in range(self.cfg.n_agents)]
        self.agents = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self._obs_space = self.core.agent_observation_space
        self._act_space = self.core.agent_action_space
        A = self.cfg.n_agents
        self.state_space = spaces.Box(
            np.tile(self._obs_space.low, A), np.tile(self._obs_space.high, A), dtype=np.float32
        )

    @property
    def max_cycles(self) -> int | None:
        """Cap on the episode length in steps (``None``: the scenario's horizon)."""
        return self.core.max_cycles

    @max_cycles.setter
    def max_cycles(self, value: int | None) -> None:
        # the spec says what the env runs: a new spec, validated as every spec is
        self.core.spec = dataclasses.replace(self.core.spec, max_cycles=value)
        self.core.max_cycles = value

    def observation_space(self, agent: str) -> spaces.Space:
        self._check_agent(agent)
        return self._obs_space

    def action_space(self, agent: str) -> spaces.Space:
        self._check_agent(agent)
        return self._act_space

    def _check_agent(self, agent: str) -> None:
        if agent not in self._index:
            raise KeyError(f"unknown agent {agent!r}; agents are {self.possible_agents}")

    def reset(
        self, seed: int | None = None, options: dict | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        # no options; PettingZoo's API test probes the signature with options={"options": 1}
        check_reset_options(options, ("options",) if options == {"options": 1} else ())
        obs, infos = self.core.reset(seeds=[seed])
        self.agents = self.possible_agents[:]
        return self._split(obs[0]), self._split_infos(infos)

    def step(
        self, actions: dict[str, Any]
    ) -> tuple[
        dict[str, np.ndarray], dict[str, float], dict[str, bool], dict[str, bool], dict[str, dict[str, Any]]
    ]:
        if not self.agents:
            raise RuntimeError(
                "step() called with no live agents: the episode has ended (or never "
                "started); call reset() first"
            )
        if not isinstance(actions, dict):
            raise ValueError(f"actions: expected a dict agent -> action, got {type(actions).__name__}")
        missing = [a for a in self.agents if a not in actions]
        extra = [a for a in actions if a not in self._index]
        if missing or extra:
            raise ValueError(f"actions: missing agents {missing}, unknown agents {extra}")
        batch = self._stack([actions[a] for a in self.possible_agents])
        obs, r, term, trunc, infos = self.core.step(batch)
        rewards = {a: float(r[0, i]) for i, a in enumerate(self.possible_agents)}
        t, tr = bool(term[0]), bool(trunc[0])
        terminations = dict.fromkeys(self.possible_agents, t)
        truncations = dict.fromkeys(self.possible_agents, tr)
        if t or tr:
            self.agents = []
        return self._split(obs[0]), rewards, terminations, truncations, self._split_infos(infos)

    def _stack(self, acts: list[Any]) -> np.ndarray:
        """Per-agent actions -> a ``(1, A)`` or ``(1, A, 2)`` array; type errors become ValueError."""
        cont = self.core.action_mode == "continuous"
        rows = []
        for i, act in enumerate(acts):
            if isinstance(act, bool | np.bool_) or act is None:
                raise ValueError(f"actions[{self.possible_agents[i]!r}]={act!r}: not a valid action")
            try:
                v = np.asarray(act)
            except (TypeError, ValueError) as e:
                raise ValueError(f"actions[{self.possible_agents[i]!r}]={act!r}: {e}") from None
            want = (2,) if cont else ()
            if v.shape != want:
                raise ValueError(
                    f"actions[{self.possible_agents[i]!r}]: expected shape {want}, got {v.shape}"
                )
            if v.dtype.kind not in ("fiu" if cont else "iu"):
                kind = "real numbers" if cont else "an integer"
                raise ValueError(
                    f"actions[{self.possible_agents[i]!r}]={act!r}: expected {kind}, got {v.dtype}"
                )
            rows.append(v)
        try:
            arr = np.stack(rows)
        except (TypeError, ValueError) as e:
            raise ValueError(f"actions: {e}") from None
        return arr[None]

    def _split(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        return {a: obs[i] for i, a in enumerate(self.possible_agents)}

    def _split_infos(self, infos: dict[str, np.ndarray]) -> dict[str, dict[str, Any]]:
        return dict(zip(self.possible_agents, TuningCore.agent_infos(infos, 0)))

    def state(self) -> np.ndarray:
        """All agents' current observations concatenated, ``(A * k * 14,)`` float32."""
        return self.core.obs[0].reshape(self.cfg.n_agents * self.core.obs_dim).copy()


def parallel_env(**kwargs: Any) -> MasRukfParallelEnv:
    """The PettingZoo ``ParallelEnv`` (see :class:`MasRukfParallelEnv` for the arguments)."""
    return MasRukfParallelEnv(**kwargs)


def raw_env(**kwargs: Any) -> AECEnv:
    """The AEC conversion of :func:`parallel_env` without the order-enforcing wrapper."""
    return parallel_to_aec_wrapper(MasRukfParallelEnv(**kwargs))


def env(**kwargs: Any) -> AECEnv:
    """The AEC environment: :func:`raw_env` wrapped in ``OrderEnforcingWrapper``
    (what ``pettingzoo.utils.parallel_to_aec`` returns)."""
    return OrderEnforcingWrapper(raw_env(**kwargs))
