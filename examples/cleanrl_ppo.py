"""CleanRL-style single-file PPO on the native vector env (centralised: one policy sets every
agent's move), no RL library but torch.

The env is ``gymnasium.make_vec(..., vectorization_mode="vector_entry_point")`` with
``autoreset_mode=SAME_STEP``: a sub-env that ends is reset in the same step and its last
observation is in ``infos["final_obs"]``, so a time-limit truncation is bootstrapped with
V(final_obs) (CleanRL's default loop treats it as a termination). The action space is
``MultiDiscrete([5] * A)`` per sub-env: one categorical head per agent.

    python examples/cleanrl_ppo.py    # 30 iterations, 30720 env steps (184k agent-decisions), ~15 s
    MAS_RUKF_EXAMPLES_QUICK=1 python examples/cleanrl_ppo.py   # smoke run (CI)
"""

from __future__ import annotations

import os
import time

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode
from torch import nn
from torch.distributions import Categorical

import mas_rukf_env as mre

QUICK = bool(os.environ.get("MAS_RUKF_EXAMPLES_QUICK"))
NUM_ENVS = 8
NUM_STEPS = 32 if QUICK else 128
ITERATIONS = 2 if QUICK else 30
HORIZON = 2.0 if QUICK else 10.0  # seconds per episode (20 or 100 decisions)
GAMMA, LAM, CLIP, EPOCHS, MINIBATCHES, LR = 0.99, 0.95, 0.2, 4, 4, 3e-4


def layer(n_in: int, n_out: int, std: float = 2**0.5) -> nn.Linear:
    lin = nn.Linear(n_in, n_out)
    nn.init.orthogonal_(lin.weight, std)
    nn.init.zeros_(lin.bias)
    return lin


class Agent(nn.Module):
    def __init__(self, obs_dim: int, nvec: np.ndarray) -> None:
        super().__init__()
        self.nvec = [int(n) for n in nvec]
        self.critic = nn.Sequential(
            layer(obs_dim, 64), nn.Tanh(), layer(64, 64), nn.Tanh(), layer(64, 1, 1.0)
        )
        self.actor = nn.Sequential(
            layer(obs_dim, 64), nn.Tanh(), layer(64, 64), nn.Tanh(), layer(64, sum(self.nvec), 0.01)
        )

    def value(self, x: torch.Tensor) -> torch.Tensor:
        return self.critic(x).squeeze(-1)

    def act(self, x: torch.Tensor, action: torch.Tensor | None = None):  # type: ignore[no-untyped-def]
        dists = [Categorical(logits=lg) for lg in torch.split(self.actor(x), self.nvec, dim=-1)]
        if action is None:
            action = torch.stack([d.sample() for d in dists], dim=-1)
        logp = torch.stack([d.log_prob(a) for d, a in zip(dists, action.unbind(-1))], dim=-1).sum(-1)
        ent = torch.stack([d.entropy() for d in dists], dim=-1).sum(-1)
        return action, logp, ent, self.value(x)


def main() -> None:
    torch.manual_seed(0)
    torch.set_num_threads(1)
    envs = gym.make_vec(
        mre.ENV_ID,
        num_envs=NUM_ENVS,
        vectorization_mode="vector_entry_point",
        autoreset_mode=AutoresetMode.SAME_STEP,
        action_mode="move",
        plant__horizon=HORIZON,
    )
    obs_dim = envs.single_observation_space.shape[0]
    agent = Agent(obs_dim, envs.single_action_space.nvec)
    opt = torch.optim.Adam(agent.parameters(), lr=LR, eps=1e-5)
    n_agents = len(envs.single_action_space.nvec)
    print(f"{NUM_ENVS} scenario copies x {n_agents} agents, observation {obs_dim}, {ITERATIONS} iterations")

    obs_b = torch.zeros((NUM_STEPS, NUM_ENVS, obs_dim))
    act_b = torch.zeros((NUM_STEPS, NUM_ENVS, n_agents), dtype=torch.long)
    logp_b, rew_b, done_b, val_b = (torch.zeros((NUM_STEPS, NUM_ENVS)) for _ in range(4))
    obs_np, _ = envs.reset(seed=0)
    obs = torch.as_tensor(obs_np)
    returns, rmses, running = [], [], np.zeros(NUM_ENVS)
    t0 = time.perf_counter()
    for it in range(ITERATIONS):
        for step in range(NUM_STEPS):
            obs_b[step] = obs
            with torch.no_grad():
                action, logp, _, value = agent.act(obs)
            obs_np, reward, term, trunc, infos = envs.step(action.numpy())
            reward = torch.as_tensor(reward, dtype=torch.float32)
            running += reward.numpy()
            if trunc.any():  # bootstrap a time limit with the value of the last observation
                final = torch.as_tensor(infos["final_obs"][trunc])
                with torch.no_grad():
                    reward[torch.as_tensor(trunc)] += GAMMA * agent.value(final)
            for k in np.flatnonzero(term | trunc):
                returns.append(running[k])
                rmses.append(float(infos["final_info"]["rmse"][k].mean()))
                running[k] = 0.0
            act_b[step], logp_b[step], val_b[step], rew_b[step] = action, logp, value, reward
            done_b[step] = torch.as_tensor(term | trunc, dtype=torch.float32)
            obs = torch.as_tensor(obs_np)
        with torch.no_grad():  # GAE
            next_value = agent.value(obs)
            adv = torch.zeros_like(rew_b)
            last = torch.zeros(NUM_ENVS)
            for t in reversed(range(NUM_STEPS)):
                nv = next_value if t == NUM_STEPS - 1 else val_b[t + 1]
                nonterminal = 1.0 - done_b[t]
                delta = rew_b[t] + GAMMA * nv * nonterminal - val_b[t]
                last = delta + GAMMA * LAM * nonterminal * last
                adv[t] = last
            ret = adv + val_b
        b_obs, b_act = obs_b.reshape(-1, obs_dim), act_b.reshape(-1, n_agents)
        b_logp, b_adv, b_ret = logp_b.reshape(-1), adv.reshape(-1), ret.reshape(-1)
        idx = np.arange(b_obs.shape[0])
        mb = b_obs.shape[0] // MINIBATCHES
        for _ in range(EPOCHS):
            np.random.default_rng(it).shuffle(idx)
            for s in range(0, len(idx), mb):
                j = torch.as_tensor(idx[s : s + mb])
                _, logp, ent, value = agent.act(b_obs[j], b_act[j])
                ratio = (logp - b_logp[j]).exp()
                a = (b_adv[j] - b_adv[j].mean()) / (b_adv[j].std() + 1e-8)
                pg = torch.max(-a * ratio, -a * ratio.clamp(1 - CLIP, 1 + CLIP)).mean()
                loss = pg + 0.5 * ((value - b_ret[j]) ** 2).mean() - 0.01 * ent.mean()
                opt.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(agent.parameters(), 0.5)
                opt.step()
        steps = (it + 1) * NUM_STEPS * NUM_ENVS
        recent = f"{np.mean(returns[-16:]):.2f}" if returns else "-"
        print(f"iteration {it + 1}: {steps} env steps, {steps / (time.perf_counter() - t0):.0f} steps/s, "
              f"mean episode return {recent}")  # fmt: skip
    envs.close()
    rm = f"{np.mean(rmses[-16:]):.3f} m" if rmses else "-"
    print(f"trained: CleanRL-style PPO, {len(returns)} episodes, true RMSE of the last episodes {rm}")


if __name__ == "__main__":
    main()
