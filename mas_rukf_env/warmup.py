"""Compile every kernel into the cache now: ``mas-rukf warmup``, for container images and setup scripts.

A fresh cache costs the first process 30-60 s of compilation (the fused kernel and the
compiled episode); after :func:`warmup` a new process loads them in well under a second. Where
the cache is, and how to share one prebuilt cache between users, is in ``docs/install.md``.
"""

from __future__ import annotations

import time
from typing import Any

from .core._jit import cache_info, cache_stats

__all__ = ["warmup"]


def warmup() -> dict[str, Any]:
    """Run the compiled paths once (a built-in estimator's whole episode, a stepwise tuner, one
    step of each environment kind) and report where they are cached.

    Returns ``path`` (the cache directory, ``None`` for no cache), ``source``, ``writable``,
    ``key``, ``compiled`` and ``loaded`` (signatures compiled now and loaded from the cache) and
    ``seconds``.
    """
    import numpy as np

    from .core import sim
    from .envs.parallel import parallel_env
    from .envs.vector import CovarianceTuningVectorEnv
    from .scenarios import get_scenario
    from .simulate import simulate

    loc = cache_info()
    before = cache_stats()
    t0 = time.perf_counter()
    cfg = get_scenario("default/uncertain-dynamics", plant__horizon=0.2)
    simulate(cfg, "rukf", seed=0, record=False)  # the compiled episode (every built-in estimator)
    env = parallel_env(scenario=cfg)  # the per-period kernel behind sim.step and every env
    env.reset(seed=0)
    env.step(dict.fromkeys(env.agents, 4))
    # a batch large enough for the parallel kernel (compiled when numba has threads)
    n = max(2, sim.PARALLEL_MIN_BATCH)
    venv = CovarianceTuningVectorEnv(num_envs=n, scenario=cfg, action_mode="continuous")
    venv.reset(seed=0)
    venv.step(np.zeros((n, cfg.n_agents, 2)))
    after = cache_stats()
    return {
        "path": loc.path,
        "source": loc.source,
        "writable": loc.writable,
        "key": loc.key,
        "tried": [list(t) for t in loc.tried],
        "compiled": after["compiled"] - before["compiled"],
        "loaded": after["loaded"] - before["loaded"],
        "seconds": time.perf_counter() - t0,
    }
