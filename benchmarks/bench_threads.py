"""Thread scaling: the vector env and ``sim.step`` with the scenarios spread over numba threads.

For each thread count (``numba.set_num_threads``, up to ``NUMBA_NUM_THREADS``): steps per second
of ``gym.make_vec(mas_rukf_env.ENV_ID, num_envs=B, vectorization_mode="vector_entry_point")`` with
random actions (median over repeats of a block of steps), and the median ``sim.step`` time of a
B-scenario batch (``default/uncertain-dynamics``, the RUKF trio). The final observations of the
vector env are compared across thread counts: ``same bits`` must be yes (the parallel kernel
gives the same bits for any thread count).

    python benchmarks/bench_threads.py [--threads 1 2] [--batch 64] [--json out.json]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import machine, table, write_json

# (key, header, format) of the printed table and of docs/benchmarks.md's (benchmarks/run_all.py)
COLUMNS = [
    ("threads", "threads", "d"),
    ("batch", "scenarios", "d"),
    ("vector_step_ms", "vector env step ms", ".3f"),
    ("speedup", "speed-up", ".2f"),
    ("sim_step_ms", "sim.step ms", ".3f"),
    ("sim_speedup", "sim.step speed-up", ".2f"),
    ("identical", "same bits", ""),
]


def _vector(B: int, steps: int, repeats: int) -> tuple[float, np.ndarray]:
    import gymnasium as gym

    from mas_rukf_env import ENV_ID

    env = gym.make_vec(ENV_ID, num_envs=B, vectorization_mode="vector_entry_point")
    env.action_space.seed(0)
    acts = [env.action_space.sample() for _ in range(steps * (repeats + 2))]
    env.reset(seed=0)
    for k in range(steps):  # warm up (and compile)
        env.step(acts[k])
    times = []
    obs = None
    for r in range(repeats):
        t0 = time.perf_counter()
        for k in range(steps * (r + 1), steps * (r + 2)):
            obs, *_ = env.step(acts[k])
        times.append((time.perf_counter() - t0) / steps)
    env.close()
    assert obs is not None
    return statistics.median(times), np.asarray(obs)


def _sim_step(B: int, repeats: int) -> float:
    from benchmarks.bench_vector import _cell
    from benchmarks.common import ring_scenario
    from mas_rukf_env.core import sim
    from mas_rukf_env.core.rng import make_streams

    cfg = ring_scenario(6)
    streams = [make_streams(s) for s in range(B)]
    state = sim.init(cfg, streams)
    choice, _ = _cell(cfg, B, 0)
    for _ in range(3):
        state, _ = sim.step(state, choice, streams, cfg)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        sim.step(state, choice, streams, cfg)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def run(threads=(1, 2), batch: int = 64, steps: int = 20, repeats: int = 7) -> dict:  # type: ignore[no-untyped-def]
    import numba

    top = numba.config.NUMBA_NUM_THREADS
    rows, ref = [], None
    for n in threads:
        if n > top:
            print(f"skipping {n} threads: numba has {top} (NUMBA_NUM_THREADS)", file=sys.stderr)
            continue
        numba.set_num_threads(n)
        step_s, obs = _vector(batch, steps, repeats)
        sim_s = _sim_step(batch, 5 * repeats)
        ref = obs if ref is None else ref
        rows.append(
            {
                "threads": n,
                "batch": batch,
                "vector_step_ms": step_s * 1e3,
                "vector_steps_per_s": 1.0 / step_s,
                "sim_step_ms": sim_s * 1e3,
                "identical": "yes" if np.array_equal(obs, ref) else "NO",
            }
        )
    base = rows[0] if rows else None
    for r in rows:
        assert base is not None
        r["speedup"] = base["vector_step_ms"] / r["vector_step_ms"]
        r["sim_speedup"] = base["sim_step_ms"] / r["sim_step_ms"]
    return {"machine": machine(), "threads": rows}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--steps", type=int, default=20, help="env steps per timed block")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    out = run(tuple(a.threads), a.batch, a.steps, a.repeats)
    print(table(out["threads"], COLUMNS))
    write_json(a.json, out)
    return out


if __name__ == "__main__":
    main()
