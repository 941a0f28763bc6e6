"""Compile every kernel into the cache now: ``mas-rukf warmup``, for container images and setup scripts.

A fresh cache costs the first process 45-55 s of compilation on a quiet 2-vCPU machine (a first
env step or a first ``simulate``; ``benchmarks/bench_startup.py``), and :func:`warmup` about 100 s
for every signature; after it a new process loads them in well under a second. Where
the cache is, and how to share one prebuilt cache between users, is in ``docs/install.md``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from .core._jit import COMPILE_LISTENERS, cache_info, cache_stats

__all__ = ["warmup"]


def warmup(progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run the compiled paths once (a built-in estimator's whole episode, a stepwise tuner, one
    step of each environment kind) and report where they are cached.

    ``progress``, when given, is called with one line per stage (with its signatures compiled
    and seconds) and one per signature as its compilation starts.

    Returns ``path`` (the cache directory, ``None`` for no cache), ``source``, ``writable``,
    ``key``, ``compiled`` and ``loaded`` (signatures compiled now and loaded from the cache),
    ``seconds`` and ``stages`` (name, signatures compiled, seconds).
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
    say = progress or (lambda line: None)
    cfg = get_scenario("default/uncertain-dynamics", plant__horizon=0.2)

    def episode() -> None:  # the compiled episode (every built-in estimator)
        simulate(cfg, "rukf", seed=0, record=False)

    def period_kernel() -> None:  # the per-period kernel behind sim.step and every env
        env = parallel_env(scenario=cfg)
        env.reset(seed=0)
        env.step(dict.fromkeys(env.agents, 4))

    def batch() -> None:  # a batch large enough for the parallel kernel (compiled with threads)
        n = max(2, sim.PARALLEL_MIN_BATCH)
        venv = CovarianceTuningVectorEnv(num_envs=n, scenario=cfg, action_mode="continuous")
        venv.reset(seed=0)
        venv.step(np.zeros((n, cfg.n_agents, 2)))

    def on_compile(name: str, sig: Any) -> None:
        say(f"  compiling {name}{tuple(sig)} ({time.perf_counter() - t0:.0f} s)")

    stages: list[tuple[str, int, float]] = []
    COMPILE_LISTENERS.append(on_compile)
    try:
        for k, (name, run) in enumerate(
            [
                ("the whole-episode kernel", episode),
                ("the per-period kernel", period_kernel),
                ("a batched step", batch),
            ]
        ):
            say(f"[{k + 1}/3] {name}")
            s0, c0 = time.perf_counter(), cache_stats()["compiled"]
            run()
            stages.append((name, cache_stats()["compiled"] - c0, time.perf_counter() - s0))
            say(f"[{k + 1}/3] {name}: {stages[-1][1]} signatures compiled in {stages[-1][2]:.1f} s")
    finally:
        COMPILE_LISTENERS.remove(on_compile)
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
        "stages": stages,
    }
