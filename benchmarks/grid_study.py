"""The grid's q/r degeneracy and the R_true range, measured (docs/benchmark.md, "Presets").

For each task and grid (the default grid and the non-degenerate ``+fine-ratio`` grid), on the
randomised training distribution:

* every cell on ``--seeds`` evaluation episodes (seeds 20000 + k): how many *distinct* estimators
  the 16 cells are (cells whose whole-episode RMSE agrees to 0.2 % on every episode are one: they differ only in the start-up transient);
* the best constant cell (the benchmark's rule: a 10-episode scan, seeds 30000 + k), its mean
  penalised RMSE, the hindsight-best constant's and the untrained RUKF's;
* every episode's true R scale, and which episodes the RUKF loses before the first event.

    python benchmarks/grid_study.py --seeds 10 --tasks default/sensor-degradation default/measurement-outliers default/process-bursts default/uncertain-dynamics --out benchmarks/data/grid_study.json
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from mas_rukf_env.train.benchmark import PENALTY, episode_row
from mas_rukf_env.train.study import selection

import mas_rukf_env as mre
from mas_rukf_env.envs.base import make_config


def study(task: str, seeds: list[int], scan_seeds: list[int]) -> dict:
    cfg = make_config(task, True, "train")
    C, D = cfg.grid.shape
    H = cfg.plant.horizon
    cells = [(i, j) for i in range(C) for j in range(D)]

    def rows(seed_list: list[int]) -> dict:
        out = {}
        for c in cells:
            out[c] = []
            for s in seed_list:
                res = mre.simulate(cfg, f"fixed:{c[0]},{c[1]}", seed=s, record=True)
                out[c].append({"cell": c, **episode_row(res, cfg), "rmse_0_50": res.window_rms("rmse", 0, H)})
        return out

    scan = rows(scan_seeds)
    best = selection.best_fixed_cell([r for c in cells for r in scan[c]], (C, D), H)
    ev = rows(seeds)
    X = np.array([[r["rmse"] for r in ev[c]] for c in cells])  # (16, E) raw RMSE (nan if lost)
    groups: list[list[tuple[int, int]]] = []
    for k, c in enumerate(cells):
        for g in groups:
            if np.allclose(X[cells.index(g[0])], X[k], rtol=2e-3, atol=0, equal_nan=True):
                g.append(c)
                break
        else:
            groups.append([c])
    hind = []
    for e in range(len(seeds)):
        er = [ev[c][e] for c in cells]
        hc = selection.best_fixed_cell(er, (C, D), H)
        hind.append(ev[hc][e]["rmse_pen"])
    rukf, r_true, lost_early = [], [], []
    for s in seeds:
        res = mre.simulate(cfg, "rukf", seed=s, record=True)
        row = episode_row(res, cfg)
        rukf.append(row["rmse_pen"])
        r = float(np.asarray(res.extra["R_true"])[..., 0, 0].max())
        r_true.append(r)
        if row["rmse_pen"] == PENALTY and res.t_div < cfg.events.event_earliest:
            lost_early.append({"seed": s, "R_true": r, "t_div": float(res.t_div)})
    return {
        "task": task,
        "r_values": list(cfg.grid.r_values),
        "log10_ratios_distinct": len(
            {round(np.log10(q) - np.log10(r), 9) for q in cfg.grid.q_values for r in cfg.grid.r_values}
        ),
        "distinct_estimators": len(groups),
        "groups": [[list(c) for c in g] for g in groups if len(g) > 1],
        "best_cell": list(best),
        "best_constant": float(np.mean([r["rmse_pen"] for r in ev[best]])),
        "best_constant_survival": float(np.mean([r["survived"] for r in ev[best]])),
        "hindsight_best": float(np.mean(hind)),
        "rukf": float(np.mean(rukf)),
        "rukf_survival": float(np.mean([v < PENALTY for v in rukf])),
        "episodes_R_true_above_grid": int(sum(r > cfg.grid.r_values[-1] for r in r_true)),
        "rukf_lost_before_events": lost_early,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", nargs="+", default=["default/sensor-degradation", "default/uncertain-dynamics"])
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--scan-seeds", type=int, default=10)
    p.add_argument("--out", default="benchmarks/data/grid_study.json")
    a = p.parse_args()
    seeds = [20000 + k for k in range(a.seeds)]
    scan = [30000 + k for k in range(a.scan_seeds)]
    out = []
    t0 = time.perf_counter()
    for task in a.tasks:
        for name in (task, task + "+fine-ratio"):
            r = study(name, seeds, scan)
            out.append(r)
            print(json.dumps({k: v for k, v in r.items() if k != "groups"}), flush=True)
    with open(a.out, "w") as f:
        json.dump(
            {
                "seeds": a.seeds,
                "scan_seeds": a.scan_seeds,
                "wall_s": time.perf_counter() - t0,
                "results": out,
            },
            f,
            indent=1,
        )


if __name__ == "__main__":
    main()
