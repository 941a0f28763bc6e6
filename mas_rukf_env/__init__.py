"""mas-rukf-env: RL environments for tuning UKF noise covariances in a consensus-tracking MAS.

Public API::

    import mas_rukf_env as mre
    mre.list_scenarios()
    cfg = mre.get_scenario("default/uncertain-dynamics", tuning__period=10)
    res = mre.simulate(cfg, estimator="rukf", seed=0)
    mre.resolve("fixed:1,2")                  # what a name is: compiled estimator or tuner
    par = mre.parallel_env(scenario="paper/comm-delay", action_mode="move")   # PettingZoo
    env = gymnasium.make("mas_rukf_env/CovarianceTuning-v0", action_mode="cell")

Subpackages: :mod:`mas_rukf_env.envs` (the environments), :mod:`mas_rukf_env.core` (the compiled
closed loop), :mod:`mas_rukf_env.agents` (built-in tuners), :mod:`mas_rukf_env.train` (the
``mas-rukf`` command line; the repository keeps these two in its top-level ``agents/`` and
``train/`` folders).
"""

from __future__ import annotations

from pathlib import Path as _Path

import gymnasium

from . import _source_tree
from ._version import __version__
from .config import (
    AUKFConfig,
    ControllerConfig,
    EventsConfig,
    FaultConfig,
    FilterConfig,
    GraphConfig,
    GridConfig,
    MeasurementConfig,
    PlantConfig,
    RandomizationConfig,
    ScenarioConfig,
    TuningConfig,
)
from .core._jit import cache_info
from .envs.parallel import env, parallel_env, raw_env
from .envs.spec import TuningSpec
from .errors import UnknownArgumentError
from .resolver import Resolved, resolve
from .reward_modes import register_reward_mode
from .scenarios import get_scenario, list_scenarios, register_scenario
from .simulate import SimResult, simulate, simulate_many
from .tuners import register_tuner

_source_tree.install(_Path(__file__).resolve().parent)  # mas_rukf_env.agents/.train in a checkout

ENV_ID = "mas_rukf_env/CovarianceTuning-v0"
if ENV_ID not in gymnasium.registry:
    gymnasium.register(
        ENV_ID,
        entry_point="mas_rukf_env.envs.gym_env:CovarianceTuningEnv",
        vector_entry_point="mas_rukf_env.envs.vector:CovarianceTuningVectorEnv",
        max_episode_steps=None,  # the environment truncates itself at the horizon
    )

__all__ = [
    "ENV_ID",
    "AUKFConfig",
    "ControllerConfig",
    "EventsConfig",
    "FaultConfig",
    "FilterConfig",
    "GraphConfig",
    "GridConfig",
    "MeasurementConfig",
    "PlantConfig",
    "RandomizationConfig",
    "Resolved",
    "ScenarioConfig",
    "SimResult",
    "TuningConfig",
    "TuningSpec",
    "UnknownArgumentError",
    "__version__",
    "cache_info",
    "env",
    "get_scenario",
    "list_scenarios",
    "parallel_env",
    "raw_env",
    "register_reward_mode",
    "register_scenario",
    "register_tuner",
    "resolve",
    "simulate",
    "simulate_many",
]
