"""Whole-episode wall time of the built-in estimators, and the cost per filter-step.

One core (one numba thread), after a warm-up episode; medians over ``--repeats`` episodes with
seeds 0, 1, ... Two paths are timed: ``simulate`` (the compiled episode,
:func:`mas_rukf_env.core.episode.run_episode`) and ``stepwise`` (one ``sim.step`` per period
with the learner in numpy: what an env-driven loop pays). ``us/filter-step`` divides the
episode's wall time by (plant steps run x agents x filters per agent), so it includes the
plant, controller and learner. ``paper/*`` episodes end when the loop is lost (~8 s).

    python benchmarks/bench_episode.py [--repeats 7] [--json out.json]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import mas_rukf_env as mre
from benchmarks.common import cli_main, machine, one_thread, table
from tests.core.stepwise import simulate_stepwise

SCENARIOS = ("default/uncertain-dynamics", "paper/uncertain-dynamics")
ESTIMATORS = ("rukf", "aukf", "nominal", "fixed:2,1")


def run(repeats: int = 7, stepwise_repeats: int = 3, scenarios=SCENARIOS, estimators=ESTIMATORS) -> dict:  # type: ignore[no-untyped-def]
    one_thread()
    mre.simulate("default/uncertain-dynamics", "rukf", seed=0, record=False)  # compile / load the cache
    simulate_stepwise("default/uncertain-dynamics", "rukf", seed=0, record=False)
    rows = []
    for name in scenarios:
        cfg = mre.get_scenario(name)
        A = cfg.n_agents
        for est in estimators:
            n_filters = 3 if est == "rukf" else 1
            for path, fn, reps in (
                ("simulate", mre.simulate, repeats),
                ("stepwise", simulate_stepwise, stepwise_repeats),
            ):
                walls, cpus, steps, survived = [], [], [], 0
                for r in range(reps):
                    c0 = time.thread_time()
                    res = fn(cfg, est, seed=r, record=False)
                    cpus.append(time.thread_time() - c0)
                    walls.append(res.wall_time)
                    n = round((res.t_div if res.diverged else cfg.plant.horizon) / cfg.plant.dt)
                    steps.append(n)
                    survived += not res.diverged
                med = statistics.median(walls)
                n_med = statistics.median(steps)
                rows.append(
                    {
                        "scenario": name,
                        "estimator": est,
                        "path": path,
                        "filters": n_filters,
                        "median_s": med,
                        "min_s": min(walls),
                        "cpu_median_s": statistics.median(cpus),
                        "steps": n_med,
                        "us_per_filter_step": med / (n_med * A * n_filters) * 1e6,
                        "survived": f"{survived}/{reps}",
                        "repeats": reps,
                    }
                )
    return {"machine": machine(), "episodes": rows}


COLUMNS = [
    ("scenario", "scenario", ""),
    ("estimator", "estimator", ""),
    ("path", "path", ""),
    ("filters", "filters", "d"),
    ("median_s", "median s", ".4f"),
    ("min_s", "min s", ".4f"),
    ("cpu_median_s", "cpu s", ".4f"),
    ("steps", "steps", ".0f"),
    ("us_per_filter_step", "us/filter-step", ".3f"),
    ("survived", "survived", ""),
]


def _options(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--repeats", type=int, default=7, help="episodes per estimator (compiled path)")
    ap.add_argument("--stepwise-repeats", type=int, default=3, help="episodes per estimator (stepwise path)")


def main(argv: list[str] | None = None) -> dict:
    return cli_main(
        argv,
        __doc__,
        lambda a: run(a.repeats, a.stepwise_repeats),
        lambda out: [table(out["episodes"], COLUMNS)],
        _options,
        json_help="write the figures to this JSON file",
    )


if __name__ == "__main__":
    main()
