"""The FilterPy-based reference loop against the kernel, on the same closed loop, in one run.

Both run ``default/uncertain-dynamics`` with 6 agents and the RUKF trio of filters per agent
(nominal UKF, grid UKF, output filter with fixed cells) for ``--steps`` plant steps from the
same initial state with the same noise draws: ``benchmarks/reference_loop.py`` (numpy plant and
controller, one FilterPy ``UnscentedKalmanFilter`` per agent and filter) and ``sim.step`` (the
fused kernel). The table gives us per filter-step (plant and controller included) and the
ratio; the largest trajectory difference shows that both computed the same loop.

    python benchmarks/bench_filterpy.py [--steps 100] [--json out.json]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import cli_main, machine, one_thread, table
from benchmarks.reference_loop import reference_run
from mas_rukf_env import get_scenario
from mas_rukf_env.core import grid as G
from mas_rukf_env.core import sim
from mas_rukf_env.core.rng import make_streams


def run(steps: int = 100, ref_repeats: int = 3, kernel_repeats: int = 30, seed: int = 3) -> dict:
    one_thread()
    cfg = get_scenario("default/uncertain-dynamics")
    A, T = cfg.n_agents, cfg.tuning.period
    n_per = -(-steps // T)
    steps = n_per * T
    Qo, Ro = G.cell_matrices(cfg.grid, np.broadcast_to(np.array([2, 1]), (1, A, 2)))
    Qp, Rp = G.cell_matrices(cfg.grid, np.broadcast_to(np.array([1, 2]), (1, A, 2)))
    choice = sim.FilterChoice(Qo, Ro, Qp, Rp)
    cp = sim.core_params(cfg)
    Q = np.stack([np.broadcast_to(cp.Qnom, (A, 4, 4)), Qp[0], Qo[0]])
    R = np.stack([np.broadcast_to(cp.Rnom, (A, 2, 2)), Rp[0], Ro[0]])

    def kernel_loop() -> tuple[np.ndarray, np.ndarray, float]:
        streams = [make_streams(seed)]
        s = sim.init(cfg, streams)
        xs, xhs = [], []
        t0 = time.perf_counter()
        for _ in range(n_per):
            s, o = sim.step(s, choice, streams, cfg, record=True)
            xs.append(o.x[0])
            xhs.append(o.x_hat[0])
        wall = time.perf_counter() - t0
        return np.concatenate(xs), np.concatenate(xhs), wall

    def reference() -> tuple[np.ndarray, np.ndarray, float]:
        streams = make_streams(seed)
        s0 = sim.init(cfg, [streams])
        wz = streams.process.standard_normal((steps, A, 4))  # = sim.step's per-period draws
        vz = streams.measurement.standard_normal((steps, A, 2))
        r = reference_run(cfg, s0, Q, R, wz, vz, steps, filters=(0, 1, 2))
        return r.x, r.x_hat, r.wall_time

    kernel_loop()  # warm-up
    k_runs = [kernel_loop() for _ in range(kernel_repeats)]
    r_runs = [reference() for _ in range(ref_repeats)]
    k_s = statistics.median(w for *_, w in k_runs)
    r_s = statistics.median(w for *_, w in r_runs)
    n_fs = steps * A * 3
    diff = max(np.abs(k_runs[0][0] - r_runs[0][0]).max(), np.abs(k_runs[0][1] - r_runs[0][1]).max())
    rows = [
        {
            "loop": "FilterPy + numpy (reference_loop.py)",
            "s": r_s,
            "us": r_s / n_fs * 1e6,
            "repeats": ref_repeats,
        },
        {"loop": "fused kernel (sim.step)", "s": k_s, "us": k_s / n_fs * 1e6, "repeats": kernel_repeats},
    ]
    return {
        "machine": machine(),
        "steps": steps,
        "filters": A * 3,
        "rows": rows,
        "ratio": r_s / k_s,
        "max_abs_diff": float(diff),
    }


COLUMNS = [
    ("loop", "loop", ""),
    ("repeats", "reps", "d"),
    ("s", "median s", ".4f"),
    ("us", "us/filter-step", ".3f"),
]


def _options(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--steps", type=int, default=100, help="plant steps (a multiple of the period)")
    ap.add_argument("--ref-repeats", type=int, default=3)


def _show(out: dict) -> list[str]:
    return [
        table(out["rows"], COLUMNS),
        f"FilterPy loop / kernel: {out['ratio']:.0f}x   largest |x, x_hat| difference: {out['max_abs_diff']:.1e}",
    ]


def main(argv: list[str] | None = None) -> dict:
    return cli_main(argv, __doc__, lambda a: run(a.steps, a.ref_repeats), _show, _options)


if __name__ == "__main__":
    main()
