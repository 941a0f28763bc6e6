"""Per-episode cost of the expert baselines beside the existing estimators (docs/performance.md).

One numba thread, after a warm-up episode of each estimator; the median over ``--repeats``
episodes (seeds 30000 + k, the training seeds) of the process's CPU time (``time.thread_time``,
robust to a busy machine) and of the compiled episode's wall time, and the CPU time per 1000
plant steps (an episode that loses the plant ends early). The scenario is
``bench/sensor-degradation`` in its train condition (50 s, 6 agents).

    python benchmarks/bench_estimators.py [--repeats 5] [--json out.json]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import mas_rukf_env as mre
from mas_rukf_env.envs.base import make_config

TASK = "bench/sensor-degradation"
EXISTING = ("fixed:1,1", "rukf", "aukf", "sage-husa", "vb-akf")
NEW = ("sage-husa@3,3", "vb-akf@3,3", "aukf@2,0", "huber:2,2", "imm", "mmae")


def run(repeats: int, estimators: tuple[str, ...]) -> list[dict]:
    import numba

    numba.set_num_threads(1)
    cfg = make_config(TASK, True, "train")
    known = set(mre.simulate.__globals__["COMPILED_ESTIMATORS"])
    rows = []
    for est in estimators:
        base = est.split("@")[0].split(":")[0]
        if base not in known and f"{base}:i,j" not in known:
            continue  # an estimator this checkout does not have
        mre.simulate(cfg, est, seed=30000, record=False)
        cpu, wall, per, lost = [], [], [], 0
        for k in range(repeats):
            c0 = time.thread_time()
            res = mre.simulate(cfg, est, seed=30000 + k, record=False)
            cpu.append(time.thread_time() - c0)
            wall.append(res.wall_time)
            steps = round((res.t_div if res.diverged else cfg.plant.horizon) / cfg.plant.dt)
            per.append(1e3 * cpu[-1] / max(steps, 1) * 1e3)
            lost += bool(res.diverged)
        rows.append(
            {
                "estimator": est,
                "cpu_ms": 1e3 * statistics.median(cpu),
                "wall_ms": 1e3 * statistics.median(wall),
                "cpu_ms_per_1000_steps": statistics.median(per),
                "lost": lost,
                "n": repeats,
            }
        )
        r = rows[-1]
        print(
            f"| `{est}` | {r['cpu_ms']:.0f} | {r['cpu_ms_per_1000_steps']:.1f} | {r['wall_ms']:.0f} | {lost}/{repeats} |",
            flush=True,
        )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", default=None)
    ap.add_argument("--estimators", nargs="*", default=[*EXISTING, *NEW])
    a = ap.parse_args()
    print(
        "| estimator | CPU ms / episode | CPU ms / 1000 steps | wall ms / episode | lost |\n|---|---|---|---|---|"
    )
    rows = run(a.repeats, tuple(a.estimators))
    if a.json:
        import json

        with open(a.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
