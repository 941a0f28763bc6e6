"""Compile every kernel into the cache now: ``mas-rukf warmup``, for container images and setup scripts.

A fresh cache costs the first process 45-60 s of compilation on a quiet 2-core machine (a first
env step, ``benchmarks/bench_twins.py``, or a first ``simulate``); after :func:`warmup` a new process
loads every kernel in well under a second. With ``jobs=2`` (``mas-rukf warmup``'s default on a
machine with two or more cores) two worker processes fill the same cache side by side: one
compiles the whole-episode kernel, the other the per-period kernel and a batched step. A last
pass in this process loads every stage (and compiles whatever a worker's save lost). Where the
cache is, and how to share one prebuilt cache between users, is in ``docs/install.md``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

from . import _child
from .core._jit import COMPILE_LISTENERS, INTERPRET_VAR, SAVE_LOCK, cache_info, cache_stats

__all__ = ["STAGES", "warmup"]


def _config() -> Any:
    from .scenarios import get_scenario

    return get_scenario("default/uncertain-dynamics", plant__horizon=0.2)


def _episode() -> None:
    """The compiled episode (every built-in estimator)."""
    from .simulate import simulate

    simulate(_config(), "rukf", seed=0, record=False)


def _period_kernel() -> None:
    """The per-period kernel behind ``sim.step`` and every env."""
    from .envs.parallel import parallel_env

    env = parallel_env(scenario=_config())
    env.reset(seed=0)
    env.step(dict.fromkeys(env.agents, 4))


def _batch() -> None:
    """A batch large enough for the parallel kernel (compiled with threads)."""
    import numpy as np

    from .core import sim
    from .envs.vector import CovarianceTuningVectorEnv

    cfg = _config()
    n = max(2, sim.PARALLEL_MIN_BATCH)
    venv = CovarianceTuningVectorEnv(num_envs=n, scenario=cfg, action_mode="continuous")
    venv.reset(seed=0)
    venv.step(np.zeros((n, cfg.n_agents, 2)))


STAGES: tuple[tuple[str, Callable[[], object]], ...] = (
    ("the whole-episode kernel", _episode),
    ("the per-period kernel", _period_kernel),
    ("a batched step", _batch),
)
"""What :func:`warmup` runs: (name, function)."""

_MAIN_STAGES = (0, 1, 2)
# the stages each worker runs when jobs > 1: the compiled episode alone (the longest chain);
# the per-period kernel and the batched step
_WORKER_STAGES = ((0,), (1, 2))


def _run_stages(
    indices: tuple[int, ...], say: Callable[[str], None], t0: float, verbose: bool, quiet_loads: bool = False
) -> list[tuple[str, int, float]]:
    """Run ``STAGES[k]`` for each of ``indices``; ``say`` one line as each ends (with
    ``quiet_loads``, only if it compiled anything), and with ``verbose`` one as it starts and one
    per signature as its compilation starts."""

    def on_compile(name: str, sig: Any) -> None:
        say(f"  compiling {name}{tuple(sig)} ({time.perf_counter() - t0:.0f} s)")

    stages: list[tuple[str, int, float]] = []
    if verbose:
        COMPILE_LISTENERS.append(on_compile)
    try:
        for pos, k in enumerate(indices, 1):
            name, run = STAGES[k]
            if verbose:
                say(f"[{pos}/{len(indices)}] {name}")
            s0, c0 = time.perf_counter(), cache_stats()["compiled"]
            run()
            done = cache_stats()["compiled"] - c0
            stages.append((name, done, time.perf_counter() - s0))
            if verbose or done or not quiet_loads:
                say(f"[{pos}/{len(indices)}] {name}: {done} signatures compiled in {stages[-1][2]:.1f} s")
    finally:
        if verbose:
            COMPILE_LISTENERS.remove(on_compile)
    return stages


def _workers(cache: str, say: Callable[[str], None], verbose: bool = False) -> list[dict[str, Any]]:
    """Run the stages in worker processes side by side, each filling the keyed folder ``cache``
    (given to them as ``MAS_RUKF_CACHE_DIR``, an absolute path), isolated from the current folder
    (:mod:`._child`); their progress lines come through ``say`` with the worker's number.
    Returns each worker's summary."""
    procs = []
    for indices in _WORKER_STAGES:
        cmd = _child.command("mas_rukf_env.warmup", *(["--verbose"] if verbose else []), *map(str, indices))
        env = {
            **{k: v for k, v in os.environ.items() if k != INTERPRET_VAR},  # (warned here)
            "MAS_RUKF_CACHE_DIR": os.path.dirname(os.path.abspath(cache)),
        }
        procs.append(
            subprocess.Popen(
                cmd,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
                env=env,
                cwd=_child.child_cwd(),
            )
        )

    def relay(w: int, stream: Any) -> None:
        for line in stream:
            say(f"  worker {w + 1}: {line.rstrip()}")

    relays = [threading.Thread(target=relay, args=(w, p.stderr), daemon=True) for w, p in enumerate(procs)]
    for t in relays:
        t.start()
    out = []
    for w, p in enumerate(procs):
        assert p.stdout is not None
        stdout = p.stdout.read()  # the summary line only; stderr goes through relay()
        p.stdout.close()
        p.wait()
        relays[w].join()
        if p.stderr is not None:
            p.stderr.close()
        if p.returncode != 0:
            raise RuntimeError(
                f"warmup worker {w + 1} (stages {_WORKER_STAGES[w]}) failed: exit status {p.returncode}"
            )
        out.append(json.loads(stdout.strip().splitlines()[-1]))
    return out


def warmup(
    progress: Callable[[str], None] | None = None, jobs: int = 1, verbose: bool = False
) -> dict[str, Any]:
    """Run the compiled paths once (a built-in estimator's whole episode, one step of each
    environment kind) and report where they are cached.

    ``progress``, when given, is called with one line as each stage ends (with its signatures
    compiled and seconds; after the workers, only for a stage that still compiled anything), and
    with ``verbose`` also as each starts and once per signature as its compilation starts
    (``mas-rukf warmup`` prints under ten lines, ``--verbose`` a hundred). ``jobs=2`` first runs the
    stages in two worker processes side by side (only with a writable cache, without which
    their work would be lost, and where the cache's save lock exists: not on Windows), then
    every stage here, which then loads from the cache.

    Returns ``path`` (the cache directory, ``None`` for no cache), ``source``, ``writable``,
    ``key``, ``compiled`` and ``loaded`` (signatures compiled now and loaded from the cache, by
    this process and its workers), ``seconds``, ``stages`` (name, signatures compiled, seconds,
    of this process) and ``workers`` (each worker's ``compiled``, ``seconds`` and ``stages``).
    """
    loc = cache_info()
    before = cache_stats()
    t0 = time.perf_counter()
    say = progress or (lambda line: None)
    workers: list[dict[str, Any]] = []
    # without the save lock two workers' saves could mix up their files
    if jobs > 1 and SAVE_LOCK and loc.path is not None and loc.writable:
        say(
            f"compiling in {len(_WORKER_STAGES)} worker processes side by side "
            "(about a minute on an empty cache on 2 cores; a line as each stage ends)"
        )
        workers = _workers(loc.path, say, verbose)
        say(f"workers done in {time.perf_counter() - t0:.1f} s; loading every stage here")
    stages = _run_stages(_MAIN_STAGES, say, t0, verbose, quiet_loads=bool(workers))
    after = cache_stats()
    return {
        "path": loc.path,
        "source": loc.source,
        "writable": loc.writable,
        "key": loc.key,
        "tried": [list(t) for t in loc.tried],
        "compiled": after["compiled"] - before["compiled"] + sum(w["compiled"] for w in workers),
        "loaded": after["loaded"] - before["loaded"],
        "seconds": time.perf_counter() - t0,
        "stages": stages,
        "workers": workers,
    }


def _worker_main(argv: list[str]) -> int:
    """``python -m mas_rukf_env.warmup [--verbose] 0 2``: run those stages, progress on stderr, a JSON
    summary as the last line of stdout (what :func:`warmup`'s workers run)."""
    verbose = "--verbose" in argv
    indices = tuple(int(a) for a in argv if a != "--verbose")
    t0 = time.perf_counter()
    before = cache_stats()["compiled"]
    stages = _run_stages(indices, lambda line: print(line, file=sys.stderr, flush=True), t0, verbose)
    summary = {
        "compiled": cache_stats()["compiled"] - before,
        "seconds": time.perf_counter() - t0,
        "stages": stages,
    }
    print(json.dumps(summary), flush=True)
    return 0


_GONE = {
    "HELPERS_FILE": "the recorded helpers (warmup_helpers.pkl) are gone: worker 2 compiles the per-period "
    "stages instead",
    "compile_helpers": "the recorded helpers (warmup_helpers.pkl) are gone: it compiles nothing",
    "record_helpers": "the recorded helpers (warmup_helpers.pkl) are gone: it records nothing",
}


def _gone_helpers(*args: Any, **kwargs: Any) -> int:
    return 0


def __getattr__(name: str) -> Any:
    """The names of the removed helpers' pickle, for one release: each access warns
    (``DeprecationWarning``) and gives a no-op (``HELPERS_FILE``: a path that does not exist)."""
    if name not in _GONE:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    warnings.warn(
        f"mas_rukf_env.warmup.{name} is deprecated: {_GONE[name]}", DeprecationWarning, stacklevel=2
    )
    if name == "HELPERS_FILE":
        return Path(__file__).resolve().parent / "data" / "warmup_helpers.pkl"
    return _gone_helpers


if __name__ == "__main__":
    raise SystemExit(_worker_main(sys.argv[1:]))
