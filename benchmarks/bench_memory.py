"""Memory: the peak RSS of a B = 1024 batch, and RSS over many B = 1 episode resets.

* Peak: a fresh process builds ``sim.init`` for 1024 scenarios of ``default/uncertain-dynamics``
  and runs ``--periods`` ``sim.step`` calls; its peak RSS (``ru_maxrss``) is compared with the
  same process stopped before the batch (the interpreter, numpy, numba and the loaded kernel).
* Flat: one process runs ``--episodes`` episodes of B = 1 (``sim.init`` then ``--steps``
  periods of ``sim.step``, as an env's reset and steps do) and a compiled ``simulate`` episode
  every tenth reset, sampling its RSS; a leak would show as growth after the first samples.

    python benchmarks/bench_memory.py [--episodes 1000] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import ROOT, cli_main, machine, table

PEAK = r"""
import json, resource, sys
import numpy as np
import mas_rukf_env as mre
from mas_rukf_env.core import grid as G, sim
from mas_rukf_env.core.rng import make_streams
B, periods = int(sys.argv[1]), int(sys.argv[2])
cfg = mre.get_scenario("default/uncertain-dynamics")
s1 = [make_streams(0)]
st = sim.init(cfg, s1)
cells = np.broadcast_to(np.array([2, 1]), (1, cfg.n_agents, 2))
Q, R = G.cell_matrices(cfg.grid, cells)
sim.step(st, sim.FilterChoice(Q, R, Q, R), s1, cfg)  # load the kernel
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
if B > 0:
    streams = [make_streams(s) for s in range(B)]
    st = sim.init(cfg, streams)
    cells = np.broadcast_to(np.array([2, 1]), (B, cfg.n_agents, 2))
    Q, R = G.cell_matrices(cfg.grid, cells)
    for _ in range(periods):
        st, out = sim.step(st, sim.FilterChoice(Q, R, Q, R), streams, cfg, record=True)
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"base_mib": base / 1024, "peak_mib": peak / 1024}))
"""

FLAT = r"""
import json, sys
import numpy as np
import mas_rukf_env as mre
from mas_rukf_env.core import grid as G, sim
from mas_rukf_env.core.rng import make_streams

def rss_mib():
    with open("/proc/self/status") as f:
        for ln in f:
            if ln.startswith("VmRSS:"):
                return int(ln.split()[1]) / 1024
    return float("nan")

episodes, steps = int(sys.argv[1]), int(sys.argv[2])
cfg = mre.get_scenario("default/uncertain-dynamics")
short = mre.get_scenario("default/uncertain-dynamics", plant__horizon=1.0)
cells = np.broadcast_to(np.array([2, 1]), (1, cfg.n_agents, 2))
Q, R = G.cell_matrices(cfg.grid, cells)
choice = sim.FilterChoice(Q, R, Q, R)
samples = []
for e in range(episodes):
    streams = [make_streams(e)]
    st = sim.init(cfg, streams)
    for _ in range(steps):
        st, out = sim.step(st, choice, streams, cfg)
    if e % 10 == 0:
        mre.simulate(short, "rukf", seed=e)
    if e % max(1, episodes // 20) == 0 or e == episodes - 1:
        samples.append((e + 1, rss_mib()))
print(json.dumps({"samples": samples}))
"""


def _run(snippet: str, *args: object) -> dict:
    env = dict(os.environ, NUMBA_NUM_THREADS="1")
    out = subprocess.run(
        [sys.executable, "-c", snippet, *map(str, args)],
        capture_output=True,
        text=True,
        env=env,
        check=True,
        cwd=ROOT,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def run(batch: int = 1024, periods: int = 5, episodes: int = 1000, steps: int = 5) -> dict:
    peak = _run(PEAK, batch, periods)
    flat = _run(FLAT, episodes, steps)
    s = flat["samples"]
    after_warm = [m for _, m in s[2:]] or [m for _, m in s]
    return {
        "machine": machine(),
        "peak": {
            "batch": batch,
            "periods": periods,
            **peak,
            "batch_mib": peak["peak_mib"] - peak["base_mib"],
        },
        "flat": {
            "episodes": episodes,
            "steps_per_episode": steps,
            "samples": s,
            "growth_mib": max(after_warm) - min(after_warm),
        },
    }


def _options(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--periods", type=int, default=5)
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--steps", type=int, default=5, help="sim.step periods per B = 1 episode")


def _show(out: dict) -> list[str]:
    p, f = out["peak"], out["flat"]
    return [
        f"B = {p['batch']} batch ({p['periods']} periods, records on): peak RSS {p['peak_mib']:.0f} MiB "
        f"({p['base_mib']:.0f} MiB before the batch: the batch adds {p['batch_mib']:.0f} MiB)",
        table(
            [{"episodes": e, "rss": m} for e, m in f["samples"]],
            [("episodes", "episodes", "d"), ("rss", "RSS MiB", ".1f")],
        ),
        f"RSS range after the first samples: {f['growth_mib']:.2f} MiB over {f['episodes']} episodes",
    ]


def main(argv: list[str] | None = None) -> dict:
    return cli_main(argv, __doc__, lambda a: run(a.batch, a.periods, a.episodes, a.steps), _show, _options)


if __name__ == "__main__":
    main()
