"""Thread scaling: the vector env and ``sim.step`` with the scenarios spread over numba threads.

For each thread count (``numba.set_num_threads``, up to ``NUMBA_NUM_THREADS``): the step time
of ``gym.make_vec(mas_rukf_env.ENV_ID, num_envs=B, vectorization_mode="vector_entry_point")`` with
random actions (the median block of ``--steps`` steps), and the median ``sim.step`` time of a
B-scenario batch (``default/uncertain-dynamics``, the RUKF trio). Every thread count steps its
own env, and the counts take turns block by block (``--repeats`` rounds), so that a drift of a
shared machine's speed touches them alike. The envs' last observations are compared across
thread counts: ``same bits`` must be yes (the same actions give the same bits for any count).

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


class _Vector:
    """A ``B``-scenario vector env stepped in timed blocks of random actions."""

    def __init__(self, B: int, steps: int) -> None:
        import gymnasium as gym

        from mas_rukf_env import ENV_ID

        self.env = gym.make_vec(ENV_ID, num_envs=B, vectorization_mode="vector_entry_point")
        self.env.action_space.seed(0)
        self.steps = steps
        self.env.reset(seed=0)
        self.obs: np.ndarray | None = None
        self.block()  # warm up (and compile)

    def block(self) -> float:
        acts = [self.env.action_space.sample() for _ in range(self.steps)]
        t0 = time.perf_counter()
        for a in acts:
            self.obs, *_ = self.env.step(a)
        return (time.perf_counter() - t0) / self.steps


class _SimStep:
    """``sim.step`` of a ``B``-scenario batch (``default/uncertain-dynamics``, the RUKF trio)."""

    def __init__(self, B: int) -> None:
        from benchmarks.bench_vector import _cell
        from benchmarks.common import ring_scenario
        from mas_rukf_env.core import sim
        from mas_rukf_env.core.rng import make_streams

        self.cfg = ring_scenario(6)
        self.streams = [make_streams(s) for s in range(B)]
        self.state = sim.init(self.cfg, self.streams)
        self.choice, _ = _cell(self.cfg, B, 0)
        for _ in range(3):
            self.state, _ = sim.step(self.state, self.choice, self.streams, self.cfg)

    def block(self, n: int = 5) -> float:
        from mas_rukf_env.core import sim

        times = []
        for _ in range(n):
            t0 = time.perf_counter()
            sim.step(self.state, self.choice, self.streams, self.cfg)
            times.append(time.perf_counter() - t0)
        return statistics.median(times)


def run(threads=(1, 2), batch: int = 64, steps: int = 20, repeats: int = 7) -> dict:  # type: ignore[no-untyped-def]
    """Each thread count has its own env; the counts take turns, block by block (a drift of the
    machine's speed then touches every count alike), and each figure is the median block."""
    import numba

    top = numba.config.NUMBA_NUM_THREADS
    counts = []
    for n in threads:
        if n > top:
            print(f"skipping {n} threads: numba has {top} (NUMBA_NUM_THREADS)", file=sys.stderr)
        else:
            counts.append(n)
    envs, sims = {}, {}
    for n in counts:
        numba.set_num_threads(n)
        envs[n], sims[n] = _Vector(batch, steps), _SimStep(batch)
    vec_t: dict[int, list[float]] = {n: [] for n in counts}
    sim_t: dict[int, list[float]] = {n: [] for n in counts}
    for _ in range(repeats):
        for n in counts:
            numba.set_num_threads(n)
            vec_t[n].append(envs[n].block())
            sim_t[n].append(sims[n].block())
    rows = []
    ref = envs[counts[0]].obs if counts else None
    for n in counts:
        rows.append(
            {
                "threads": n,
                "batch": batch,
                "vector_step_ms": statistics.median(vec_t[n]) * 1e3,
                "vector_steps_per_s": 1.0 / statistics.median(vec_t[n]),
                "sim_step_ms": statistics.median(sim_t[n]) * 1e3,
                "identical": "yes" if np.array_equal(envs[n].obs, ref) else "NO",
            }
        )
        envs[n].env.close()
    base = rows[0] if rows else None
    for r in rows:
        assert base is not None
        r["speedup"] = base["vector_step_ms"] / r["vector_step_ms"]
        r["sim_speedup"] = base["sim_step_ms"] / r["sim_step_ms"]
    return {"machine": machine(), "threads": rows, "steps": steps, "repeats": repeats}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--steps", type=int, default=40, help="env steps per timed block")
    ap.add_argument("--repeats", type=int, default=15, help="rounds of blocks")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    out = run(tuple(a.threads), a.batch, a.steps, a.repeats)
    print(table(out["threads"], COLUMNS))
    write_json(a.json, out)
    return out


if __name__ == "__main__":
    main()
