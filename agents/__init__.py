"""Built-in covariance tuners that drive the environments like any other policy.

Every tuner has ``reset(env)`` and ``act(observations, infos) -> actions`` over the PettingZoo
``ParallelEnv`` (dicts keyed by agent name); ``infos`` are those of the last ``reset``/``step``.

* :class:`TabularQTuner`: the grid Q-learner of Algorithms 1-2 (literal and safe wiring).
* :class:`NisBandTuner`: a NIS-band heuristic with covariance-matched R.
* :class:`FixedCellTuner`, :class:`NearestOracleTuner`, :class:`RandomTuner`: baselines.
* :class:`SB3PolicyTuner`: a trained Stable-Baselines3 model (shared or centralised).

:func:`make_tuner` builds the tuners usable by name (:data:`TUNER_NAMES`: ``"rukf"``,
``"heuristic"``, ``"fixed:i,j"``, ...) with their action modes; every command that takes a tuner
name goes through it.
"""

from .base import Tuner
from .baselines import EventOracleTuner, FixedCellTuner, NearestOracleTuner, RandomTuner, widened_grid_config
from .heuristic import NisBandTuner
from .registry import TUNER_NAMES, make_tuner
from .sb3_policy import SB3PolicyTuner
from .tabular_q import TabularQTuner, load_q_tables, save_q_tables

__all__ = [
    "TUNER_NAMES",
    "EventOracleTuner",
    "FixedCellTuner",
    "NearestOracleTuner",
    "NisBandTuner",
    "RandomTuner",
    "SB3PolicyTuner",
    "TabularQTuner",
    "Tuner",
    "load_q_tables",
    "make_tuner",
    "save_q_tables",
    "widened_grid_config",
]
