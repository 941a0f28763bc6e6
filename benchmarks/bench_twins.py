"""The plain-Python twins, decided by measurement: cold starts with and without them.

The twins (plain-Python copies of the compiled kernels that ran while a child process compiled,
``MAS_RUKF_INTERPRET=auto``) were removed after this measurement: ``benchmarks/data/twins.json``
holds its two rows, ``auto`` (with them, commit 725787c) and ``off`` (the caller compiles
first, the one path now). Run today, the script times the path there is (one row, ``off``).

Each case runs in a new interpreter on an empty cache (``MAS_RUKF_CACHE_DIR`` a fresh temporary
folder) and times:

* ``full speed``: an RL user's first process: a PettingZoo env, stepped until its steps run as
  machine code (the first step compiles them), then 100 steps;
* ``ppo 3000``: ``mas-rukf train --algo ppo --total-timesteps 3000`` (the whole process);
* ``eval 10``: ten episodes of a fixed-cell tuner through the env (``run_policy``).

    python benchmarks/bench_twins.py [--json out.json]
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import ROOT, cli_main, machine, table

FULL_SPEED = r"""
import time
t0 = time.perf_counter()
import mas_rukf_env as mre
env = mre.parallel_env()
env.reset(seed=0)
env.step({a: 4 for a in env.agents})
t1 = time.perf_counter()
n = 1
t2 = time.perf_counter()
for _ in range(100):
    env.step({a: 4 for a in env.agents})
    if not env.agents:
        env.reset(seed=0)
t3 = time.perf_counter()
print(f"RESULT first_step_s={t1 - t0} full_speed_s={t2 - t0} steps_before={n} then_100_s={t3 - t2}")
"""

EVAL = r"""
import mas_rukf_env as mre
from mas_rukf_env.agents import FixedCellTuner
from mas_rukf_env.policy_runner import run_policy
cfg = mre.get_scenario("default/uncertain-dynamics")
for s in range(10):
    run_policy(cfg, FixedCellTuner((2, 1)), seed=s)
print("RESULT")
"""


def _run(cmd: list[str], cwd: str = str(ROOT)) -> tuple[float, str]:
    """``cmd``'s wall time on an empty cache, and its ``RESULT`` line (empty if none); an empty
    ``cwd``: the temporary folder (a training's run folders go there)."""
    with tempfile.TemporaryDirectory() as d:
        env = dict(os.environ, MAS_RUKF_CACHE_DIR=d, NUMBA_CACHE_DIR=d)
        env.pop("MAS_RUKF_INTERPRET", None)
        t0 = time.perf_counter()
        out = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=cwd or d)
        wall = time.perf_counter() - t0
        if out.returncode != 0:
            raise RuntimeError(f"{cmd[:3]} failed:\n{out.stderr[-2000:]}")
        line = next((ln for ln in out.stdout.splitlines() if ln.startswith("RESULT")), "")
        return wall, line


def run() -> dict:
    """One row, ``mode`` ``off`` (the one path there is; ``auto`` rows are in twins.json)."""
    py = sys.executable
    wall, line = _run([py, "-c", FULL_SPEED])
    fields = dict(kv.split("=") for kv in line.split()[1:])
    row = {"mode": "off", **{k: float(v) for k, v in fields.items()}, "full_speed_process_s": wall}
    with tempfile.TemporaryDirectory() as runs:
        row["ppo3000_s"], _ = _run(
            [py, "-m", "mas_rukf_env.train.cli", "train", "--algo", "ppo", "--total-timesteps", "3000",
             "--runs-dir", runs, "--no-progress-bar", "--eval-episodes", "0"],
            cwd="",
        )  # fmt: skip
    row["eval10_s"], _ = _run([py, "-c", EVAL])
    print(row, flush=True)
    return {"machine": machine(), "twins": [row]}


COLUMNS = [
    ("mode", "mode", ""),
    ("first_step_s", "1st env step s", ".2f"),
    ("full_speed_s", "full speed after s", ".1f"),
    ("steps_before", "steps before", ".0f"),
    ("then_100_s", "then 100 steps s", ".2f"),
    ("ppo3000_s", "ppo 3000 steps s", ".1f"),
    ("eval10_s", "10 episodes s", ".1f"),
]


def main(argv: list[str] | None = None) -> dict:
    return cli_main(argv, __doc__, lambda a: run(), lambda out: [table(out["twins"], COLUMNS)])


if __name__ == "__main__":
    main()
