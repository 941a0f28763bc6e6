"""Versioned PettingZoo module (``from mas_rukf_env import mas_rukf_v0``), as ``simple_spread_v3``.

``mas_rukf_v0.parallel_env(...)``, ``mas_rukf_v0.env(...)`` (AEC with order enforcing),
``mas_rukf_v0.raw_env(...)``; arguments as :class:`mas_rukf_env.envs.parallel.MasRukfParallelEnv`.
"""

from __future__ import annotations

from .envs.parallel import MasRukfParallelEnv, env, parallel_env, raw_env

__all__ = ["MasRukfParallelEnv", "env", "parallel_env", "raw_env"]
