"""A sweep job's process: ``python -m mas_rukf_env.train.job SWEEP_PID COMMAND [ARGS ...]``.

It starts a watchdog, then runs ``mas-rukf COMMAND ARGS``. The watchdog stops the job's own
process group when its sweep (``SWEEP_PID``, the parent) is gone, for example killed with
``kill -9``: SIGTERM first (``train`` writes a checkpoint at the next rollout start), SIGKILL a
minute later. :mod:`mas_rukf_env.train.sweep` starts every job through this module, so the sweep
never imports the command line (and the command line imports the sweep only to run it).
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time

__all__ = ["child_main"]

GRACE_S = 60.0  # between the watchdog's SIGTERM and its SIGKILL


def child_main(argv: list[str]) -> int:
    """Run ``mas-rukf ARGV[1:]`` under a watchdog of the sweep process ``ARGV[0]`` (a pid)."""
    parent = int(argv[0])

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        print(f"the sweep (pid {parent}) is gone: stopping this job", file=sys.stderr, flush=True)
        os.killpg(os.getpgrp(), signal.SIGTERM)
        time.sleep(GRACE_S)
        os.killpg(os.getpgrp(), signal.SIGKILL)

    if os.getppid() != parent:
        return 1
    threading.Thread(target=watch, daemon=True).start()
    from .cli import main

    return main(argv[1:])


if __name__ == "__main__":
    if len(sys.argv) < 3:
        sys.exit("usage: python -m mas_rukf_env.train.job SWEEP_PID COMMAND [ARGS ...]")
    sys.exit(child_main(sys.argv[1:]))
