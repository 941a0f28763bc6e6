"""Exceptions of the package."""

from __future__ import annotations

__all__ = ["TunerError", "UnknownArgumentError"]


class UnknownArgumentError(TypeError, ValueError):
    """An unknown keyword argument of an environment or :func:`~mas_rukf_env.get_scenario`, or an
    unknown ``reset(options=...)`` key.

    A ``TypeError``, as Python raises for an unexpected keyword argument (trainers such as TorchRL's
    ``GymEnv`` pass optional keywords, ``frameskip=1``, and retry without them on a ``TypeError``),
    and a ``ValueError``, which these errors were before, so that existing ``except ValueError``
    callers keep working.
    """


class TunerError(Exception):
    """A tuner broke the benchmark's contract: it peeked at the simulator's truth
    (:class:`~mas_rukf_env.envs.view.PeekError`) or took longer than the per-decision limit. The
    command line reports it in one line, naming the tuner, not as a traceback."""
