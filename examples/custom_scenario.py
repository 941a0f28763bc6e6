"""Add a scenario without editing the core: an 8-agent ring with two leader links.

A scenario is data (a frozen ScenarioConfig). Register it under a name and every front end
(simulate, the PettingZoo and Gymnasium envs, the CLI) can use it.
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np

import mas_rukf_env as mre

QUICK = bool(os.environ.get("MAS_RUKF_EXAMPLES_QUICK"))

n = 8
ring = np.zeros((n, n))
for i in range(n):
    ring[i, (i + 1) % n] = ring[(i + 1) % n, i] = 0.7
leader = np.zeros(n)
leader[[0, n // 2]] = 0.8
angles = np.linspace(0, 2 * np.pi, n, endpoint=False)
x_init = np.stack([2 * np.cos(angles), 2 * np.sin(angles), np.zeros(n), np.zeros(n)], axis=1)

base = mre.get_scenario("default/uncertain-dynamics")
cfg = dataclasses.replace(
    base,
    name="my/ring-8",
    plant=dataclasses.replace(
        base.plant, x_init=x_init, h1=np.full(n, 0.4), h2=np.full(n, -0.3), horizon=5.0 if QUICK else 50.0
    ),
    graph=mre.GraphConfig(adjacency=ring, leader_gains=leader),
)
mre.register_scenario(cfg)

res = mre.simulate("my/ring-8", "rukf", seed=0)
print(f"my/ring-8 rukf: diverged={res.diverged} final AEM_est={res.aem[-1]:.3f} true RMSE={res.rmse[-1]:.3f}")
env = mre.parallel_env(scenario="my/ring-8", action_mode="cell")
obs, infos = env.reset(seed=0)
print(f"{len(env.agents)} agents, observation {env.observation_space('agent_0').shape}")
