"""Example plugin of mas-rukf-env: a tuner and a reward mode, registered by entry points
(``pyproject.toml``), found by name once the distribution is installed.

``r-step``: per agent and period, one step up the R axis of the grid when the output filter's
mean NIS is above ``high`` (innovations larger than the filter expects), one step down when it is
below ``low``, else stay. ``nis-log``: the reward -|log(NIS / m)| of the output filter (0 at the
consistent NIS = m, the measurement dimension), 0 for an agent without a measurement.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["RStepTuner", "nis_log_reward"]

# the moves of action_mode="move" (mas_rukf_env.core.grid.MOVES): +q, -q, -r, +r, stay
R_DOWN, R_UP, STAY = 2, 3, 4
OUT = 2  # the output filter's index in a PeriodOutput's (B, A, 3) arrays (mas_rukf_env.core.layout.OUT)


class RStepTuner:
    """Step R up when the mean NIS is above ``high``, down when below ``low``."""

    action_mode = "move"  # the env's action mode this tuner needs (read by the registry)

    def __init__(self, low: float = 1.0, high: float = 3.0) -> None:
        self.low, self.high = float(low), float(high)

    def reset(self, env: Any) -> None:
        self.agents = list(env.possible_agents)

    def act(self, observations: dict[str, Any], infos: dict[str, dict[str, Any]]) -> dict[str, int]:
        out = {}
        for agent in observations:
            info = infos.get(agent, {})
            nis = float(info.get("nis", 2.0))
            if info.get("period", 0) == 0:
                out[agent] = STAY
            elif nis > self.high:
                out[agent] = R_UP
            elif nis < self.low:
                out[agent] = R_DOWN
            else:
                out[agent] = STAY
        return out


def nis_log_reward(out: Any, cfg: Any, adv: np.ndarray, m: float = 2.0) -> np.ndarray:
    """-|log(NIS_out / m)| per scenario and agent, ``(B, A)``; 0 without a measurement."""
    nis = np.maximum(np.asarray(out.nis)[..., OUT], 1e-12)
    return np.where(np.asarray(out.n_meas) > 0, -np.abs(np.log(nis / m)), 0.0)
