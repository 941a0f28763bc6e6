"""The compile child: ``python -m mas_rukf_env.core._compile_worker`` compiles the ``(module,
name, signature)`` jobs it reads from its stdin into the kernel cache (``--helpers``: the
helpers ``mas-rukf warmup`` records, from the package's own :data:`HELPERS_FILE`).

The child process of :mod:`._interp`'s background compiler, started isolated from the current
folder (:mod:`mas_rukf_env._child`). Its stdin is a stream of pickled job lists (one per batch,
never a file: nothing in the temp folder for another user to replace); after each list it
writes one line to stdout, ``ok`` or ``error <reason>``, and it exits at the end of the stream.
So when the parent exits, the stream ends after what the parent had asked so far, and the child
finishes every one of those jobs first (:func:`serve`).
"""

from __future__ import annotations

import importlib
import pickle
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import Any, BinaryIO, TextIO

__all__ = ["HELPERS_FILE", "compile_helpers", "compile_jobs", "serve"]

_CORE = __package__ or "mas_rukf_env.core"  # (run as ``__main__``, ``__name__`` says nothing)

HELPERS_FILE = Path(__file__).resolve().parent.parent / "data" / "warmup_helpers.pkl"
"""The kernels' helpers and their signatures, as a cold whole-episode compilation asked for
them, in reverse: ``python -m mas_rukf_env.warmup --record-helpers`` writes it."""


def compile_jobs(jobs: Iterable[tuple[str, str, tuple[Any, ...]]], skip_stale: bool = False) -> int:
    """Compile each ``(module, name, signature)`` job that has no machine code here yet (loaded
    from the cache when it holds it); returns how many were new. ``skip_stale``: pass over a
    job whose function is gone or whose signature no longer types (a recorded list from older
    sources) instead of raising."""
    from numba.extending import is_jitted

    done = 0
    for module, name, sig in jobs:
        if not module.startswith(_CORE + "."):
            raise LookupError(f"{module}.{name}: not a module of the core")
        disp = getattr(importlib.import_module(module), name, None)
        if disp is None or not is_jitted(disp):
            if skip_stale:
                continue
            raise LookupError(f"{module}.{name}: not a compiled function")
        if disp.overloads.get(tuple(sig)) is not None:
            continue
        try:
            disp.compile(sig)
        except Exception:
            if not skip_stale:
                raise
            continue
        done += 1
    return done


def compile_helpers() -> int:
    """The kernels' helpers, the last-compiled first (:data:`HELPERS_FILE`): a second worker
    compiles them from the far end while the first compiles the whole episode, which then loads
    them from the cache instead of compiling them after the others (its chain is the warmup's
    critical path). A signature the sources no longer have compiles for nothing, or fails and is
    skipped; the cache's contents are the same either way. Returns how many compiled."""
    try:
        with open(HELPERS_FILE, "rb") as f:
            jobs = pickle.load(f)["jobs"]
    except Exception as exc:
        print(f"  no recorded helpers ({type(exc).__name__}: {exc})", file=sys.stderr, flush=True)
        return 0
    return compile_jobs(jobs, skip_stale=True)


def _say(out: TextIO, line: str) -> None:
    try:
        out.write(line + "\n")
        out.flush()
    except (BrokenPipeError, OSError, ValueError):
        pass  # the parent has exited: go on with the jobs it sent


def serve(stdin: BinaryIO, stdout: TextIO) -> int:
    """Compile each pickled job list read from ``stdin`` until its end, answering one line per
    list on ``stdout``; a list that fails is answered ``error ...`` and the next one is read."""
    while True:
        try:
            jobs = pickle.load(stdin)
        except EOFError:
            return 0
        try:
            compile_jobs(jobs)
        except Exception as exc:
            _say(stdout, f"error {type(exc).__name__}: {exc}".replace("\n", " "))
        else:
            _say(stdout, "ok")


def main(argv: list[str]) -> int:
    """Serve the jobs of stdin (:func:`serve`); ``--helpers``: :func:`compile_helpers`."""
    if argv == ["--helpers"]:
        compile_helpers()
        return 0
    if argv:
        print(f"usage: python -m {_CORE}._compile_worker [--helpers] (jobs on stdin)", file=sys.stderr)
        return 2
    return serve(sys.stdin.buffer, sys.stdout)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
