"""Thread scaling: the vector env and ``sim.step`` with the scenarios spread over numba threads.

For each thread count (``numba.set_num_threads``, up to ``NUMBA_NUM_THREADS``): the step time
of ``gym.make_vec(mas_rukf_env.ENV_ID, num_envs=B, vectorization_mode="vector_entry_point")`` with
random actions (the median block of ``--steps`` steps), and the median ``sim.step`` time of a
B-scenario batch (``default/uncertain-dynamics``, the RUKF trio), and of ``simulate_many`` over
8 seeds (the compiled RUKF episode, threads over episodes). Each thread count runs in a
fresh process, as a user runs one env, and the counts take turns (``--rounds``). Two envs
stepped by turns in one process evict each other's data from the per-core caches: that cost the
two-thread env 0.2 ms a step here, an artefact of the benchmark. The envs' last observations are
compared across thread counts: ``same bits`` must be yes (the same actions give the same bits
for any count).

The paired speed-up steps one env in one more process per count, in blocks that alternate
between 1 and n threads (``--pairs``): neighbouring blocks see the same load of a shared
machine. Beside each block a compute-bound loop on the same thread pool as the env's kernel
is timed for about as long (the ``busy-loop speed-up``): what the cores gave at that moment,
the ceiling of the others.

    python benchmarks/bench_threads.py [--threads 1 2] [--batch 64] [--pairs 40] [--json out.json]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import cli_main, machine, table

# (key, header, format) of the printed table and of docs/benchmarks.md's (benchmarks/run_all.py)
COLUMNS = [
    ("threads", "threads", "d"),
    ("batch", "scenarios", "d"),
    ("vector_step_ms", "vector env step ms", ".3f"),
    ("speedup", "speed-up", ".2f"),
    ("paired_speedup", "paired speed-up", ".2f"),
    ("paired_iqr", "its IQR", ""),
    ("ceiling", "busy-loop speed-up", ".2f"),
    ("sim_step_ms", "sim.step ms", ".3f"),
    ("sim_speedup", "sim.step speed-up", ".2f"),
    ("episodes_ms", "simulate_many 8 ep. ms", ".1f"),
    ("episodes_speedup", "its speed-up", ".2f"),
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


def _worker(threads: int, batch: int, steps: int, blocks: int) -> dict:
    """One thread count in this process: the median block of the vector env and of sim.step,
    and a digest of the env's last observations."""
    import hashlib

    import numba

    numba.set_num_threads(threads)
    env = _Vector(batch, steps)
    vec = [env.block() for _ in range(blocks)]
    assert env.obs is not None
    digest = hashlib.sha256(np.ascontiguousarray(env.obs).tobytes()).hexdigest()
    env.env.close()
    del env  # one batch in memory at a time (a second one's data would crowd the caches)
    sim_step = _SimStep(batch)
    sim = [sim_step.block() for _ in range(blocks)]
    del sim_step
    # numba's idle workers spin ~0.45 s after the last parallel region (core/threads.py) and take
    # a core from simulate_many's threads meanwhile: let them go to sleep first
    time.sleep(1.0)
    episodes = _episodes(threads, max(3, blocks // 5))
    return {
        "vector_s": statistics.median(vec),
        "sim_s": statistics.median(sim),
        "episodes_s": episodes,
        "obs_sha256": digest,
    }


def _busy_loop():  # type: ignore[no-untyped-def]
    """A compute-bound loop of 64 equal iterations (no memory traffic) in chunks on the package's
    own thread pool (``threads.run_chunks`` over a ``nogil`` function, as the env's kernel runs):
    what the machine's cores give at this moment, the ceiling of any speed-up measured beside it.
    ``busy(x, n, threads)``. (It was a ``prange`` loop until 2026-12-25: its OpenMP workers spun
    on after it, into the env's next 2-thread block, and took that block's second core.)"""
    from numba import njit

    from mas_rukf_env.core.threads import run_chunks

    @njit(nogil=True, cache=True)
    def chunk(x, n, lo, hi):  # type: ignore[no-untyped-def]
        for c in range(lo, hi):
            s = 0.0
            for i in range(n):
                s += np.sin(s + i * 1e-3)
            x[c] = s

    def busy(x, n, threads):  # type: ignore[no-untyped-def]
        run_chunks(lambda lo, hi: chunk(x, n, lo, hi), x.shape[0], threads)

    return busy


def _paired(threads: int, batch: int, steps: int, pairs: int) -> list[tuple[float, float]]:
    """One env in this process, stepped in blocks that alternate between 1 and ``threads``
    threads (``numba.set_num_threads``): per pair, the ratio of the 1-thread block to the
    ``threads`` block after it, and the same ratio of :func:`_busy_loop` run beside them for about
    as long. Blocks a fraction of a second apart see the same load on a shared machine, so the
    ratios drift less than the times of separate processes."""
    import numba

    numba.set_num_threads(threads)
    env = _Vector(batch, steps)
    busy, x = _busy_loop(), np.zeros(64)
    busy(x, 10, threads)

    def timed(n: int, k: int) -> float:
        t0 = time.perf_counter()
        busy(x, n, k)
        return time.perf_counter() - t0

    numba.set_num_threads(1)
    n = max(10, int(10_000 * env.block() * steps / max(timed(10_000, 1), 1e-9)))  # as long as a block
    out = []
    for _ in range(pairs):
        numba.set_num_threads(1)
        one, b1 = env.block(), timed(n, 1)
        numba.set_num_threads(threads)
        out.append((one / env.block(), b1 / timed(n, threads)))
    env.env.close()
    return out


def _episodes(threads: int, repeats: int) -> float:
    """The median time of ``simulate_many`` over 8 seeds (``rukf``, 50 s episodes, no records)."""
    import mas_rukf_env as mre

    mre.simulate_many("default/uncertain-dynamics", "rukf", seeds=range(2), record=False, threads=threads)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        mre.simulate_many("default/uncertain-dynamics", "rukf", seeds=range(8), record=False, threads=threads)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def run(
    threads=(1, 2), batch: int = 64, steps: int = 40, repeats: int = 15, rounds: int = 3, pairs: int = 40
) -> dict:  # type: ignore[no-untyped-def]
    """Every (round, thread count) runs in a fresh process, as a user runs one env: ``repeats``
    blocks of ``steps`` steps, the median block kept. The counts take turns round by round, so
    that a drift of a shared machine's speed touches them alike; a count's time is the median
    over rounds, its speed-up the median of its per-round ratios to the first count's. The
    paired speed-up: one more process per count, ``pairs`` block pairs of 1 and n threads
    (:func:`_paired`), the median ratio and its interquartile range."""
    import json
    import os
    import subprocess

    import numba

    top = numba.config.NUMBA_NUM_THREADS
    counts = []
    for n in threads:
        if n > top:
            print(f"skipping {n} threads: numba has {top} (NUMBA_NUM_THREADS)", file=sys.stderr)
        else:
            counts.append(n)
    here = Path(__file__).resolve()
    res: dict[int, list[dict]] = {n: [] for n in counts}
    for _ in range(rounds):
        for n in counts:
            cmd = [sys.executable, str(here), "--worker", str(n), "--batch", str(batch)]
            cmd += ["--steps", str(steps), "--repeats", str(repeats)]
            env = {**os.environ, "PYTHONPATH": str(here.parents[1])}
            out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env).stdout
            res[n].append(json.loads(out.strip().splitlines()[-1]))
    rows = []
    ref = res[counts[0]][-1]["obs_sha256"] if counts else None
    for n in counts:
        vec = [r["vector_s"] for r in res[n]]
        rows.append(
            {
                "threads": n,
                "batch": batch,
                "vector_step_ms": statistics.median(vec) * 1e3,
                "vector_steps_per_s": 1.0 / statistics.median(vec),
                "sim_step_ms": statistics.median(r["sim_s"] for r in res[n]) * 1e3,
                "episodes_ms": statistics.median(r["episodes_s"] for r in res[n]) * 1e3,
                "identical": "yes" if all(r["obs_sha256"] == ref for r in res[n]) else "NO",
                "rounds_ms": [round(v * 1e3, 3) for v in vec],
            }
        )
    if counts:
        b = res[counts[0]]
        for row, n in zip(rows, counts):
            row["speedup"] = statistics.median(x["vector_s"] / y["vector_s"] for x, y in zip(b, res[n]))
            row["sim_speedup"] = statistics.median(x["sim_s"] / y["sim_s"] for x, y in zip(b, res[n]))
            row["episodes_speedup"] = statistics.median(
                x["episodes_s"] / y["episodes_s"] for x, y in zip(b, res[n])
            )
        for row, n in zip(rows, counts):
            if n == 1:
                row["paired_speedup"], row["paired_iqr"], row["ceiling"] = 1.0, "-", 1.0
                continue
            cmd = [sys.executable, str(here), "--paired", str(n), "--batch", str(batch)]
            cmd += ["--steps", str(steps), "--repeats", str(pairs)]
            env = {**os.environ, "PYTHONPATH": str(here.parents[1])}
            out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env).stdout
            pairs_out = np.array(json.loads(out.strip().splitlines()[-1]))
            q1, q2, q3 = np.percentile(pairs_out[:, 0], [25, 50, 75])
            row["paired_speedup"], row["paired_iqr"] = float(q2), f"{q1:.2f}-{q3:.2f}"
            row["ceiling"] = float(np.median(pairs_out[:, 1]))
            row["paired_ratios"] = [round(r, 3) for r in pairs_out[:, 0]]
            row["ceiling_ratios"] = [round(r, 3) for r in pairs_out[:, 1]]
    return {
        "machine": machine(), "threads": rows, "steps": steps, "repeats": repeats, "rounds": rounds, "pairs": pairs,
    }  # fmt: skip


def _options(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--steps", type=int, default=40, help="env steps per timed block")
    ap.add_argument("--repeats", type=int, default=15, help="timed blocks per process")
    ap.add_argument("--rounds", type=int, default=3, help="processes per thread count, taking turns")
    ap.add_argument("--pairs", type=int, default=40, help="block pairs of the paired speed-up")
    ap.add_argument("--paired", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--worker", type=int, default=None, help=argparse.SUPPRESS)


def _run(a: argparse.Namespace) -> dict | None:
    """The measurement, or (``--worker``, ``--paired``: a child process) one JSON line printed."""
    if a.worker is not None:
        import json

        print(json.dumps(_worker(a.worker, a.batch, a.steps, a.repeats)))
        return None
    if a.paired is not None:
        import json

        print(json.dumps(_paired(a.paired, a.batch, a.steps, a.repeats)))
        return None
    return run(tuple(a.threads), a.batch, a.steps, a.repeats, a.rounds, a.pairs)


def main(argv: list[str] | None = None) -> dict:
    return cli_main(argv, __doc__, _run, lambda out: [table(out["threads"], COLUMNS)], _options)


if __name__ == "__main__":
    main()
