"""Throughput of ``sim.step`` on a batch: B scenarios x A agents x 3 filters per call.

The scenario is ``default/uncertain-dynamics`` on a ring of A agents with one leader link
(``benchmarks.common.ring_scenario``); every scenario runs the RUKF trio (nominal UKF, grid UKF,
output filter) with its own random probe cells, from a state a few periods into the episode (each repeat steps
the same state: ``sim.step`` is pure). One core
(one numba thread); per (B, A) the median over repeats of one ``sim.step`` call (T = 10 plant
steps) and of the kernel call inside it. ``M filter-steps/s`` counts B x A x 3 x T per call.

    python benchmarks/bench_vector.py [--batches 1 16 64 256 1024] [--agents 6 24 96] [--json out.json]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import cli_main, machine, one_thread, ring_scenario, table
from mas_rukf_env.core import grid as G
from mas_rukf_env.core import sim
from mas_rukf_env.core.rng import make_streams


def _cell(cfg, B: int, seed: int) -> tuple[sim.FilterChoice, np.ndarray]:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(seed)
    A = cfg.n_agents
    C, D = cfg.grid.shape
    out = np.broadcast_to(np.array([2, 1]), (B, A, 2))  # a cell that keeps the loop converged
    probe = rng.integers(0, [C, D], size=(B, A, 2))
    Qo, Ro = G.cell_matrices(cfg.grid, out)
    Qp, Rp = G.cell_matrices(cfg.grid, probe)
    return sim.FilterChoice(Qo, Ro, Qp, Rp), probe


def measure(B: int, A: int, budget_s: float = 0.6, warm_periods: int = 3) -> dict:
    cfg = ring_scenario(A)
    T = cfg.tuning.period
    streams = [make_streams(s) for s in range(B)]
    state = sim.init(cfg, streams)
    choice, _ = _cell(cfg, B, 0)
    for _ in range(warm_periods):
        state, _ = sim.step(state, choice, streams, cfg)
    kernel_times: list[float] = []
    orig = sim.RUN_PERIOD

    def timed_kernel(*args):  # type: ignore[no-untyped-def]
        t0 = time.perf_counter()
        orig(*args)
        kernel_times.append(time.perf_counter() - t0)

    t0 = time.perf_counter()
    sim.step(state, choice, streams, cfg)
    est = time.perf_counter() - t0
    repeats = int(max(3, min(200, budget_s / max(est, 1e-9))))
    step_times = []
    sim.RUN_PERIOD = timed_kernel  # type: ignore[assignment]
    try:
        for _ in range(repeats):  # the same period from the same state: sim.step is pure
            t0 = time.perf_counter()
            new, _ = sim.step(state, choice, streams, cfg)
            step_times.append(time.perf_counter() - t0)
    finally:
        sim.RUN_PERIOD = orig
    live = float(np.mean(~new.diverged))
    fsteps = B * A * 3 * T * live
    st = statistics.median(step_times)
    kt = statistics.median(kernel_times)
    return {
        "B": B,
        "A": A,
        "repeats": repeats,
        "step_ms": st * 1e3,
        "kernel_ms": kt * 1e3,
        "overhead_pct": 100.0 * (st - kt) / st,
        "us_per_filter_step": st / fsteps * 1e6,
        "M_filter_steps_per_s": fsteps / st / 1e6,
        "kernel_M_filter_steps_per_s": fsteps / kt / 1e6,
        "live": live,
    }


def run(batches=(1, 16, 64, 256, 1024), agents=(6, 24, 96), budget_s: float = 0.6) -> dict:  # type: ignore[no-untyped-def]
    one_thread()
    measure(1, 6, budget_s=0.05)  # compile / load the cache
    rows = [measure(B, A, budget_s) for A in agents for B in batches]
    return {"machine": machine(), "vector": rows}


COLUMNS = [
    ("A", "agents", "d"),
    ("B", "batch", "d"),
    ("repeats", "reps", "d"),
    ("step_ms", "sim.step ms", ".3f"),
    ("kernel_ms", "kernel ms", ".3f"),
    ("overhead_pct", "python %", ".1f"),
    ("us_per_filter_step", "us/filter-step", ".3f"),
    ("M_filter_steps_per_s", "M filter-steps/s", ".2f"),
    ("kernel_M_filter_steps_per_s", "kernel M/s", ".2f"),
]


def _options(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 16, 64, 256, 1024])
    ap.add_argument("--agents", type=int, nargs="+", default=[6, 24, 96])
    ap.add_argument("--budget", type=float, default=0.6, help="seconds of repeats per (B, A)")


def main(argv: list[str] | None = None) -> dict:
    return cli_main(
        argv,
        __doc__,
        lambda a: run(tuple(a.batches), tuple(a.agents), a.budget),
        lambda out: [table(out["vector"], COLUMNS)],
        _options,
    )


if __name__ == "__main__":
    main()
