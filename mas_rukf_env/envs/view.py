"""What a tuner could deploy, and nothing more: the view the benchmark hands a tuner.

A tuner drives a :class:`~mas_rukf_env.envs.parallel.MasRukfParallelEnv` through ``reset(env)``
and ``act(observations, infos)``. The env itself exposes the simulator (``env.core.state``: the
true noise factors, the true states) and the infos carry the true error (``rmse``,
``tracking_error``): a tuner that reads them would score what no deployed filter could. So
:func:`~mas_rukf_env.policy_runner.run_policy` with ``view=True`` (what ``mas-rukf benchmark``
runs) hands the tuner

* :class:`TunerView` instead of the env: the agents, the spaces, and a :class:`DeployableCore`
  with the scenario's design (its config: grid, tuning period, nominal models, randomisation
  ranges; never an episode's draws), the action mode, the observation history, the grid shape;
* the infos less :data:`PRIVILEGED_INFO_KEYS` (:func:`deployable_infos`).

Anything else raises :class:`PeekError` naming what was asked for. A tuner that needs the truth
(an oracle, a ceiling) declares ``privileged = True`` (or is registered with a ``privileged``
family) and is listed with the ceilings, never with the deployable tuners.

This stops a tuner from reading the truth by accident or by a plain attribute; it is no sandbox
(Python code in the same process can always find the env through the interpreter), which is why
the leaderboard also says where each row came from.
"""

from __future__ import annotations

from typing import Any

from ..errors import TunerError

__all__ = [
    "PRIVILEGED_INFO_KEYS",
    "DeployableCore",
    "PeekError",
    "TunerView",
    "deployable_infos",
    "is_privileged",
]

PRIVILEGED_INFO_KEYS = ("rmse", "tracking_error")
"""Per-agent info keys that are functions of the true state (the rest are computed from the
filters' innovations, the estimates, the actions and the clock)."""


class PeekError(AttributeError, TunerError):
    """A tuner asked the view for something a deployed tuner could not know."""


def _peek(who: str, name: str) -> PeekError:
    return PeekError(
        f"{who}.{name}: not deployable (the benchmark's tuners see the spaces, the agents, the "
        "scenario's design and the deployable infos; a tuner that needs the simulator's truth "
        "declares privileged = True and is ranked with the ceilings)"
    )


class DeployableCore:
    """The part of :class:`~mas_rukf_env.envs.base.TuningCore` a deployed tuner could know."""

    __slots__ = ("action_mode", "cfg", "grid_shape", "n_agents", "obs_history")

    def __init__(self, core: Any) -> None:
        self.cfg = core.cfg
        self.action_mode = core.action_mode
        self.obs_history = core.obs_history
        self.grid_shape = tuple(core.grid_shape)
        self.n_agents = int(core.n_agents)

    def __getattr__(self, name: str) -> Any:
        raise _peek("core", name)


class TunerView:
    """A ParallelEnv as a deployable tuner sees it (module docstring)."""

    __slots__ = ("_env", "core")

    def __init__(self, env: Any) -> None:
        object.__setattr__(self, "_env", env)
        object.__setattr__(self, "core", DeployableCore(env.core))

    @property
    def possible_agents(self) -> list[str]:
        return list(self._env.possible_agents)

    @property
    def agents(self) -> list[str]:
        return list(self._env.agents)

    @property
    def unwrapped(self) -> TunerView:
        return self

    def action_space(self, agent: str) -> Any:
        return self._env.action_space(agent)

    def observation_space(self, agent: str) -> Any:
        return self._env.observation_space(agent)

    def __getattr__(self, name: str) -> Any:
        raise _peek("env", name)

    def __setattr__(self, name: str, value: Any) -> None:
        raise _peek("env", name)


def deployable_infos(infos: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """``infos`` less :data:`PRIVILEGED_INFO_KEYS` (new dicts: the env's stay whole)."""
    return {a: {k: v for k, v in d.items() if k not in PRIVILEGED_INFO_KEYS} for a, d in infos.items()}


def is_privileged(tuner: Any) -> bool:
    """Whether ``tuner`` declares that it reads the simulator's truth (``privileged = True``)."""
    return bool(getattr(tuner, "privileged", False))
