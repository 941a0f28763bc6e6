"""The reward-mode registry: every ``reward_mode`` an environment takes, in one table.

The built-in modes (:data:`BUILTIN`: ``energy``, ``nll``, ``innovation``, ``nis``, ``error``)
are compiled (:func:`mas_rukf_env.core.rewards.period_rewards`, one pass per period with the
probe advantage and the divergence penalty). A mode from outside the package is a Python
function of the period's outputs::

    def my_reward(out, cfg, adv):  # -> (B, A) array, one reward per scenario and agent
        ...

with ``out`` the period's :class:`~mas_rukf_env.core.sim.PeriodOutput` (``(B, A, 3)`` arrays
over the three filters, indexed by :data:`mas_rukf_env.core.layout.NOM`, ``OUT`` (the output
filter) and ``PROBE``: ``energy``, ``nis``, ``nll``, ``logdet``; ``(B, A)``: ``n_meas``,
``rmse`` (privileged: the true error); ``(B,)``: ``diverged``, ``steps``), ``cfg`` the
:class:`~mas_rukf_env.config.ScenarioConfig` and ``adv`` the ``(B, A)`` probe advantage of
``cfg.tuning.reward`` (:func:`mas_rukf_env.core.rewards.probe_advantage`). The env then does
what it does for a built-in mode: NaN becomes ``+REWARD_CLIP``, the rewards are clipped to
``+-REWARD_CLIP`` and every agent of a scenario that diverged in the period gets the divergence
penalty. Observation feature 9 stays the compiled ``energy`` reward.

A Python mode costs one Python call per environment step besides the compiled pass (which
still runs, for the probe advantage and feature 9): measured on a busy 2-vCPU machine, 20-40 us
per step for a numpy one-liner (:func:`python_rewards`, its clipping included; the compiled
pass of a built-in mode: 8 us), a few per cent of a batch-of-one env step (about 1 ms), less per
scenario on a vector env. ``simulate()`` has no reward modes, so its compiled episode is
unaffected.

Two ways in, looked up after the built-in modes:

* :func:`register_reward_mode` (``mas_rukf_env.register_reward_mode``), in this process;
* the entry points of the group ``mas_rukf_env.reward_modes`` of the installed distributions,
  each the reward function itself, imported the first time its name is asked for.

``mas-rukf train`` checks ``--reward-mode`` against the built-in modes only; a registered mode
works in every environment (``parallel_env``, ``gymnasium.make``, the vector and SB3 envs).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import _plugins
from .core.rewards import PRIVILEGED_REWARD_MODES, REWARD_CLIP, REWARD_MODES

__all__ = [
    "BUILTIN",
    "GROUP",
    "RewardMode",
    "python_rewards",
    "register_reward_mode",
    "reward_mode",
    "reward_mode_names",
]

GROUP = "mas_rukf_env.reward_modes"

_DESCRIPTIONS = {
    "energy": "-log of the output filter's mean innovation energy per measurement (the default)",
    "nll": "-the output filter's mean innovation negative log-likelihood",
    "innovation": "the probe advantage of cfg.tuning.reward (negated under the safe wiring)",
    "nis": "-|NIS - nis_target| of the output filter",
    "error": "-the true position RMSE (privileged: for ceilings, not for deployment)",
}


@dataclass(frozen=True)
class RewardMode:
    """One reward mode: ``fn`` is ``None`` for a compiled built-in mode, else the Python
    function ``fn(out, cfg, adv) -> (B, A)`` (module docstring)."""

    name: str
    fn: Callable[..., Any] | None
    privileged: bool = False
    description: str = ""
    source: str = "register_reward_mode"


BUILTIN: dict[str, RewardMode] = {
    m: RewardMode(m, None, m in PRIVILEGED_REWARD_MODES, _DESCRIPTIONS.get(m, ""), "built-in")
    for m in REWARD_MODES
}
_REGISTERED: dict[str, RewardMode] = {}


def register_reward_mode(
    name: str,
    fn: Callable[..., Any],
    *,
    privileged: bool = False,
    description: str = "",
    replace: bool = False,
) -> RewardMode:
    """Make ``fn(out, cfg, adv) -> (B, A)`` the reward mode ``name`` of every environment
    (``parallel_env(reward_mode=name)``, ``gymnasium.make(ENV_ID, reward_mode=name)``, ...).

    ``privileged``: the reward reads the true state (``out.rmse``), as ``"error"`` does. A
    built-in name or one already registered (unless ``replace``) is a ``ValueError``.
    Registration lasts for this process; an entry point of the group ``mas_rukf_env.reward_modes``
    reaches every process.
    """
    return _plugins.register(
        "reward mode",
        name,
        fn,
        lambda n: n in BUILTIN,
        "mode",
        _REGISTERED,
        replace,
        lambda n: RewardMode(n, fn, bool(privileged), str(description), "register_reward_mode"),
    )


def _find(name: Any) -> RewardMode | None:
    return _plugins.find_entry(
        name,
        BUILTIN,
        _REGISTERED,
        GROUP,
        "a function fn(out, cfg, adv) -> (B, A) rewards",
        lambda fn, source: RewardMode(
            name, fn, bool(getattr(fn, "privileged", False)), fn.__doc__ or "", source
        ),
    )


def reward_mode_names(plugins: bool = True) -> tuple[str, ...]:
    """The built-in modes, the registered ones and the entry points' (``plugins``; not imported)."""
    return tuple(_plugins.registry_names(BUILTIN, _REGISTERED, GROUP, plugins))


def reward_mode(name: Any, arg: str = "reward_mode") -> RewardMode:
    """The :class:`RewardMode` of ``name``; a ``ValueError`` naming ``arg`` and listing the
    modes when there is none."""
    entry = _find(name)
    if entry is None:
        raise ValueError(f"{arg}={name!r}: must be one of {list(reward_mode_names())}")
    return entry


def python_rewards(mode: RewardMode, out: Any, cfg: Any, adv: np.ndarray, penalty: float) -> np.ndarray:
    """The ``(B, A)`` rewards of the Python mode ``mode`` for one period: ``mode.fn(out, cfg,
    adv)``, NaN as ``+REWARD_CLIP``, clipped to ``+-REWARD_CLIP``, ``penalty`` for every agent of
    a scenario that diverged (the built-in modes' rules)."""
    assert mode.fn is not None
    B, A = out.n_meas.shape
    fn = mode.fn
    r = _plugins.call(
        "reward mode", mode.name, mode.source, lambda: np.asarray(fn(out, cfg, adv), dtype=np.float64)
    )
    if r.shape != (B, A):
        try:
            r = np.broadcast_to(r, (B, A))
        except ValueError:
            raise ValueError(
                f"reward mode {mode.name!r} ({mode.source}): returned shape {r.shape}, expected {(B, A)} "
                "(scenarios, agents)"
            ) from None
    r = np.nan_to_num(r, nan=REWARD_CLIP, posinf=REWARD_CLIP, neginf=-REWARD_CLIP)
    r = np.minimum(np.maximum(r, -REWARD_CLIP), REWARD_CLIP)
    return np.where(np.asarray(out.diverged, dtype=bool)[:, None], float(penalty), r)
