"""Add a tuner without editing the core: any object with reset(env) and act(observations, infos).

This one ("NIS hysteresis") moves R, not Q: larger R when the output filter's NIS is high.
It runs through simulate() like the built-in tuners, and through the PettingZoo env directly.
"""

from __future__ import annotations

import os
from typing import Any

import mas_rukf_env as mre

QUICK = bool(os.environ.get("MAS_RUKF_EXAMPLES_QUICK"))
UP, DOWN, LEFT, RIGHT, STAY = range(5)


class NisHysteresisTuner:
    def __init__(self, high: float = 4.0, low: float = 1.0) -> None:
        self.high, self.low = high, low

    def reset(self, env: Any) -> None:
        self.agents = list(env.possible_agents)

    def act(self, observations: dict[str, Any], infos: dict[str, dict[str, Any]]) -> dict[str, int]:
        out = {}
        for agent in observations:
            nis = infos[agent]["nis"]
            if infos[agent]["period"] == 0:
                out[agent] = UP  # start by trusting the model less
            elif nis > self.high:
                out[agent] = UP
            elif nis < self.low:
                out[agent] = RIGHT
            else:
                out[agent] = STAY
        return out


cfg = mre.get_scenario("default/uncertain-dynamics", plant__horizon=5.0 if QUICK else 50.0)
res = mre.simulate(cfg, NisHysteresisTuner(), seed=0)
print(f"NisHysteresisTuner: diverged={res.diverged} final cells={res.cells[-1].tolist()}")

env = mre.parallel_env(scenario=cfg, action_mode="move")
obs, infos = env.reset(seed=0)
tuner = NisHysteresisTuner()
tuner.reset(env)
total = 0.0
while env.agents:
    obs, rewards, terms, truncs, infos = env.step(tuner.act(obs, infos))
    total += sum(rewards.values())
print(f"return over the episode: {total:.2f}")
