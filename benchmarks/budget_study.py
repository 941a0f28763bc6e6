"""Does the budget explain PPO's v2 result? ``ppo-shared-h4`` at 1 M against 500 k, paired.

The reference's ``ppo-shared-h4`` trained 500 k agent-decisions (v1's learners 1 M). The 1 M
runs of ``benchmarks/suite-v2-1m-sweep.json`` (bench/sensor-degradation, seeds 0-4) were scored
with ``mas-rukf benchmark RUN... --tasks bench/sensor-degradation`` and their rows saved in
``benchmarks/data/ppo_1m_sensor_degradation_rows.csv.gz``. This script compares them with the
shipped 500 k rows on the same evaluation episodes: per training seed the gain against the best
constant, and the paired 1 M / 500 k gain (same seed, same episode, both kept), with a bootstrap
over training seeds and episodes.

    python benchmarks/budget_study.py
"""

from __future__ import annotations

import csv
import gzip
import math
import os

import numpy as np
from mas_rukf_env.train.benchmark.reference import load_reference

TASK = "bench/sensor-degradation"
ROWS = os.path.join(
    os.path.dirname(os.path.abspath(__file__)), "data", "ppo_1m_sensor_degradation_rows.csv.gz"
)


def main() -> None:
    ref, meta = load_reference()
    with gzip.open(ROWS, "rt") as f:
        new = {(r["condition"], int(r["train_seed"]), int(r["seed"])): r for r in csv.DictReader(f)}
    i, j = meta["best_cells"][TASK]
    best = {
        (r["condition"], r["seed"]): r for r in ref if r["task"] == TASK and r["tuner"] == f"fixed:{i},{j}"
    }
    old = {
        (r["condition"], r["train_seed"], r["seed"]): r
        for r in ref
        if r["task"] == TASK and r["tuner"] == "ppo-shared-h4"
    }
    rng = np.random.default_rng(0)
    for cond in ("train", "test"):
        seeds = sorted({s for c, s, _ in new if c == cond})
        per_seed, diffs = [], []
        for s in seeds:
            g, d = [], []
            for (c, ts, ep), n in new.items():
                if c != cond or ts != s:
                    continue
                o, b = old[(c, ts, ep)], best[(c, ep)]
                if float(n["survived"]) > 0.5 and o["survived"] > 0.5:
                    d.append(math.log(float(n["rmse"]) / o["rmse"]))
                if float(n["survived"]) > 0.5 and b["survived"] > 0.5:
                    g.append(math.log(float(n["rmse"]) / b["rmse"]))
            per_seed.append(f"{100 * (1 - math.exp(np.mean(g))):+.1f} ({len(g)} kept)")
            diffs.append(np.array(d))
        est = np.mean([d.mean() for d in diffs])
        boots = [
            np.mean(
                [rng.choice(diffs[k], len(diffs[k])).mean() for k in rng.integers(0, len(diffs), len(diffs))]
            )
            for _ in range(2000)
        ]
        lo, hi = np.percentile(boots, [2.5, 97.5])
        kept_new = sum(float(r["survived"]) for (c, _, _), r in new.items() if c == cond)
        kept_old = sum(r["survived"] for (c, _, _), r in old.items() if c == cond)
        print(f"{cond}: 1 M per seed vs the best constant: {', '.join(per_seed)}")
        print(
            f"{cond}: 1 M vs 500 k, paired: {100 * (1 - math.exp(est)):+.1f} % "
            f"[{100 * (1 - math.exp(hi)):+.1f}, {100 * (1 - math.exp(lo)):+.1f}]; "
            f"kept {kept_new:.0f} vs {kept_old:.0f} of {len([k for k in new if k[0] == cond])}"
        )


if __name__ == "__main__":
    main()
