"""Soak: thousands of short randomised episodes on the vector env, memory flat, no error.

Two phases, each of at least 5,000 episodes (the issue asks for 1,000) with domain randomisation on:

* **persistent**: one vector env of 32 sub-environments (comm-delay preset with measurement
  and link dropouts) stepped with random actions through NEXT_STEP autoresets;
* **fresh**: a new vector env every round, drawn at random from every preset, with random
  horizons (0.2-1.0 s), dropouts, fault scales, action / reward / autoreset modes, splits.

The resident set size (``/proc/self/statm``) is measured after a warm-up round and a
``gc.collect()``, at the middle and the end of each phase. The total growth must stay below ``RSS_BOUND_MIB``
and the growth over the second half of each phase below ``LATE_BOUND_MIB``. The numbers are
printed and written as JSON to ``$MAS_RUKF_SOAK_REPORT`` when set (docs/reliability.md).
"""

from __future__ import annotations

import gc
import json
import os
import resource
import time
from typing import Any

import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import mas_rukf_env as mre
from mas_rukf_env.envs import OBS_HIGH, OBS_LOW, CovarianceTuningVectorEnv

pytestmark = pytest.mark.slow

EPISODES_PER_PHASE = 5000
RSS_BOUND_MIB = 16.0  # total growth after warm-up
LATE_BOUND_MIB = 4.0  # growth over the second half of each phase
_PAGE = os.sysconf("SC_PAGE_SIZE")


def rss_mib() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * _PAGE / 2**20


def _settle() -> float:
    gc.collect()
    gc.collect()
    return rss_mib()


def _actions(rng: np.random.Generator, venv: CovarianceTuningVectorEnv) -> np.ndarray:
    N, A = venv.num_envs, venv.n_agents
    C, D = venv.core.grid_shape
    mode = venv.action_mode
    if mode == "continuous":
        return rng.uniform(-1, 1, (N, A, 2)).astype(np.float32)
    if mode == "joint-cell":
        return rng.integers(0, C * D, size=N)
    return rng.integers(0, 5 if mode == "move" else C * D, size=(N, A))


def _check(obs: np.ndarray, rew: np.ndarray, infos: dict[str, Any]) -> None:
    assert obs.dtype == np.float32 and np.isfinite(obs).all()
    o = obs.reshape(obs.shape[0], -1, OBS_LOW.size)
    assert (o >= OBS_LOW).all() and (o <= OBS_HIGH).all()
    assert np.isfinite(rew).all()
    for k, v in infos.items():
        if isinstance(v, np.ndarray) and v.dtype.kind == "f":
            assert not np.isnan(v).any(), k
            assert k == "t_div" or np.isfinite(v).all(), k


def _run(venv: CovarianceTuningVectorEnv, rng: np.random.Generator, episodes: int, stats: dict) -> int:
    """Step ``venv`` until ``episodes`` sub-env episodes ended; returns how many ended."""
    done_total = 0
    while done_total < episodes:
        obs, rew, term, trunc, infos = venv.step(_actions(rng, venv))
        _check(obs, rew, infos)
        done_total += int(np.count_nonzero(term | trunc))
        stats["diverged"] += int(np.count_nonzero(term))
        stats["steps"] += venv.num_envs
    return done_total


def _fresh_env(rng: np.random.Generator) -> CovarianceTuningVectorEnv:
    names = mre.list_scenarios()
    name = names[int(rng.integers(len(names)))]
    horizon = float(rng.choice([0.2, 0.5, 1.0]))
    return CovarianceTuningVectorEnv(
        num_envs=int(rng.integers(4, 33)),
        scenario=name,
        action_mode=str(rng.choice(["move", "cell", "joint-cell", "continuous"])),
        reward_mode=str(rng.choice(["innovation", "nis", "error"])),
        autoreset_mode=AutoresetMode.SAME_STEP if rng.random() < 0.5 else AutoresetMode.NEXT_STEP,
        randomize=True,
        split=str(rng.choice(["train", "test"])),
        plant__horizon=horizon,
        measurement__dropout_prob=float(rng.uniform(0, 0.3)),
        fault__link_dropout_prob=float(rng.uniform(0, 0.3)),
        fault__scale=float(rng.uniform(0.5, 2.0)),
    )


def test_soak_memory_is_flat() -> None:
    rng = np.random.default_rng(20240611)
    stats: dict[str, Any] = {"diverged": 0, "steps": 0, "episodes": 0, "envs_created": 0}
    t0 = time.perf_counter()
    persistent = CovarianceTuningVectorEnv(
        num_envs=32,
        scenario="default/comm-delay",
        randomize=True,
        plant__horizon=0.5,
        measurement__dropout_prob=0.1,
        fault__link_dropout_prob=0.1,
    )
    persistent.reset(seed=0)
    # warm-up: compile, fill caches, allocate the arenas the steady state reuses
    _run(persistent, rng, 200, stats)
    for _ in range(8):
        env = _fresh_env(rng)
        env.reset(seed=int(rng.integers(2**31)))
        _run(env, rng, 2 * env.num_envs, stats)
        env.close()
    stats = {**stats, "diverged": 0, "steps": 0}
    rss0 = _settle()

    n = _run(persistent, rng, EPISODES_PER_PHASE // 2, stats)
    rss_half = _settle()
    n += _run(persistent, rng, EPISODES_PER_PHASE // 2, stats)
    stats["episodes"] += n
    persistent.close()
    del persistent
    rss1 = _settle()

    n_fresh = 0
    samples = []
    while n_fresh < EPISODES_PER_PHASE:
        env = _fresh_env(rng)
        env.reset(seed=int(rng.integers(2**31)))
        n_fresh += _run(env, rng, 2 * env.num_envs, stats)
        env.close()
        del env
        stats["envs_created"] += 1
        samples.append(rss_mib())
        if n_fresh >= EPISODES_PER_PHASE // 2 and "rss_fresh_half" not in stats:
            stats["rss_fresh_half"] = _settle()
    stats["episodes"] += n_fresh
    rss2 = _settle()
    rss_fresh_half = stats.pop("rss_fresh_half")
    report = {
        **stats,
        "episodes_persistent": n,
        "episodes_fresh": n_fresh,
        "rss_mib_before": round(rss0, 2),
        "rss_mib_persistent_half": round(rss_half, 2),
        "rss_mib_after_persistent": round(rss1, 2),
        "rss_mib_fresh_half": round(rss_fresh_half, 2),
        "rss_mib_after_fresh": round(rss2, 2),
        "rss_mib_growth": round(rss2 - rss0, 2),
        "rss_mib_fresh_samples_min_max": [round(min(samples), 2), round(max(samples), 2)],
        "max_rss_mib_getrusage": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 2),
        "bound_mib": RSS_BOUND_MIB,
        "seconds": round(time.perf_counter() - t0, 1),
    }
    print(json.dumps(report, indent=1))
    path = os.environ.get("MAS_RUKF_SOAK_REPORT")
    if path:
        with open(path, "w") as f:
            json.dump(report, f, indent=1)
    assert stats["episodes"] >= 2 * EPISODES_PER_PHASE
    assert rss1 - rss0 < RSS_BOUND_MIB, report
    assert rss2 - rss0 < RSS_BOUND_MIB, report
    assert rss1 - rss_half < LATE_BOUND_MIB and rss2 - rss_fresh_half < LATE_BOUND_MIB, report
