"""Start-up cost of a fresh process: cold (empty numba cache: everything compiles) and warm.

Each case runs in a new interpreter with ``MAS_RUKF_CACHE_DIR`` pointing at a temporary folder
(empty for the cold start, filled by it for the warm start) and times: ``import mas_rukf_env``,
the first ``simulate(default/uncertain-dynamics, rukf)`` (compiles or loads the kernel and the
compiled episode), a first ``sim.step`` (the kernel's Python entry), a second episode and a
first PettingZoo env step. A third process starts cold with an env step (an RL user who never
calls ``simulate``: the compiled episode is not compiled), and a last one with a 16-scenario
vector env on 2 threads. Every first call compiles in the caller (the plain-Python twins that
once ran meanwhile were removed: ``benchmarks/bench_twins.py``).

    python benchmarks/bench_startup.py [--json out.json]
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import ROOT, cli_main, machine, table

SNIPPET = r"""
import json, time
t0 = time.perf_counter()
import numpy as np
import mas_rukf_env as mre
from mas_rukf_env.core import grid as G, sim
from mas_rukf_env.core.rng import make_streams
t1 = time.perf_counter()
mre.simulate("default/uncertain-dynamics", "rukf", seed=0, record=False)
t2 = time.perf_counter()
cfg = mre.get_scenario("default/uncertain-dynamics")
streams = [make_streams(0)]
s = sim.init(cfg, streams)
Q, R = G.cell_matrices(cfg.grid, np.broadcast_to(np.array([2, 1]), (1, cfg.n_agents, 2)))
sim.step(s, sim.FilterChoice(Q, R, Q, R), streams, cfg)
t3 = time.perf_counter()
mre.simulate("default/uncertain-dynamics", "rukf", seed=1, record=False)
t4 = time.perf_counter()
env = mre.parallel_env()
env.reset(seed=0)
env.step({a: 4 for a in env.agents})
t5 = time.perf_counter()
print(json.dumps({"import_s": t1 - t0, "first_episode_s": t2 - t1, "first_step_s": t3 - t2,
                  "second_episode_s": t4 - t3, "first_env_step_s": t5 - t4}))
"""

# an RL user's first process: an env step before any simulate (the per-period kernel and the
# env's helpers compile; the compiled episode does not)
_ENV_FIRST = r"""
import json, time
t0 = time.perf_counter()
import mas_rukf_env as mre
t1 = time.perf_counter()
env = mre.parallel_env()
env.reset(seed=0)
env.step({a: 4 for a in env.agents})
t2 = time.perf_counter()
"""
ENV_SNIPPET = (
    _ENV_FIRST
    + r"""
print(json.dumps({"import_s": t1 - t0, "first_env_step_s": t2 - t1}))
"""
)


VECTOR_SNIPPET = r"""
import json, time
t0 = time.perf_counter()
import gymnasium as gym
import mas_rukf_env as mre
t1 = time.perf_counter()
env = gym.make_vec(mre.ENV_ID, num_envs=16, vectorization_mode="vector_entry_point")
env.reset(seed=0)
env.action_space.seed(0)
env.step(env.action_space.sample())
t2 = time.perf_counter()
print(json.dumps({"import_s": t1 - t0, "first_env_step_s": t2 - t1}))
"""


def _start(cache_dir: str, snippet: str = SNIPPET, threads: str = "1") -> dict:
    env = dict(os.environ, MAS_RUKF_CACHE_DIR=cache_dir, NUMBA_CACHE_DIR=cache_dir, NUMBA_NUM_THREADS=threads)
    env.pop("MAS_RUKF_INTERPRET", None)
    out = subprocess.run(
        [sys.executable, "-c", snippet], capture_output=True, text=True, env=env, check=True, cwd=ROOT
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def run() -> dict:
    with tempfile.TemporaryDirectory() as d:
        cold = _start(d)
        warm = _start(d)
    with tempfile.TemporaryDirectory() as d:
        env_first = _start(d, ENV_SNIPPET)
    with tempfile.TemporaryDirectory() as d:
        vec = _start(d, VECTOR_SNIPPET, threads="2")
    rows = [
        {"start": "cold (empty cache), compiler first", **cold},
        {"start": "warm (cache hit)", **warm},
        {"start": "cold, env step first, compiler first", **env_first},
        {"start": "cold, vector env 16 on 2 threads", **vec},
    ]
    return {"machine": machine(), "startup": rows}


COLUMNS = [
    ("start", "start", ""),
    ("import_s", "import s", ".2f"),
    ("first_episode_s", "1st episode s", ".2f"),
    ("first_step_s", "1st sim.step s", ".3f"),
    ("second_episode_s", "2nd episode s", ".3f"),
    ("first_env_step_s", "1st env step s", ".3f"),
]


def main(argv: list[str] | None = None) -> dict:
    return cli_main(argv, __doc__, lambda a: run(), lambda out: [table(out["startup"], COLUMNS)])


if __name__ == "__main__":
    main()
