"""``mas-rukf bench``: speed of the closed-loop core (a benchmark that prints figures).

Measures, on one core after warm-up, the median wall time of whole episodes per estimator,
the cost per filter-step, and the cold (compile) and warm (cache hit) start of a fresh process.
The full benchmark suite (batched throughput, the FilterPy comparison, memory) is in
``benchmarks/`` of the source tree (``python benchmarks/run_all.py`` writes docs/benchmarks.md).
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import tempfile
from dataclasses import dataclass, field

import numpy as np

__all__ = ["BenchArgs", "run_bench"]


@dataclass(frozen=True)
class BenchArgs:
    scenarios: tuple[str, ...] = field(
        default=("paper/uncertain-dynamics", "default/uncertain-dynamics"),
        metadata={"help": "scenario presets to time (paper/* episodes end when the loop is lost)"},
    )
    repeats: int = field(
        default=7, metadata={"help": "episodes per estimator (the median is reported)", "min": 1}
    )
    estimators: tuple[str, ...] = field(
        default=("rukf", "aukf", "nominal", "fixed:1,1"), metadata={"help": "estimators to time"}
    )
    startup: bool = field(
        default=True,
        metadata={"help": "also time a cold (empty compile cache) and a warm start in fresh processes"},
    )
    json_out: str | None = field(default=None, metadata={"help": "write the figures as JSON to this path"})


_STARTUP_SNIPPET = (
    "import time; t0 = time.perf_counter(); import mas_rukf_env as mre; "
    "t1 = time.perf_counter(); mre.simulate('paper/uncertain-dynamics', 'rukf', seed=0, record=False); "
    "t2 = time.perf_counter(); print(t1 - t0, t2 - t1)"
)


def _startup(cache_dir: str | None) -> tuple[float, float]:
    env = dict(os.environ)
    if cache_dir is not None:
        env["MAS_RUKF_CACHE_DIR"] = env["NUMBA_CACHE_DIR"] = cache_dir
    from mas_rukf_env import _child

    out = subprocess.run(  # isolated from the current folder, as every child of the package
        _child.code_command(_STARTUP_SNIPPET),
        capture_output=True,
        text=True,
        env=env,
        check=True,
        cwd=_child.child_cwd(),
    )
    imp, first = (float(v) for v in out.stdout.split())
    return imp, first


def machine() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            model = next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")), "?")
    except OSError:
        model = platform.processor() or "?"
    return f"{model}, {os.cpu_count()} logical CPUs, Python {platform.python_version()}"


def run_bench(args: BenchArgs) -> dict:
    import numba

    import mas_rukf_env as mre

    if isinstance(args.repeats, bool) or not isinstance(args.repeats, int) or args.repeats < 1:
        raise ValueError(f"repeats={args.repeats!r}: must be an integer >= 1 (episodes per estimator)")
    numba.set_num_threads(1)
    results: dict = {"machine": machine(), "episodes": {}}
    print(f"machine: {results['machine']}")
    mre.simulate("paper/uncertain-dynamics", "rukf", seed=0, record=False)  # warm-up / compile
    for name in args.scenarios:
        cfg = mre.get_scenario(name)
        A = cfg.n_agents
        print(f"\nscenario {name}: {A} agents, {cfg.plant.n_steps} plant steps, period {cfg.tuning.period}")
        print(
            f"{'estimator':12s} {'filters':>7s} {'median s':>9s} {'min s':>8s} {'steps run':>9s} "
            f"{'us/filter-step':>15s} {'survived':>8s}"
        )
        for est in args.estimators:
            n_filters = 3 if est == "rukf" else 1
            times, per_step, n_steps = [], [], []
            survived = 0
            for r in range(args.repeats):
                res = mre.simulate(cfg, est, seed=r, record=False)
                times.append(res.wall_time)
                survived += not res.diverged
                # an episode that lost the plant stops early: count the steps it actually ran
                n_run = int(round((res.t_div if res.diverged else cfg.plant.horizon) / cfg.plant.dt))
                n_steps.append(n_run)
                per_step.append(res.wall_time / max(n_run, 1) / (A * n_filters) * 1e6)
            med = float(np.median(times))
            per = float(np.median(per_step))
            results["episodes"][f"{name}|{est}"] = {
                "scenario": name,
                "estimator": est,
                "median_s": med,
                "min_s": float(min(times)),
                "median_steps": float(np.median(n_steps)),
                "filters_per_agent": n_filters,
                "us_per_filter_step": per,
                "survived": survived,
                "repeats": args.repeats,
            }
            print(
                f"{est:12s} {n_filters:7d} {med:9.4f} {min(times):8.4f} {np.median(n_steps):9.0f} "
                f"{per:15.3f} {survived:5d}/{args.repeats}"
            )
    if args.startup:
        with tempfile.TemporaryDirectory() as d:
            imp_c, first_c = _startup(d)
            imp_w, first_w = _startup(d)
        results["startup"] = {
            "cold_import_s": imp_c,
            "cold_first_episode_s": first_c,
            "warm_import_s": imp_w,
            "warm_first_episode_s": first_w,
        }
        print(f"cold start (empty compile cache): import {imp_c:.2f} s + first RUKF episode {first_c:.2f} s")
        print(f"warm start (compile cache hit):   import {imp_w:.2f} s + first RUKF episode {first_w:.2f} s")
    if args.json_out:
        with open(args.json_out, "w") as f:
            json.dump(results, f, indent=2)
        print(f"wrote {args.json_out}")
    return results
