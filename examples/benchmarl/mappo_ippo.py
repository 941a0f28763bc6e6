"""BenchMARL MAPPO and IPPO on the PettingZoo env: a ~25-line TaskClass around TorchRL's
PettingZooWrapper.

Runs in its own environment (BenchMARL brings TorchRL, hydra and torchvision)::

    examples/benchmarl/check.sh        # builds .venv-benchmarl, runs this with --frames 6000

One group ``"agent"`` of A agents (per-agent observation ``(14,)``, one discrete move each), the
centralised critic of MAPPO gets the env's ``state()`` (all observations, ``(A * 14,)``).
"""

from __future__ import annotations

import argparse
import tempfile
from collections.abc import Callable
from typing import Any

import torch
from benchmarl.algorithms import IppoConfig, MappoConfig
from benchmarl.environments.pettingzoo.common import PettingZooClass
from benchmarl.experiment import Experiment, ExperimentConfig
from benchmarl.models.mlp import MlpConfig
from torchrl.envs import EnvBase
from torchrl.envs.libs.pettingzoo import PettingZooWrapper

import mas_rukf_env as mre


class MasRukfTask(PettingZooClass):
    """``config``: keyword arguments of :func:`mas_rukf_env.parallel_env`."""

    def get_env_fun(
        self, num_envs: int, continuous_actions: bool, seed: int | None, device: Any
    ) -> Callable[[], EnvBase]:
        config = dict(self.config, action_mode="continuous" if continuous_actions else "move")
        return lambda: PettingZooWrapper(
            mre.parallel_env(**config), categorical_actions=True, return_state=True, device=device, seed=seed
        )

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return True

    def has_state(self) -> bool:
        return True

    def has_render(self, env: EnvBase) -> bool:
        return False

    def max_steps(self, env: EnvBase) -> int:
        return mre.parallel_env(**self.config).core.episode_length

    @staticmethod
    def env_name() -> str:
        return "mas_rukf"


def run(algorithm: Any, frames: int, horizon: float, folder: str) -> Experiment:
    cfg = ExperimentConfig.get_from_yaml()
    cfg.max_n_frames = frames
    cfg.on_policy_collected_frames_per_batch = frames // 2
    cfg.on_policy_n_envs_per_worker = 1
    cfg.on_policy_n_minibatch_iters = 2
    cfg.on_policy_minibatch_size = 200
    cfg.evaluation = False
    cfg.render = False
    cfg.loggers = []
    cfg.checkpoint_interval = 0
    cfg.checkpoint_at_end = False
    cfg.save_folder = folder
    cfg.train_device = cfg.sampling_device = "cpu"
    cfg.buffer_device = "cpu"
    task = MasRukfTask(
        name="MAS_RUKF", config={"scenario": "default/uncertain-dynamics", "plant__horizon": horizon}
    )
    exp = Experiment(
        task=task,
        algorithm_config=algorithm,
        model_config=MlpConfig.get_from_yaml(),
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=0,
        config=cfg,
    )
    exp.run()
    return exp


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--frames", type=int, default=6000, help="environment steps per algorithm")
    p.add_argument("--horizon", type=float, default=5.0, help="episode length in seconds")
    args = p.parse_args()
    torch.set_num_threads(1)
    for name, algo in (("MAPPO", MappoConfig.get_from_yaml()), ("IPPO", IppoConfig.get_from_yaml())):
        with tempfile.TemporaryDirectory() as d:
            exp = run(algo, args.frames, args.horizon, d)
        print(f"trained: BenchMARL {name}, {exp.total_frames} frames, {exp.n_iters_performed} iterations")


if __name__ == "__main__":
    main()
