"""RLlib PPO (new API stack) on the PettingZoo ParallelEnv with one shared policy.

Runs in its own environment, because ``ray[rllib]`` pins gymnasium 1.2.2::

    python3 -m venv .venv-rllib
    .venv-rllib/bin/pip install torch==2.13.0 "ray[rllib]" -e .
    .venv-rllib/bin/python examples/rllib/train_rllib_ppo.py --iterations 2

(``examples/rllib/check.sh`` does exactly this and is what CI runs when the extra is present.)
"""

from __future__ import annotations

import argparse

import gymnasium
import ray
from ray.rllib.algorithms.ppo import PPOConfig
from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv
from ray.tune.registry import register_env

import mas_rukf_env as mre


def make_env(env_config: dict) -> ParallelPettingZooEnv:
    return ParallelPettingZooEnv(mre.parallel_env(**env_config))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--iterations", type=int, default=2)
    p.add_argument("--scenario", default="default/uncertain-dynamics")
    p.add_argument(
        "--horizon", type=float, default=5.0, help="episode length in seconds (short for a smoke run)"
    )
    args = p.parse_args()
    print(f"gymnasium {gymnasium.__version__}, ray {ray.__version__}")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    register_env("mas_rukf_v0", make_env)
    env_config = {
        "scenario": args.scenario,
        "action_mode": "move",
        "reward_mode": "innovation",
        "plant__horizon": args.horizon,
    }
    config = (
        PPOConfig()
        .environment("mas_rukf_v0", env_config=env_config)
        .multi_agent(policies={"shared"}, policy_mapping_fn=lambda agent_id, *a, **k: "shared")
        .env_runners(num_env_runners=0)
        .training(train_batch_size_per_learner=600, minibatch_size=100, num_epochs=2, lr=3e-4)
        .debugging(seed=0)
    )
    algo = config.build_algo()
    for it in range(args.iterations):
        result = algo.train()
        ret = result.get("env_runners", {}).get("episode_return_mean")
        steps = result.get("num_env_steps_sampled_lifetime")
        print(f"iteration {it + 1}: env steps {steps}, mean episode return {ret}")
    algo.stop()
    ray.shutdown()
    print("trained: RLlib PPO with one shared policy over the ParallelPettingZooEnv")


if __name__ == "__main__":
    main()
