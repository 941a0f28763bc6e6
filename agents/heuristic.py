"""A NIS-band heuristic tuner with a covariance-matched R.

Per agent and period, from the output filter's statistics in the env infos:

* Q: one step up when the mean NIS exceeds ``high * m`` (innovations larger than the filter
  expects: it trusts its model too much), one step down when it is below ``low * m``.
* R: otherwise, one step toward the cell nearest the covariance-matching estimate
  ``r_hat = (mean eps'eps + tr(H P+ H')) / tr(R_shape)`` from post-fit residuals eps.

m is the measurement dimension (2). Needs ``action_mode="move"``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .base import core_of, require_action_mode

__all__ = ["NisBandTuner"]

UP, DOWN, LEFT, RIGHT, STAY = 0, 1, 2, 3, 4


class NisBandTuner:
    """Raise Q when mean NIS > high*m, lower it when < low*m, else move R toward r_hat."""

    def __init__(self, low: float = 0.5, high: float = 1.5, m: int = 2) -> None:
        if not (0 <= low < high):
            raise ValueError(f"low={low!r}, high={high!r}: need 0 <= low < high")
        self.low, self.high, self.m = float(low), float(high), int(m)

    def reset(self, env: Any) -> None:
        require_action_mode(env, ("move",), "NisBandTuner")
        core = core_of(env)
        self.log_r = np.log10(np.asarray(core.cfg.grid.r_values))
        self.tr_shape = float(np.trace(np.asarray(core.cfg.grid.R_shape)))
        self.C, self.D = core.grid_shape

    def act(self, observations: dict[str, Any], infos: dict[str, dict[str, Any]]) -> dict[str, Any]:
        actions = {}
        for agent in observations:
            info = infos[agent]
            if info.get("period", 0) == 0:
                actions[agent] = STAY
                continue
            nis = float(info["nis"])
            i, j = (int(v) for v in info["cell"])
            if nis > self.high * self.m and i < self.C - 1:
                actions[agent] = UP
            elif nis < self.low * self.m and i > 0:
                actions[agent] = DOWN
            else:
                r_hat = (float(info["postfit"]) + float(info["hph"])) / self.tr_shape
                target = int(np.argmin(np.abs(self.log_r - np.log10(max(r_hat, 1e-300)))))
                actions[agent] = RIGHT if target > j else (LEFT if target < j else STAY)
        return actions
