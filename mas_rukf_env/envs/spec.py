"""One description of an environment: :class:`TuningSpec`, validated once.

Every front end (the Gymnasium env, the PettingZoo ``ParallelEnv``, the native vector env and,
through it, the SB3 adapter) and :func:`~mas_rukf_env.envs.base.build_core` take a
:class:`TuningSpec`; their keyword constructors build one from their keywords and pass it on::

    spec = TuningSpec(scenario="default/sensor-degradation", action_mode="cell", obs_history=4)
    env = CovarianceTuningEnv.from_spec(spec)
    par = MasRukfParallelEnv.from_spec(spec)
    venv = CovarianceTuningVectorEnv.from_spec(dataclasses.replace(spec, num_envs=64))
    env = gymnasium.make("mas_rukf_env/CovarianceTuning-v0", tuning_spec=spec)

The spec is named ``TuningSpec`` rather than ``EnvSpec`` because Gymnasium's own
``gymnasium.EnvSpec`` is what ``env.spec`` holds (the registration, set by ``gymnasium.make``).

Seeds are not part of the spec: they are ``reset(seed=...)`` arguments (the vector env seeds
sub-environment b with ``seed + b``). What only a front end has (``render_mode``, the vector
env's ``autoreset_mode``) stays a constructor argument of that front end.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..config import ScenarioConfig
from ..core.rewards import DEFAULT_REWARD_MODE
from ..reward_modes import reward_mode as _reward_mode
from ..scenarios import get_scenario

__all__ = [
    "ACTION_MODES",
    "CENTRAL_ACTION_MODES",
    "DEFAULT_SCENARIO",
    "TuningSpec",
    "check_obs_history",
    "make_config",
    "spec_of",
]

DEFAULT_SCENARIO = "default/uncertain-dynamics"
#: the core's (and the parallel env's) action modes: one action per agent
ACTION_MODES = ("move", "cell", "continuous")
#: the centralised envs' modes: the core's and ``"joint-cell"`` (one cell for every agent)
CENTRAL_ACTION_MODES = ("move", "cell", "joint-cell", "continuous")


def _is_int(v: Any) -> bool:
    """An integer that is not a bool."""
    return isinstance(v, int | np.integer) and not isinstance(v, bool | np.bool_)


def _real_arg(name: str, value: Any) -> float:
    """A finite real argument (int or float; not bool, str or None)."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name}={value!r}: must be a number, got {type(value).__name__}")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name}={value!r}: must be finite")
    return v


def check_obs_history(obs_history: Any) -> int:
    """``obs_history``: the number k of decision periods an observation holds, an integer >= 1
    (not a bool); ``ValueError`` otherwise. The one rule: :class:`TuningSpec` applies it, and so
    does the command line's learner spec (``"ppo:shared:h4"``) before it becomes a run."""
    if not _is_int(obs_history) or obs_history < 1:
        raise ValueError(f"obs_history={obs_history!r}: must be an integer >= 1 (1: the last period only)")
    return int(obs_history)


def make_config(
    scenario: str | ScenarioConfig = DEFAULT_SCENARIO,
    randomize: bool | None = None,
    split: str | None = None,
    **overrides: Any,
) -> ScenarioConfig:
    """The scenario an environment runs: a preset name or a config, with overrides applied.

    ``overrides`` are :func:`mas_rukf_env.scenarios.get_scenario` keys (``plant__horizon=2.0``);
    ``randomize`` and ``split`` (``"train"``/``"test"``), when given, override
    ``cfg.randomization.enabled`` and ``cfg.randomization.split``.
    """
    if not isinstance(scenario, str | ScenarioConfig):
        raise ValueError(f"scenario={scenario!r}: must be a preset name or a ScenarioConfig")
    cfg = get_scenario(scenario, **overrides)
    if split is not None and (not isinstance(split, str) or split not in ("train", "test")):
        raise ValueError(f"split={split!r}: must be 'train', 'test' or None")
    if randomize is not None and not isinstance(randomize, bool | np.bool_):
        raise ValueError(f"randomize={randomize!r}: must be a bool or None")
    rnd = cfg.randomization
    if randomize is not None:
        rnd = dataclasses.replace(rnd, enabled=bool(randomize))
    if split is not None:
        rnd = dataclasses.replace(rnd, split=split)
    if rnd is not cfg.randomization:
        cfg = dataclasses.replace(cfg, randomization=rnd)
    return cfg


@dataclass(frozen=True)
class TuningSpec:
    """What an environment runs, validated once (here): every env kind is built from one.

    Args:
        scenario: a preset name (:func:`mas_rukf_env.list_scenarios`) or a ``ScenarioConfig``.
        action_mode: ``"move"``, ``"cell"``, ``"continuous"`` or, for the centralised envs
            (Gymnasium and vector), ``"joint-cell"`` (one cell for every agent).
        reward_mode: a built-in, registered or plugin reward mode (:mod:`mas_rukf_env.reward_modes`).
        obs_history: k, the decision periods an observation holds (an integer >= 1).
        num_envs: the batch size B, scenarios stepped together (the single envs: 1).
        randomize: overrides ``cfg.randomization.enabled`` when given.
        split: ``"train"`` or ``"test"``: overrides ``cfg.randomization.split`` when given.
        divergence_penalty: every agent's reward in the period the loop diverges.
        nis_target: m of the ``"nis"`` reward (>= 0).
        max_cycles: cap on the episode length in decision periods (``None``: the horizon).
        max_memory_gb: cap on the estimated memory
            (:func:`~mas_rukf_env.envs.memory.estimate_memory`, checked by ``build_core`` before
            anything is allocated; ``None``: ``$MAS_RUKF_MAX_ENV_MEMORY_GB`` or min(4 GiB, half
            the RAM)).
        overrides: :func:`mas_rukf_env.get_scenario` keys (``{"plant__horizon": 2.0}``).

    ``cfg`` is the ``ScenarioConfig`` the spec describes (built and validated with the spec);
    ``core_action_mode`` the core's mode (``"joint-cell"`` is the core's ``"cell"``). A bad value
    raises one ``ValueError`` naming the field, the value and what is allowed; variants come from
    ``dataclasses.replace(spec, ...)``, which validates again.
    """

    scenario: str | ScenarioConfig = DEFAULT_SCENARIO
    action_mode: str = "move"
    reward_mode: str = DEFAULT_REWARD_MODE
    obs_history: int = 1
    num_envs: int = 1
    randomize: bool | None = None
    split: str | None = None
    divergence_penalty: float = -10.0
    nis_target: float = 2.0
    max_cycles: int | None = None
    max_memory_gb: float | None = None
    overrides: Mapping[str, Any] = field(default_factory=dict, hash=False)

    def __post_init__(self) -> None:
        if not isinstance(self.action_mode, str) or self.action_mode not in CENTRAL_ACTION_MODES:
            raise ValueError(f"action_mode={self.action_mode!r}: must be one of {list(CENTRAL_ACTION_MODES)}")
        _reward_mode(self.reward_mode, "reward_mode")  # built-in, registered or a plugin's
        object.__setattr__(self, "obs_history", check_obs_history(self.obs_history))
        if not _is_int(self.num_envs) or self.num_envs < 1:
            raise ValueError(f"num_envs={self.num_envs!r}: must be an integer >= 1")
        object.__setattr__(self, "num_envs", int(self.num_envs))
        object.__setattr__(
            self, "divergence_penalty", _real_arg("divergence_penalty", self.divergence_penalty)
        )
        tgt = _real_arg("nis_target", self.nis_target)
        if tgt < 0:
            raise ValueError(f"nis_target={self.nis_target!r}: must be finite and >= 0")
        object.__setattr__(self, "nis_target", tgt)
        if self.max_cycles is not None and (not _is_int(self.max_cycles) or self.max_cycles < 1):
            raise ValueError(f"max_cycles={self.max_cycles!r}: must be an integer >= 1 or None")
        m = self.max_memory_gb
        if m is not None and (isinstance(m, bool | np.bool_) or not isinstance(m, numbers.Real) or not m > 0):
            raise ValueError(f"max_memory_gb={m!r}: must be a number > 0 (GiB) or None")
        if not isinstance(self.overrides, Mapping) or not all(isinstance(k, str) for k in self.overrides):
            raise ValueError(
                f"overrides={self.overrides!r}: must be a mapping of get_scenario keys to values"
            )
        object.__setattr__(self, "overrides", dict(self.overrides))
        # the scenario, randomize, split and the overrides: checked by building the config
        # (an attribute, not a field: the fields are what the spec is made of)
        object.__setattr__(
            self, "_cfg", make_config(self.scenario, self.randomize, self.split, **self.overrides)
        )

    @property
    def cfg(self) -> ScenarioConfig:
        """The ``ScenarioConfig`` the spec describes (built, and so checked, with the spec)."""
        cfg: ScenarioConfig = self.__dict__["_cfg"]
        return cfg

    def __repr__(self) -> str:
        # a ScenarioConfig is hundreds of characters: its name says which
        parts = []
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            shown = f"<ScenarioConfig {v.name!r}>" if isinstance(v, ScenarioConfig) else repr(v)
            parts.append(f"{f.name}={shown}")
        return f"TuningSpec({', '.join(parts)})"

    @property
    def core_action_mode(self) -> str:
        """The core's action mode: ``"joint-cell"`` is ``"cell"`` with one cell for every agent."""
        return "cell" if self.action_mode == "joint-cell" else self.action_mode


#: the spec's fields a keyword constructor takes, and their defaults
_KEYWORDS = {f.name: f.default for f in dataclasses.fields(TuningSpec) if f.name != "overrides"}


def spec_of(tuning_spec: TuningSpec | None, overrides: Mapping[str, Any], **keywords: Any) -> TuningSpec:
    """The spec of a keyword constructor: ``tuning_spec`` when given (then every keyword must be
    left at its default and ``overrides`` empty: one description, not two), else a
    :class:`TuningSpec` of ``keywords`` and ``overrides``."""
    if tuning_spec is None:
        return TuningSpec(**keywords, overrides=overrides)
    if not isinstance(tuning_spec, TuningSpec):
        raise ValueError(f"tuning_spec={tuning_spec!r}: must be a TuningSpec or None")
    given = [k for k, v in keywords.items() if not _is_default(v, _KEYWORDS[k])] + sorted(overrides)
    if given:
        raise ValueError(
            f"tuning_spec given with {given}: pass the spec or the keywords, not both "
            "(dataclasses.replace(spec, ...) makes a variant)"
        )
    return tuning_spec


def _is_default(value: Any, default: Any) -> bool:
    """Whether a keyword was left at its default (plain values only: an array's == is no bool)."""
    if value is default or isinstance(value, bool | np.bool_) or isinstance(default, bool):
        return value is default
    if isinstance(value, str) and isinstance(default, str):
        return value == default
    if isinstance(value, numbers.Real) and isinstance(default, numbers.Real):
        return bool(value == default)
    return False
