"""Stable-Baselines3 PPO with one shared policy over every (scenario copy, agent) pair.

``make_sb3_env(num_envs=N)`` runs N scenario copies of A agents: ``venv.num_envs == N * A`` SB3
sub-envs (48 for N = 8 on the 6-agent presets), and one ``venv.step`` is N * A timesteps. It is
wrapped in ``VecMonitor``, so SB3 logs ``rollout/ep_rew_mean``. Callbacks that count calls of
``venv.step`` (``EvalCallback(eval_freq=...)``, ``CheckpointCallback(save_freq=...)``) need the
conversion ``max(1, every_timesteps // venv.num_envs)``, or they fire N * A times too rarely.

    python examples/sb3_ppo.py
    MAS_RUKF_EXAMPLES_QUICK=1 python examples/sb3_ppo.py   # smoke run (CI)
"""

from __future__ import annotations

import os
import tempfile

import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import EvalCallback

from mas_rukf_env.envs.sb3 import make_sb3_env

QUICK = bool(os.environ.get("MAS_RUKF_EXAMPLES_QUICK"))
HORIZON = 2.0 if QUICK else 10.0  # seconds per episode
TIMESTEPS = 4_800 if QUICK else 100_000
EVAL_EVERY = 2_400 if QUICK else 20_000  # timesteps (agent-decisions) between evaluations

torch.set_num_threads(1)
venv = make_sb3_env(
    "default/uncertain-dynamics", num_envs=8, action_mode="move", seed=0, plant__horizon=HORIZON
)
eval_env = make_sb3_env("default/uncertain-dynamics", num_envs=1, seed=10_000, plant__horizon=HORIZON)
print(
    f"{venv.num_scenarios} scenario copies x {venv.n_agents} agents = {venv.num_envs} SB3 sub-envs; "
    f"one venv.step = {venv.num_envs} timesteps"
)
eval_freq = max(1, EVAL_EVERY // venv.num_envs)  # EvalCallback counts calls of venv.step
with tempfile.TemporaryDirectory() as logs:
    cb = EvalCallback(eval_env, eval_freq=eval_freq, n_eval_episodes=1, log_path=logs, verbose=0)
    model = PPO("MlpPolicy", venv, n_steps=50, batch_size=400, seed=0, verbose=0)
    model.learn(total_timesteps=TIMESTEPS, callback=cb)
ep_rew = sum(e["r"] for e in model.ep_info_buffer) / max(len(model.ep_info_buffer), 1)
print(
    f"trained: {model.num_timesteps} timesteps, {len(cb.evaluations_timesteps)} evaluations "
    f"(every {eval_freq} vector steps = {eval_freq * venv.num_envs} timesteps), "
    f"rollout/ep_rew_mean {ep_rew:.2f}, last evaluation return {cb.last_mean_reward:.2f}"
)
