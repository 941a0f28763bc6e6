"""Exceptions of the package."""

from __future__ import annotations

__all__ = ["UnknownArgumentError"]


class UnknownArgumentError(TypeError, ValueError):
    """An unknown keyword argument of an environment or :func:`~mas_rukf_env.get_scenario`, or an
    unknown ``reset(options=...)`` key.

    A ``TypeError``, as Python raises for an unexpected keyword argument (trainers such as TorchRL's
    ``GymEnv`` pass optional keywords, ``frameskip=1``, and retry without them on a ``TypeError``),
    and a ``ValueError``, which these errors were before, so that existing ``except ValueError``
    callers keep working.
    """
