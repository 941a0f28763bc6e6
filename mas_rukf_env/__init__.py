"""mas-rukf-env: RL environments for tuning UKF noise covariances in a consensus-tracking MAS.

Public API::

    import mas_rukf_env as mre
    mre.list_scenarios()
    cfg = mre.get_scenario("default/uncertain-dynamics", tuning__period=10)
    res = mre.simulate(cfg, estimator="rukf", seed=0)
"""

from __future__ import annotations

from .config import (
    AUKFConfig,
    ControllerConfig,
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
from .scenarios import get_scenario, list_scenarios, register_scenario
from .simulate import SimResult, simulate

__version__ = "0.1.0"

__all__ = [
    "AUKFConfig",
    "ControllerConfig",
    "FaultConfig",
    "FilterConfig",
    "GraphConfig",
    "GridConfig",
    "MeasurementConfig",
    "PlantConfig",
    "RandomizationConfig",
    "ScenarioConfig",
    "SimResult",
    "TuningConfig",
    "__version__",
    "get_scenario",
    "list_scenarios",
    "register_scenario",
    "simulate",
]
