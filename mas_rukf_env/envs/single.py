"""What the env front ends share: the spec they hold and the one keyword constructor.

:class:`~mas_rukf_env.envs.gym_env.CovarianceTuningEnv` and
:class:`~mas_rukf_env.envs.parallel.MasRukfParallelEnv` take the same keywords in the same order;
both inherit ``__init__`` and :meth:`~SingleEnv.from_spec` from :class:`SingleEnv` (their first
base), so the keywords are declared once, as a plain typed ``def`` that ``inspect.signature``,
IDEs and mypy read as they read any constructor. What differs between them is their
:meth:`~SingleEnv._build`. The vector env's public keyword order is its own (``num_envs`` first,
``autoreset_mode``): it declares its keywords itself and shares :class:`SpecBuilt` only.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from ..config import ScenarioConfig
from .base import DEFAULT_REWARD_MODE, DEFAULT_SCENARIO, TuningCore
from .render import Renderer, check_render_mode
from .spec import TuningSpec, spec_of

if TYPE_CHECKING:
    from typing_extensions import Self  # typing.Self from Python 3.11

__all__ = ["SingleEnv", "SpecBuilt", "check_single"]


def check_single(spec: TuningSpec, kind: str) -> TuningSpec:
    """``spec`` for a single (batch-of-one) environment ``kind``: ``num_envs`` must be 1."""
    if spec.num_envs != 1:
        raise ValueError(
            f"num_envs={spec.num_envs}: {kind} runs one scenario (num_envs=1); the vector env runs "
            "a batch (CovarianceTuningVectorEnv.from_spec)"
        )
    return spec


class SpecBuilt:
    """An env over a :class:`~mas_rukf_env.envs.base.TuningCore` built from a spec."""

    core: TuningCore

    @property
    def tuning_spec(self) -> TuningSpec:
        """The :class:`~mas_rukf_env.envs.spec.TuningSpec` this env was built from."""
        return self.core.spec


class SingleEnv(SpecBuilt):
    """The keyword constructor, :meth:`from_spec` and rendering of a single (batch-of-one) env.

    The keywords (every one but ``render_mode`` a :class:`~mas_rukf_env.envs.spec.TuningSpec`
    field, ``overrides`` its scenario overrides) make the spec; :meth:`_build` makes the env of it.
    """

    cfg: ScenarioConfig
    render_mode: str | None
    _renderer: Renderer

    def __init__(
        self,
        scenario: str | ScenarioConfig = DEFAULT_SCENARIO,
        action_mode: str = "move",
        reward_mode: str = DEFAULT_REWARD_MODE,
        render_mode: str | None = None,
        randomize: bool | None = None,
        split: str | None = None,
        divergence_penalty: float = -10.0,
        nis_target: float = 2.0,
        max_cycles: int | None = None,
        obs_history: int = 1,
        max_memory_gb: float | None = None,
        tuning_spec: TuningSpec | None = None,
        **overrides: Any,
    ) -> None:
        self.render_mode = check_render_mode(render_mode)
        spec = spec_of(
            tuning_spec, overrides, scenario=scenario, action_mode=action_mode, reward_mode=reward_mode,
            randomize=randomize, split=split, divergence_penalty=divergence_penalty, nis_target=nis_target,
            max_cycles=max_cycles, obs_history=obs_history, max_memory_gb=max_memory_gb,
        )  # fmt: skip
        self._build(spec)
        self._renderer = Renderer(self.render_mode)

    def _build(self, spec: TuningSpec) -> None:
        """Check ``spec`` for this env kind and build the env of it (``self.core`` and the rest)."""
        raise NotImplementedError

    @classmethod
    def from_spec(cls, spec: TuningSpec, render_mode: str | None = None) -> Self:
        """The env of ``spec`` (``spec.num_envs`` must be 1; the parallel env's ``action_mode``
        not ``"joint-cell"``)."""
        return cls(render_mode=render_mode, tuning_spec=spec)

    def render(self) -> np.ndarray | str | None:
        """The frame of ``render_mode``: ``"rgb_array"`` an ``(H, W, 3)`` uint8 array, ``"ansi"``
        a text, ``"human"`` a window (``None`` returned); ``RuntimeError`` before ``reset``."""
        if not self.core.started:
            raise RuntimeError("render() before reset()")
        return self._renderer.render(self.core, 0)

    def close(self) -> None:
        """Close the render window, if any; a second call does nothing."""
        self._renderer.close()
