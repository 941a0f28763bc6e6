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


def main(argv: list[str]) -> int:
    """Compile the jobs of file ``argv[0]``; 0 when every one compiled. ``--helpers``: the
    helpers ``mas-rukf warmup`` records, the last-asked first (a stale one is skipped)."""
    if argv == ["--helpers"]:
        from ..warmup import _helpers

        _helpers()
        return 0
    with open(argv[0], "rb") as f:
        jobs = pickle.load(f)
    for module, name, sig in jobs:
        getattr(importlib.import_module(module), name).compile(sig)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
