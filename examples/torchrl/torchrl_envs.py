"""TorchRL: the Gymnasium env through ``GymEnv`` (by its id) and ``GymWrapper``, the PettingZoo env
through ``PettingZooWrapper``; each passes TorchRL's ``check_env_specs`` and runs a rollout.

TorchRL is in the ``[dev]`` extra (``tests/test_examples.py`` runs this); elsewhere::

    examples/torchrl/check.sh          # builds .venv-torchrl, runs this

``GymEnv`` passes ``frameskip=1`` and retries without it only on a ``TypeError``; an unknown
keyword argument of the env is one (:class:`mas_rukf_env.UnknownArgumentError`).
"""

from __future__ import annotations

import argparse
import warnings

import gymnasium as gym
import torch
import torchrl
from torchrl.envs import GymEnv, GymWrapper
from torchrl.envs.libs.pettingzoo import PettingZooWrapper
from torchrl.envs.utils import check_env_specs

import mas_rukf_env as mre


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--steps", type=int, default=20, help="rollout length (decision periods)")
    p.add_argument("--horizon", type=float, default=5.0, help="episode length in seconds")
    args = p.parse_args()
    torch.manual_seed(0)
    warnings.filterwarnings("ignore", message="PettingZoo in TorchRL is tested")
    print(f"torchrl {torchrl.__version__}, torch {torch.__version__}, gymnasium {gym.__version__}")
    kw = {"scenario": "default/uncertain-dynamics", "plant__horizon": args.horizon}

    env = GymEnv(mre.ENV_ID, action_mode="move", **kw)
    check_env_specs(env)
    td = env.rollout(args.steps)
    print(f"GymEnv(id): action {tuple(env.action_spec.shape)}, rollout {tuple(td.batch_size)}, "
          f"reward sum {td['next', 'reward'].sum().item():.2f}")  # fmt: skip

    env = GymWrapper(gym.make(mre.ENV_ID, action_mode="continuous", **kw))
    check_env_specs(env)
    td = env.rollout(args.steps)
    print(
        f"GymWrapper(gym.make): continuous action {tuple(env.action_spec.shape)}, rollout {tuple(td.batch_size)}"
    )

    env = PettingZooWrapper(
        mre.parallel_env(action_mode="move", **kw), categorical_actions=True, return_state=True
    )
    check_env_specs(env)
    td = env.rollout(args.steps)
    obs = td["agent", "observation"]
    print(f"PettingZooWrapper: groups {env.group_map}, observation {tuple(obs.shape)}, "
          f"state {tuple(td['state'].shape)}, rmse info {tuple(td['next', 'agent', 'info', 'rmse'].shape)}")  # fmt: skip
    print("checked: GymEnv, GymWrapper and PettingZooWrapper pass check_env_specs and roll out")


if __name__ == "__main__":
    main()
