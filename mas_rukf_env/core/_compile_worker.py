"""``python -m mas_rukf_env.core._compile_worker JOBS``: compile the ``(module, name,
signature)`` jobs pickled in the file ``JOBS`` into the kernel cache (``--helpers``: the
helpers ``mas-rukf warmup`` records).

The child process of :mod:`._interp`'s background compiler: its parent runs the functions as
plain Python meanwhile and loads the machine code from the cache when this process exits.
"""

from __future__ import annotations

import importlib
import pickle
import sys
from collections.abc import Iterable
from typing import Any


def compile_jobs(jobs: Iterable[tuple[str, str, tuple[Any, ...]]], skip_stale: bool = False) -> int:
    """Compile each ``(module, name, signature)`` job that has no machine code here yet (loaded
    from the cache when it holds it); returns how many were new. ``skip_stale``: pass over a
    job whose function is gone or whose signature no longer types (a recorded list from older
    sources) instead of raising."""
    from numba.core.dispatcher import Dispatcher

    done = 0
    for module, name, sig in jobs:
        disp = getattr(importlib.import_module(module), name, None)
        if not isinstance(disp, Dispatcher):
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


def main(argv: list[str]) -> int:
    """Compile the jobs of file ``argv[0]``; 0 when every one compiled. ``--helpers``: the
    helpers ``mas-rukf warmup`` records, the last-asked first (a stale one is skipped)."""
    if argv == ["--helpers"]:
        from ..warmup import compile_helpers

        compile_helpers()
        return 0
    with open(argv[0], "rb") as f:
        compile_jobs(pickle.load(f))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
