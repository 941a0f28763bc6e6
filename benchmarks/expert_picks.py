"""The expert baselines' settings per task, chosen on the scan's training episodes only.

For each task of the benchmark (train condition, seeds ``SCAN_SEED0 + k``, never an evaluation
seed): the Huber UKF's cell (``huber:i,j``, every cell, ranked like the best constant: survival,
then geometric-mean RMSE), and each adaptive filter's start cell and memory
(:func:`mas_rukf_env.agents.adaptive_setup.tune_adaptive`). Writes the JSON that
``mas-rukf benchmark --tuned FILE`` reads:

    python benchmarks/expert_picks.py --seeds 20 --adaptive-seeds 10 --out benchmarks/data/expert_picks.json

``--tasks`` re-picks only those tasks and keeps the other tasks' picks of an existing ``--out``
(after one task's definition changed).
"""

from __future__ import annotations

import argparse
import json
import os
import time

from mas_rukf_env.agents.adaptive_setup import FACTORS, tune_adaptive
from mas_rukf_env.train import benchmark as B
from mas_rukf_env.train.benchmark.episodes import episode_row


def huber_cell(task: str, seeds: list[int]) -> tuple[int, int]:
    import mas_rukf_env as mre

    cfg = B.task_config(task, "train")
    C, D = cfg.grid.shape
    scan = []
    for i in range(C):
        for j in range(D):
            for s in seeds:
                row = episode_row(mre.simulate(cfg, f"huber:{i},{j}", seed=s, record=True), cfg)
                scan.append({"seed": s, "cell": (i, j), **row})
    return B.best_cell(scan, (C, D), cfg.plant.horizon)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=20, help="scan episodes of the Huber cell scan")
    p.add_argument(
        "--adaptive-seeds", type=int, default=10, help="scan episodes of the adaptive filters' scan"
    )
    p.add_argument("--out", default="benchmarks/data/expert_picks.json")
    p.add_argument("--tasks", nargs="+", default=list(B.TASKS), help="tasks to (re)pick")
    a = p.parse_args()
    unknown = sorted(set(a.tasks) - set(B.TASKS))
    if unknown:
        p.error(f"--tasks {unknown}: not tasks of the suite {list(B.TASKS)}")
    picks: dict[str, dict[str, object]] = {"huber (tuned)": {}}
    for name in FACTORS:
        picks[f"{name} (tuned)"] = {}
    if set(a.tasks) != set(B.TASKS) and os.path.exists(a.out):
        with open(a.out) as f:
            old = json.load(f)
        if (old["seeds"], old["adaptive_seeds"]) != (a.seeds, a.adaptive_seeds):
            p.error(
                f"--out {a.out}: picked on {old['seeds']}/{old['adaptive_seeds']} scan episodes; pass those"
            )
        for label, per_task in old["picks"].items():
            picks.setdefault(label, {}).update({t: v for t, v in per_task.items() if t not in a.tasks})
    for task in a.tasks:
        t0 = time.perf_counter()
        seeds = [B.SCAN_SEED0 + k for k in range(a.seeds)]
        i, j = huber_cell(task, seeds)
        picks["huber (tuned)"][task] = f"huber:{i},{j}"
        cfg = B.task_config(task, "train")
        for name, (fld, _) in FACTORS.items():
            st = tune_adaptive(cfg, name, seeds=range(B.SCAN_SEED0, B.SCAN_SEED0 + a.adaptive_seeds))
            section = name.replace("-akf", "").replace("-", "_")
            picks[f"{name} (tuned)"][task] = {
                "estimator": f"{name}@{st.cell[0]},{st.cell[1]}",
                "overrides": {f"{section}__{fld}": st.factor},
                "scan_survival": st.best.survival,
            }
        print(
            f"{task}: {json.dumps({k: v[task] for k, v in picks.items()})} ({time.perf_counter() - t0:.0f} s)",
            flush=True,
        )
    picks = {label: {t: per[t] for t in B.TASKS if t in per} for label, per in picks.items()}
    with open(a.out, "w") as f:
        json.dump(
            {"seeds": a.seeds, "adaptive_seeds": a.adaptive_seeds, "seed0": B.SCAN_SEED0, "picks": picks},
            f,
            indent=1,
        )


if __name__ == "__main__":
    main()
