"""Environment front ends, all thin adapters over :class:`~mas_rukf_env.envs.base.TuningCore`,
each built from one :class:`~mas_rukf_env.envs.spec.TuningSpec` (its keyword constructor makes it).

* :class:`MasRukfParallelEnv` (PettingZoo ``ParallelEnv``), :func:`parallel_env`, :func:`env`,
  :func:`raw_env` (AEC).
* :class:`CovarianceTuningEnv` (Gymnasium, centralised), ``"mas_rukf_env/CovarianceTuning-v0"``.
* :class:`CovarianceTuningVectorEnv` (native Gymnasium ``VectorEnv``).
* :class:`~mas_rukf_env.envs.sb3.SB3ParameterSharingVecEnv`, :func:`~mas_rukf_env.envs.sb3.make_sb3_env`
  (Stable-Baselines3, the ``[rl]`` extra): attributes of this package loaded on first use (they
  import torch), so not in ``__all__``; or import them from :mod:`mas_rukf_env.envs.sb3`.
"""

from __future__ import annotations

from typing import Any

from .base import (
    ACTION_MODES,
    OBS_DIM,
    OBS_FEATURES,
    OBS_HIGH,
    OBS_LOW,
    REWARD_MODES,
    TuningCore,
    make_config,
)
from .gym_env import CovarianceTuningEnv
from .parallel import MasRukfParallelEnv, env, parallel_env, raw_env
from .spec import TuningSpec
from .vector import CovarianceTuningVectorEnv

__all__ = [
    "ACTION_MODES",
    "OBS_DIM",
    "OBS_FEATURES",
    "OBS_HIGH",
    "OBS_LOW",
    "REWARD_MODES",
    "CovarianceTuningEnv",
    "CovarianceTuningVectorEnv",
    "MasRukfParallelEnv",
    "TuningCore",
    "TuningSpec",
    "env",
    "make_config",
    "parallel_env",
    "raw_env",
]


def __getattr__(name: str) -> Any:
    if name in ("SB3ParameterSharingVecEnv", "make_sb3_env"):
        from . import sb3

        return getattr(sb3, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
