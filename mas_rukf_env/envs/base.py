"""The one batched adapter between the closed-loop core and every environment front end.

:class:`TuningCore` holds a batch of B scenarios (one :class:`~mas_rukf_env.core.sim.SimState`
batch and one :class:`~mas_rukf_env.core.rng.NoiseStreams` per scenario), turns per-agent actions
into a :class:`~mas_rukf_env.core.sim.FilterChoice`, calls :func:`mas_rukf_env.core.sim.step`
once per environment step for the whole (sub-)batch and returns observations, rewards, flags and
infos as batched arrays ``(B, A, ...)``. The PettingZoo and Gymnasium single environments are a
batch of one, the vector environment a batch of N, the SB3 adapter wraps the vector environment.

The RUKF wiring copies the ``"rukf"`` branch of :func:`mas_rukf_env.simulate.simulate`:

* ``cfg.tuning.mode == "literal"``: the grid (probe) UKF uses the output filter's cell
  (Algorithm 1: both use s') and is reset to the nominal UKF after every period
  (``sync_filter(state, PROBE, NOM)``, line 20).
* ``cfg.tuning.mode == "safe"``: the probe uses the output cell moved by a uniform random move
  drawn from the scenario's ``streams.probe`` (``integers(0, 5, size=A)``; ``cfg.tuning.probe ==
  "same"``: no move) and is reset to the output filter at the start of every period
  (``sync_filter(state, PROBE, OUT)``).

Because every scenario owns its noise streams, a batch of N scenarios seeded s_0..s_{N-1} gives
exactly the trajectories of N batches of one with those seeds. The period draws come from
:class:`~mas_rukf_env.core.drawahead.DrawAhead`, a block of periods per generator call: the same
numbers as drawing period by period.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces

from ..config import ScenarioConfig
from ..core import grid as G
from ..core import metrics as M
from ..core import observe, sim, wiring
from ..core.cells import PROBE_KINDS, cell_tables, period_cells
from ..core.drawahead import DrawAhead
from ..core.layout import NOM, OUT, PROBE
from ..core.observe import OBS_DIM, OBS_FEATURES, OBS_HIGH, OBS_LOW
from ..core.rewards import (
    DEFAULT_REWARD_MODE,
    PRIVILEGED_REWARD_MODES,
    REWARD_CLIP,  # noqa: F401  (re-exported)
    REWARD_MODES,
    clip_nonfinite,
    period_reward,
    period_rewards,
    probe_advantage,  # noqa: F401  (re-exported)
)
from ..core.rng import NoiseStreams, make_streams
from ..errors import UnknownArgumentError
from ..reward_modes import python_rewards
from ..reward_modes import reward_mode as _reward_mode
from .spec import (
    ACTION_MODES,
    DEFAULT_SCENARIO,
    TuningSpec,
    _is_int,
    check_obs_history,
    make_config,
)

__all__ = [
    "ACTION_MODES",
    "DEFAULT_REWARD_MODE",
    "DEFAULT_SCENARIO",
    "OBS_DIM",
    "OBS_FEATURES",
    "OBS_HIGH",
    "OBS_LOW",
    "OBS_REWARD_MODE",
    "PRIVILEGED_REWARD_MODES",
    "REWARD_MODES",
    "TuningCore",
    "check_obs_history",
    "check_reset_options",
    "make_config",
    "period_reward",
    "push_frame",
    "repeat_frame",
]


_OBS_LOW64 = OBS_LOW.astype(np.float64)
_OBS_HIGH64 = OBS_HIGH.astype(np.float64)

_TINY = 1e-30
# the reward mode of observation feature 9 (deployable: computed from the innovations)
OBS_REWARD_MODE = "energy"
# filter order of the energy features: output, probe, nominal
_EORDER = [OUT, PROBE, NOM]

# info keys: per scenario (B,) and per agent (B, A, ...)
SCENARIO_INFO_KEYS = ("aem_est", "rem_est", "t_div", "diverged", "time", "period")
AGENT_INFO_KEYS = (
    "rmse",
    "tracking_error",
    "nis",
    "nll",
    "logdet_s",
    "postfit",
    "hph",
    "reward",
    "probe_advantage",
    "cell",
    "probe_cell",
    "prev_cell",
    "probe_base",
    "probe_move",
    "log_scales",
    "probe_log_scales",
)


def build_core(spec: TuningSpec, record: bool = False) -> TuningCore:
    """The :class:`TuningCore` of a :class:`~mas_rukf_env.envs.spec.TuningSpec` (every env builds
    its core here): the spec's estimated memory is checked
    (:func:`~mas_rukf_env.envs.memory.check_env_memory`) before anything is allocated."""
    from .memory import check_env_memory

    check_env_memory(spec.cfg, spec.num_envs, spec.obs_history, spec.max_memory_gb, "max_memory_gb")
    return TuningCore.from_spec(spec, record=record)


def _whole(m: np.ndarray, idx: np.ndarray, B: int) -> np.ndarray:
    """``m`` (rows ``idx``) as a whole batch's ``(B, ...)``; the other rows are zeros, which the
    kernel does not read (it skips the scenarios that ``sim.step(..., active=...)`` pauses)."""
    out = np.zeros((B, *m.shape[1:]))
    out[idx] = m
    return out


def check_seed(seed: Any) -> int | None:
    """A reset seed: a non-negative integer (not a bool) or ``None``; ``ValueError`` otherwise."""
    if seed is not None and (not _is_int(seed) or seed < 0):
        raise ValueError(f"seed={seed!r}: must be a non-negative integer or None")
    return None if seed is None else int(seed)


def check_reset_options(options: Any, allowed: Sequence[str] = ()) -> dict[str, Any]:
    """``reset(options=...)``: ``None`` or a dict whose keys are among ``allowed``; returns the
    dict (empty for ``None``). Raises :class:`~mas_rukf_env.errors.UnknownArgumentError` for an
    unknown key (they used to be ignored silently) and ``ValueError`` for a non-dict."""
    if options is None:
        return {}
    if not isinstance(options, dict):
        raise ValueError(f"options={options!r}: must be a dict or None")
    unknown = sorted(str(k) for k in options if k not in allowed)
    if unknown:
        takes = f"it takes {list(allowed)}" if allowed else "this environment takes none"
        raise UnknownArgumentError(f"reset(options={options!r}): unknown option(s) {unknown}; {takes}")
    return options


def repeat_frame(frame: np.ndarray, k: int) -> np.ndarray:
    """The history at an episode start: ``frame (..., D)`` repeated k times, ``(..., k * D)``.

    Repeating (rather than zero-padding) keeps every slot inside the observation bounds and
    makes the history of a reset look like k periods spent at the initial cell.
    """
    return np.tile(frame, (1,) * (frame.ndim - 1) + (k,))


def push_frame(stack: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """``stack (..., k * D)`` (oldest period first) with its oldest frame dropped and
    ``frame (..., D)`` appended: a new array of the stack's shape (k = 1: ``frame`` itself)."""
    D = frame.shape[-1]
    assert stack.shape[:-1] == frame.shape[:-1] and stack.shape[-1] % D == 0, (stack.shape, frame.shape)
    return np.concatenate([stack[..., D:], frame], axis=-1)


def _affine(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(scale, offset) mapping [lo, hi] onto [-1, 1] per component (0 where lo == hi)."""
    span = hi - lo
    scale = np.where(span > 0, 2.0 / np.where(span > 0, span, 1.0), 0.0)
    return scale, np.where(span > 0, -1.0 - lo * scale, 0.0)


class TuningCore:
    """A batch of B covariance-tuning episodes over one scenario; every front end adapts this.

    Args:
        cfg: the scenario.
        batch_size: B, the number of scenarios stepped together.
        action_mode: ``"move"`` (Discrete(5) per agent, :data:`mas_rukf_env.core.grid.MOVES`
            from the current output cell), ``"cell"`` (Discrete(C*D), absolute cell
            ``i * D + j``) or ``"continuous"`` (Box(-1, 1, (2,)) mapped linearly onto the grid's
            log10 ranges of the Q and R scales).
        reward_mode: one of :data:`REWARD_MODES` (default ``"energy"``; see the environments' docs)
            or a mode of the registry (:mod:`mas_rukf_env.reward_modes`: ``register_reward_mode``,
            the ``mas_rukf_env.reward_modes`` entry points), a Python function of the period's
            outputs.
        divergence_penalty: every agent's reward in the period the loop diverges.
        nis_target: m of the ``"nis"`` reward -|NIS - m| (the measurement dimension, 2).
        max_cycles: cap on the episode length in decision periods (default ``cfg.n_periods``).
        record: ask the core for per-plant-step records (``last_output.x``, ``x_hat``, ``u``).
        obs_history: k, the number of decision periods each observation holds: the per-period
            features (:data:`OBS_FEATURES`) of the last k periods concatenated, oldest first
            (:func:`push_frame`); at reset the reset features are repeated k times
            (:func:`repeat_frame`). 1 (default): the last period only.

    The arguments are validated by the :class:`~mas_rukf_env.envs.spec.TuningSpec` they make
    (``batch_size`` is its ``num_envs``), kept as ``spec``; :meth:`from_spec` builds a core of a
    spec (:func:`build_core` checks its memory first).

    Arrays (B scenarios, A agents, D = :data:`OBS_DIM`, k = ``obs_history``): ``obs (B, A, k * D)``
    float32 (``obs_dim = k * D``), ``frame (B, A, D)`` float32 (the last period's features);
    ``cells, probe_cells, prev_cells (B, A, 2)`` int; ``log_scales (B, A, 2)`` (log10 q, log10 r)
    of the output filter; ``periods (B,)``; ``done (B,)``.
    """

    def __init__(
        self,
        cfg: ScenarioConfig,
        batch_size: int = 1,
        action_mode: str = "move",
        reward_mode: str = DEFAULT_REWARD_MODE,
        divergence_penalty: float = -10.0,
        nis_target: float = 2.0,
        max_cycles: int | None = None,
        record: bool = False,
        obs_history: int = 1,
    ) -> None:
        if not isinstance(cfg, ScenarioConfig):
            raise ValueError(f"cfg={cfg!r}: must be a ScenarioConfig")
        if isinstance(action_mode, str) and action_mode not in ACTION_MODES:  # the spec allows joint-cell
            raise ValueError(f"action_mode={action_mode!r}: must be one of {list(ACTION_MODES)}")
        # every value is validated by the spec, once
        spec = TuningSpec(
            scenario=cfg, action_mode=action_mode, reward_mode=reward_mode, obs_history=obs_history,
            num_envs=batch_size, divergence_penalty=divergence_penalty, nis_target=nis_target,
            max_cycles=max_cycles,
        )  # fmt: skip
        self._setup(spec, record)

    @classmethod
    def from_spec(cls, spec: TuningSpec, record: bool = False) -> TuningCore:
        """The core of ``spec`` (a batch of ``spec.num_envs``, in ``spec.core_action_mode``), with
        no memory check (:func:`build_core` has it)."""
        if not isinstance(spec, TuningSpec):
            raise ValueError(f"spec={spec!r}: must be a TuningSpec")
        core = cls.__new__(cls)
        core._setup(spec, record)
        return core

    def _setup(self, spec: TuningSpec, record: bool) -> None:
        """Everything of the constructor but the validation, which ``spec`` did."""
        self.spec = spec
        self.cfg = cfg = spec.cfg
        # a compiled built-in mode (fn None) or a registered Python one
        self._reward = _reward_mode(spec.reward_mode)
        self.batch_size = B = spec.num_envs
        self.n_agents = A = cfg.n_agents
        self.action_mode = action_mode = spec.core_action_mode
        self.reward_mode = spec.reward_mode
        self.divergence_penalty = spec.divergence_penalty
        self.nis_target = spec.nis_target
        self.max_cycles = spec.max_cycles
        self.record = bool(record)
        self.obs_history = k = spec.obs_history
        self.obs_dim = k * OBS_DIM
        # the PeriodOutput of the last step() (rows: the scenarios that call stepped)
        self._last_output: sim.PeriodOutput | None = None
        self.grid_shape = (C, D) = cfg.grid.shape
        (self._lq, self._hq), (self._lr, self._hr) = G.log_range(cfg.grid)
        self._lo = np.array([self._lq, self._lr])
        self._hi = np.array([self._hq, self._hr])
        # one grid step in log10 space (the continuous safe probe's move)
        self._log_step = np.array(
            [(self._hq - self._lq) / max(C - 1, 1), (self._hr - self._lr) / max(D - 1, 1)]
        )
        # affine maps of cells / log scales onto [-1, 1]; the cells' covariances and log10 scales
        self._cell_affine = _affine(np.zeros(2), np.array([C - 1.0, D - 1.0]))
        self._cell_tables()
        self._log_affine = _affine(self._lo, self._hi)

        if action_mode == "move":
            self.agent_action_space: spaces.Space = spaces.Discrete(len(G.MOVES))
        elif action_mode == "cell":
            self.agent_action_space = spaces.Discrete(C * D)
        else:
            self.agent_action_space = spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
        self.agent_observation_space = spaces.Box(np.tile(OBS_LOW, k), np.tile(OBS_HIGH, k), dtype=np.float32)

        self.streams: list[NoiseStreams | None] = [None] * B
        # the period draws of every scenario, a block of periods per generator call
        self.draw_ahead = DrawAhead(cfg, B)
        self._roots: list[np.random.SeedSequence | None] = [None] * B
        self._state: sim.SimState | None = None
        init = np.array(cfg.grid.init_cell, dtype=np.int64)
        self.cells = np.broadcast_to(init, (B, A, 2)).copy()
        self.probe_cells = self.cells.copy()
        self.prev_cells = self.cells.copy()
        self.probe_moves = np.full((B, A), -1, dtype=np.int64)
        self.log_scales = self._cell_log(self.cells)
        self.probe_log_scales = self.log_scales.copy()
        self.last_reward = np.zeros((B, A))
        self.periods = np.zeros(B, dtype=np.int64)
        self.done = np.zeros(B, dtype=bool)
        self.ready = np.zeros(B, dtype=bool)  # reset and not done: may step
        self.frame = np.zeros((B, A, OBS_DIM), dtype=np.float32)
        self.obs = np.zeros((B, A, self.obs_dim), dtype=np.float32)
        self.last_nis = np.zeros((B, A, 3))

    def __getstate__(self) -> dict[str, Any]:
        # the cell tables are the config's and the reward mode is the registry's (both rebuilt on
        # load): a state file holds no extra class and no function
        return {k: v for k, v in self.__dict__.items() if k not in ("_tables", "_reward")}

    def __setstate__(self, state: dict[str, Any]) -> None:
        # a training checkpoint written before obs_history existed: one period per observation
        if "obs_history" not in state:
            state = {**state, "obs_history": 1, "obs_dim": OBS_DIM, "frame": state["obs"].copy()}
        # ... or before the draws ahead: the streams are where the episode is, so an empty
        # DrawAhead continues them exactly
        if "draw_ahead" not in state:
            state = {**state, "draw_ahead": DrawAhead(state["cfg"], state["batch_size"])}
        self.__dict__.update(state)
        if "_tables" not in state:
            self._cell_tables()
        if "_reward" not in state:
            self._reward = _reward_mode(self.reward_mode)
        if "spec" not in state:  # ... or before the spec: the one its values describe
            self.spec = TuningSpec(
                scenario=self.cfg, action_mode=self.action_mode, reward_mode=self.reward_mode,
                obs_history=self.obs_history, num_envs=self.batch_size,
                divergence_penalty=self.divergence_penalty, nis_target=self.nis_target,
                max_cycles=self.max_cycles,
            )  # fmt: skip

    def _cell_tables(self) -> None:
        """The :class:`~mas_rukf_env.core.cells.CellTables` and probe code of
        :func:`~mas_rukf_env.core.cells.period_cells` (the config's; rebuilt on load)."""
        self._tables = cell_tables(self.cfg.grid, *self._cell_affine)
        self._probe_kind = PROBE_KINDS[self.cfg.tuning.probe]

    # ------------------------------------------------------------------ helpers
    @property
    def started(self) -> bool:
        """Whether the batch has been reset at least once."""
        return self._state is not None

    @property
    def state(self) -> sim.SimState:
        """The batch's closed-loop state (privileged: true states, filters); after ``reset``.

        The live state: ``step`` advances its arrays in place, so ``.copy()`` what you keep."""
        if self._state is None:
            raise RuntimeError("the environment has no state yet: call reset() first")
        return self._state

    @property
    def last_output(self) -> sim.PeriodOutput:
        """The :class:`~mas_rukf_env.core.sim.PeriodOutput` of the last ``step`` (rows: the
        scenarios it stepped); with ``record=True`` it holds the per-plant-step records."""
        if self._last_output is None:
            raise RuntimeError("no step() since the last full reset()")
        return self._last_output

    @property
    def episode_length(self) -> int:
        """Decision periods per episode: ``cfg.n_periods``, capped by ``max_cycles``."""
        n = self.cfg.n_periods
        return n if self.max_cycles is None else max(1, min(n, int(self.max_cycles)))

    def _cell_log(self, cells: np.ndarray) -> np.ndarray:
        return self._tables.log[cells[..., 0], cells[..., 1]]

    def _nearest_cell(self, log_scales: np.ndarray) -> np.ndarray:
        C, D = self.grid_shape
        idx = np.rint((log_scales - self._lo) / np.where(self._log_step > 0, self._log_step, 1.0))
        idx = idx.astype(np.int64)
        idx[..., 0] = np.clip(idx[..., 0], 0, C - 1)
        idx[..., 1] = np.clip(idx[..., 1], 0, D - 1)
        return idx

    def _normalised_point(self, cells: np.ndarray, log_scales: np.ndarray) -> np.ndarray:
        """Cells (discrete modes) or log scales (continuous) mapped to [-1, 1], ``(..., 2)``."""
        if self.action_mode == "continuous":
            return log_scales * self._log_affine[0] + self._log_affine[1]
        return cells * self._cell_affine[0] + self._cell_affine[1]

    @staticmethod
    def _infer_move(prev: np.ndarray, new: np.ndarray) -> np.ndarray:
        """The move index taking ``prev`` to ``new`` (``(..., 2)``), -1 when no single move does."""
        d = new - prev
        match = np.all(d[..., None, :] == G.MOVES, axis=-1)
        return np.where(match.any(axis=-1), np.argmax(match, axis=-1), -1).astype(np.int64)

    def _index(self, index: np.ndarray | Sequence[int] | None) -> tuple[np.ndarray, bool]:
        if index is None:
            return np.arange(self.batch_size), True
        idx = np.asarray(index, dtype=np.int64).reshape(-1)
        if idx.size and (idx.min() < 0 or idx.max() >= self.batch_size):
            raise ValueError(f"index={index!r}: scenario indices must lie in [0, {self.batch_size})")
        if np.unique(idx).size != idx.size:
            raise ValueError(f"index={index!r}: repeated scenario index")
        full = idx.size == self.batch_size and bool(np.all(idx == np.arange(self.batch_size)))
        return idx, full

    # ------------------------------------------------------------------ actions
    def check_actions(self, actions: Any, n: int) -> np.ndarray:
        """Validate a batch of actions for ``n`` scenarios and return them as an array.

        Discrete modes: integers ``(n, A)`` inside the space; continuous: finite reals
        ``(n, A, 2)`` in [-1, 1]. Raises ``ValueError`` naming the problem; changes nothing.
        """
        A = self.n_agents
        try:
            arr = np.asarray(actions)
        except (TypeError, ValueError) as e:
            raise ValueError(f"actions: cannot be read as an array ({e})") from None
        if self.action_mode == "continuous":
            shape: tuple[int, ...] = (n, A, 2)
            if arr.dtype.kind not in "fiu":
                raise ValueError(f"actions: expected real numbers (float), got dtype {arr.dtype}")
        else:
            shape = (n, A)
            if arr.dtype.kind not in "iu":
                raise ValueError(
                    f"actions: expected integers for action_mode={self.action_mode!r}, got dtype {arr.dtype}"
                )
        if arr.shape != shape:
            raise ValueError(f"actions: expected shape {shape}, got {arr.shape}")
        if self.action_mode == "continuous":
            a = arr.astype(np.float64)
            if not np.all(np.isfinite(a)):
                raise ValueError(f"actions: must be finite, got {arr.tolist()}")
            if np.any(a < -1.0) or np.any(a > 1.0):
                raise ValueError(f"actions: must lie in [-1, 1], got {arr.tolist()}")
            return a
        nmax = int(self.agent_action_space.n)  # type: ignore[attr-defined]
        a = arr.astype(np.int64)
        if np.any(a < 0) or np.any(a >= nmax):
            raise ValueError(f"actions: must be integers in [0, {nmax}), got {arr.tolist()}")
        return a

    # ------------------------------------------------------------------ reset
    def reset(
        self, index: np.ndarray | Sequence[int] | None = None, seeds: Sequence[int | None] | None = None
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Start new episodes in scenarios ``index`` (default all).

        ``seeds[k]`` (an int) restarts scenario ``index[k]`` from ``make_streams(seed)``; ``None``
        continues that scenario's seed sequence (fresh entropy if it was never seeded), so a
        seeded reset followed by unseeded resets is reproducible. Returns observations
        ``(n, A, k * D)`` and infos of the reset scenarios.
        """
        idx, full = self._index(index)
        if seeds is None:
            seeds = [None] * idx.size
        if len(seeds) != idx.size:
            raise ValueError(f"seeds: expected {idx.size} seeds, got {len(seeds)}")
        for s in seeds:
            check_seed(s)
        if self._state is None and not full:
            raise RuntimeError("the first reset must reset every scenario of the batch")
        streams = []
        for b, s in zip(idx, seeds):
            root = self._roots[b]
            if s is not None or root is None:
                root = self._roots[b] = np.random.SeedSequence(None if s is None else int(s))
                self.streams[b] = make_streams(root)
            else:
                self.streams[b] = make_streams(root.spawn(1)[0])
            streams.append(self.streams[b])
        new = sim.init(self.cfg, streams)
        self.draw_ahead.restart(idx)
        self._state = new if full or self._state is None else self._state.put(idx, new, inplace=True)
        if full:
            self._last_output = None
        C0 = np.broadcast_to(np.array(self.cfg.grid.init_cell, dtype=np.int64), (idx.size, self.n_agents, 2))
        for arr in (self.cells, self.probe_cells, self.prev_cells):
            arr[idx] = C0
        self.log_scales[idx] = self._cell_log(C0)
        self.probe_log_scales[idx] = self.log_scales[idx]
        self.probe_moves[idx] = -1
        self.last_reward[idx] = 0.0
        self.last_nis[idx] = 0.0
        self.periods[idx] = 0
        self.done[idx] = False
        self.ready[idx] = True
        obs = np.zeros((idx.size, self.n_agents, OBS_DIM))
        point = self._normalised_point(self.cells[idx], self.log_scales[idx])
        obs[..., 0:2] = point
        obs[..., 2:4] = point
        obs[..., 11] = 1.0
        self.frame[idx] = frame = self._clip_obs(obs)
        self.obs[idx] = repeat_frame(frame, self.obs_history)
        return self.obs[idx].copy(), self._infos(
            idx, new, None, np.zeros((idx.size, self.n_agents)), np.zeros((idx.size, self.n_agents))
        )

    # ------------------------------------------------------------------ step
    def step(
        self,
        actions: Any,
        index: np.ndarray | Sequence[int] | None = None,
        with_infos: bool = True,
        checked: bool = False,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """One decision period for scenarios ``index`` (default all) with ``actions``
        (``with_infos=False``: the infos are ``{}``, for an adapter that does not pass them on;
        ``checked=True``: ``actions`` is what :meth:`check_actions` returned, for an adapter that
        validated them already).

        ``actions``: ``(n, A)`` integers or ``(n, A, 2)`` reals (see :meth:`check_actions`).
        Returns ``obs (n, A, k * D)`` float32, ``rewards (n, A)`` float64, ``terminated (n,)``,
        ``truncated (n,)`` and infos (arrays with leading axis n). Raises ``RuntimeError`` for a
        scenario that was not reset or whose episode ended, and ``ValueError`` for bad actions,
        before anything changes.
        """
        idx, full = self._index(index)
        if self._state is None or not np.all(self.ready[idx]):
            bad = idx[~self.ready[idx]]
            raise RuntimeError(
                f"step() on scenario(s) {bad.tolist()} whose episode has ended or not started: "
                "call reset() first"
            )
        a = actions if checked else self.check_actions(actions, idx.size)
        cfg = self.cfg
        prev = self.cells[idx]
        sel = slice(None) if full else idx  # the whole batch: views, not fancy-index copies
        draws, raw_probe = self.draw_ahead.next(idx, self.streams)
        literal = cfg.tuning.mode == "literal"
        if self.action_mode != "continuous":
            # the output filter's and the probe (grid) UKF's cells and covariances, wired as
            # simulate(estimator="rukf") does, in one compiled pass
            pc = period_cells(
                prev, a, self.action_mode == "cell", literal, self._probe_kind, raw_probe, self._tables
            )
            out_cell, out_log, pm, probe_cell, probe_log = pc[:5]
            p_out, p_probe, Qo, Ro, Qp, Rp = pc[5:]
            base = prev if literal else out_cell
        else:
            out_log = self._lo + (a + 1.0) * 0.5 * (self._hi - self._lo)
            out_cell = self._nearest_cell(out_log)
            if literal:
                probe_cell, probe_log, base = out_cell, out_log, prev
                pm = self._infer_move(prev, out_cell)
            else:
                pm = wiring.moves_from_draw(cfg, raw_probe, out_cell)
                base = out_cell
                probe_log = np.clip(out_log + G.MOVES[pm] * self._log_step, self._lo, self._hi)
                probe_cell = self._nearest_cell(probe_log)
            Qo, Ro = G.scale_matrices(cfg.grid, out_log[..., 0], out_log[..., 1])
            Qp, Rp = G.scale_matrices(cfg.grid, probe_log[..., 0], probe_log[..., 1])
            p_out = self._normalised_point(out_cell, out_log)
            p_probe = self._normalised_point(probe_cell, probe_log)
        # the whole batch in place (the core's state is its own: ``state`` is the live one);
        # a sub-batch steps with the other scenarios paused, so nothing else is copied
        rows, active = (None, None) if full else (idx, np.zeros(self.batch_size, dtype=bool))
        if active is not None:
            active[idx] = True
        mats = (Qo, Ro, Qp, Rp) if full else tuple(_whole(m, idx, self.batch_size) for m in (Qo, Ro, Qp, Rp))
        st = wiring.before_period(cfg, self._state, inplace=True, rows=rows)
        st, out = sim.step(
            st, sim.FilterChoice(*mats), self.streams, cfg,  # type: ignore[arg-type]
            record=self.record, draws=draws, inplace=True, active=active,
        )  # fmt: skip
        self._state = wiring.after_period(cfg, st, inplace=True, rows=rows)
        out = out if full else out.rows(idx)
        self._last_output = out

        # rewards: probe_advantage, period_reward and the divergence penalty in one compiled pass
        if self._reward.fn is None:
            adv, r = period_rewards(self.reward_mode, out, cfg, self.nis_target, self.divergence_penalty)
            r_energy = r if self.reward_mode == OBS_REWARD_MODE else None
        else:  # a Python reward mode: the compiled pass gives adv and feature 9, then the function
            adv, r_energy = period_rewards(
                OBS_REWARD_MODE, out, cfg, self.nis_target, self.divergence_penalty
            )
            r = python_rewards(self._reward, out, cfg, adv, self.divergence_penalty)
        terminated = out.diverged.copy()

        # bookkeeping
        self.periods[sel] += 1
        truncated = (self.periods[sel] >= self.episode_length) & ~terminated
        self.done[sel] = terminated | truncated
        self.ready[sel] = ~self.done[sel]
        self.prev_cells[sel] = prev
        self.cells[sel] = out_cell
        self.log_scales[sel] = out_log
        self.probe_cells[sel] = probe_cell
        self.probe_log_scales[sel] = probe_log
        self.probe_moves[sel] = pm
        self.last_reward[sel] = r
        self.last_nis[sel] = out.nis
        # feature 9 is the deployable energy reward under every reward mode (no privileged feature)
        r_obs = r_energy if r_energy is not None else self._obs_reward(out, cfg)

        # observations (the log10 stays numpy's, the rest is one compiled pass)
        nm = np.maximum(out.n_meas, 1.0)[..., None]
        log_energy = np.log10(out.energy[..., _EORDER] / nm + _TINY)
        self.frame[sel] = frame = observe.frame(
            p_out, p_probe, log_energy, out.nis, r_obs, self.periods[sel] / self.episode_length, out.n_meas, out.steps,
            out.logdet, _OBS_LOW64, _OBS_HIGH64,
        )  # fmt: skip
        self.obs[sel] = push_frame(self.obs[sel], frame)
        infos = self._infos(idx, self._state, out, r, adv, base, full) if with_infos else {}
        return self.obs[sel].copy(), r, terminated, truncated, infos

    def _obs_reward(self, out: sim.PeriodOutput, cfg: ScenarioConfig) -> np.ndarray:
        """The ``(n, A)`` energy rewards of a period (observation feature 9), with the divergence
        penalty, when the env's own reward mode is another one."""
        return period_rewards(OBS_REWARD_MODE, out, cfg, self.nis_target, self.divergence_penalty)[1]

    @staticmethod
    def _clip_obs(obs: np.ndarray) -> np.ndarray:
        obs = np.minimum(np.maximum(clip_nonfinite(obs), _OBS_LOW64), _OBS_HIGH64)
        return obs.astype(np.float32)

    def _infos(
        self,
        idx: np.ndarray,
        state: sim.SimState,
        out: sim.PeriodOutput | None,
        r: np.ndarray,
        adv: np.ndarray,
        base: np.ndarray | None = None,
        full: bool = False,
    ) -> dict[str, np.ndarray]:
        """Infos of scenarios ``idx``; ``state`` is their sub-batch (or the whole batch);
        ``full``: ``idx`` is the whole batch in order."""
        whole = state.batch_size != idx.size
        sel = slice(None) if full else idx  # (a fancy index copies: the copies below are the infos')
        k, x, xf = (state.k[idx], state.x[idx], state.xf[idx]) if whole else (state.k, state.x, state.xf)
        t = k * self.cfg.plant.dt
        # after a divergence the states may hold inf/nan: the metrics are sanitised (+-1e12)
        track, aem_est, rem_est = M.period_metrics(k, self.cfg.plant.dt, x, xf, OUT)
        if out is None:
            with np.errstate(invalid="ignore", over="ignore"):
                rmse = clip_nonfinite(np.sqrt(((x[..., :2] - xf[:, :, OUT, :2]) ** 2).sum(-1)))
            nis = np.zeros_like(rmse)
            nll = np.zeros_like(rmse)
            logdet = np.zeros_like(rmse)
            postfit = np.zeros_like(rmse)
            hph = np.zeros_like(rmse)
            t_div = np.full(idx.size, np.inf)
            diverged = np.zeros(idx.size, dtype=bool)
        else:
            rmse = out.rmse.copy()
            nis = out.nis[..., OUT].copy()
            nll = out.nll[..., OUT].copy()
            logdet = out.logdet[..., OUT].copy()
            postfit = out.postfit.copy()
            hph = out.hph.copy()
            t_div = np.where(np.isnan(out.t_div), np.inf, out.t_div)
            diverged = out.diverged.copy()
        return {
            "aem_est": aem_est,
            "rem_est": rem_est,
            "t_div": t_div,
            "diverged": diverged,
            "time": t.astype(np.float64),
            "period": self.periods[sel].copy(),
            "rmse": rmse,
            "tracking_error": track,
            "nis": nis,
            "nll": nll,
            "logdet_s": logdet,
            "postfit": postfit,
            "hph": hph,
            "reward": np.array(r, dtype=np.float64),
            "probe_advantage": np.array(adv, dtype=np.float64),
            "cell": self.cells[sel].copy(),
            "probe_cell": self.probe_cells[sel].copy(),
            "prev_cell": self.prev_cells[sel].copy(),
            "probe_base": (self.cells[sel] if base is None else base).copy(),
            "probe_move": self.probe_moves[sel].copy(),
            "log_scales": self.log_scales[sel].copy(),
            "probe_log_scales": self.probe_log_scales[sel].copy(),
        }

    # ------------------------------------------------------------------ views for adapters
    @staticmethod
    def agent_info(infos: dict[str, np.ndarray], k: int, a: int) -> dict[str, Any]:
        """Scenario ``k``'s infos for agent ``a`` as Python scalars and tuples (PettingZoo)."""
        return TuningCore.agent_infos(infos, k)[a]

    @staticmethod
    def agent_infos(infos: dict[str, np.ndarray], k: int) -> list[dict[str, Any]]:
        """Scenario ``k``'s infos, one dict of Python scalars and tuples per agent (PettingZoo)."""
        common = {key: infos[key][k].item() for key in SCENARIO_INFO_KEYS}
        per = {key: infos[key][k].tolist() for key in AGENT_INFO_KEYS}
        A = len(per["rmse"])
        out = []
        for a in range(A):
            d = dict(common)
            for key, vals in per.items():
                v = vals[a]
                d[key] = tuple(v) if isinstance(v, list) else v
            out.append(d)
        return out

    @staticmethod
    def scenario_info(infos: dict[str, np.ndarray], k: int) -> dict[str, Any]:
        """Scenario ``k``'s infos: scalars per scenario, arrays ``(A, ...)`` per agent (Gymnasium)."""
        d: dict[str, Any] = {key: infos[key][k].item() for key in SCENARIO_INFO_KEYS}
        for key in AGENT_INFO_KEYS:
            d[key] = infos[key][k].copy()
        return d
