"""The tuner interface shared by the built-in policies."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

__all__ = ["Tuner", "core_of", "require_action_mode"]


@runtime_checkable
class Tuner(Protocol):
    """A policy over :class:`mas_rukf_env.envs.parallel.MasRukfParallelEnv`."""

    def reset(self, env: Any) -> None:
        """Called once after ``env.reset()``, before the first ``act``."""

    def act(self, observations: dict[str, Any], infos: dict[str, dict[str, Any]]) -> dict[str, Any]:
        """Actions for the live agents, given the last observations and infos."""
        ...


def core_of(env: Any) -> Any:
    """The :class:`~mas_rukf_env.envs.base.TuningCore` behind a ParallelEnv (privileged access)."""
    for name in ("core", "_core"):
        c = getattr(getattr(env, "unwrapped", env), name, None)
        if c is not None:
            return c
    raise ValueError(f"env={env!r}: not a mas_rukf_env environment (no TuningCore)")


def require_action_mode(env: Any, modes: tuple[str, ...], who: str) -> str:
    mode = core_of(env).action_mode
    if mode not in modes:
        raise ValueError(f"{who} needs action_mode in {list(modes)}, the env has action_mode={mode!r}")
    return mode
