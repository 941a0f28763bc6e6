"""The scale of every observation feature on the benchmark's tasks (docs/benchmark.md, "Bring
your own tuner"): per task, the train condition, the best constant cell held (cell mode) on the
validation episodes ``VALID_SEED0 + k``; per feature the mean, the standard deviation and the
1 % / 99 % quantiles over every (episode, period, agent).

    python benchmarks/obs_scales.py [--episodes 5] [--json benchmarks/data/obs_scales.json]
"""

from __future__ import annotations

import argparse
import json

import numpy as np
from mas_rukf_env.train import benchmark as B

from mas_rukf_env.envs.base import OBS_FEATURES
from mas_rukf_env.envs.parallel import MasRukfParallelEnv


def scales(task: str, episodes: int, cell: tuple[int, int]) -> dict[str, list[float]]:
    cfg = B.task_config(task, "train")
    D = cfg.grid.shape[1]
    env = MasRukfParallelEnv(scenario=cfg, action_mode="cell")
    X = []
    for k in range(episodes):
        obs, _ = env.reset(seed=B.VALID_SEED0 + k)
        while env.agents:
            X += [np.asarray(o, dtype=float) for o in obs.values()]
            obs, *_ = env.step({a: cell[0] * D + cell[1] for a in env.agents})
    A = np.array(X)
    return {
        name: [float(A[:, i].mean()), float(A[:, i].std()), *map(float, np.quantile(A[:, i], [0.01, 0.99]))]
        for i, name in enumerate(OBS_FEATURES)
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=5)
    p.add_argument("--json", default=None)
    a = p.parse_args()
    _, meta = B.load_reference()
    out = {t: scales(t, a.episodes, tuple(meta.get("best_cells", {}).get(t, (1, 1)))) for t in B.TASKS}
    print("| feature | " + " | ".join(t.split("/")[-1] for t in B.TASKS) + " |")
    print("|---|" + "---|" * len(B.TASKS))
    for name in OBS_FEATURES:
        cells = [
            f"{m:.3g} ± {s:.2g} [{lo:.3g}, {hi:.3g}]" for m, s, lo, hi in (out[t][name] for t in B.TASKS)
        ]
        print(f"| `{name}` | " + " | ".join(cells) + " |")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"episodes": a.episodes, "seed0": B.VALID_SEED0, "scales": out}, f, indent=1)


if __name__ == "__main__":
    main()
