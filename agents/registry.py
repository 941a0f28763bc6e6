"""The tuners usable by name: the one name-to-tuner table.

``make_tuner(name)`` returns a fresh tuner and the ``action_mode`` of the env it runs in; the
dataset export (``mas-rukf dataset --estimator``), ``mas-rukf evaluate`` and
``mas-rukf reproduce`` take their tuners from here.

* ``rukf``, ``tabular-q``: :class:`TabularQTuner` (the safe or literal learner, as
  ``cfg.tuning`` says), ``"move"``;
* ``heuristic``: :class:`NisBandTuner`, ``"move"``;
* ``fixed:i,j``: :class:`FixedCellTuner` on cell (i, j), ``"cell"``;
* ``random``: :class:`RandomTuner` (seed 0), ``"move"``;
* ``nearest-oracle``: :class:`NearestOracleTuner`, ``"cell"``.

Each tuner takes its default arguments. ``random`` moves like ``simulate(cfg, RandomTuner())``
(a random walk over the grid); ``nearest-oracle`` sets the cell nearest the true noise at once
rather than walking there.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from mas_rukf_env.simulate import fixed_cell

from .baselines import FixedCellTuner, NearestOracleTuner, RandomTuner
from .heuristic import NisBandTuner
from .tabular_q import TabularQTuner

__all__ = ["TUNER_NAMES", "make_tuner"]

# name: (a fresh tuner, the env's action mode)
_TUNERS: dict[str, tuple[Callable[[], Any], str]] = {
    "rukf": (TabularQTuner, "move"),
    "tabular-q": (TabularQTuner, "move"),
    "heuristic": (NisBandTuner, "move"),
    "random": (RandomTuner, "move"),
    "nearest-oracle": (NearestOracleTuner, "cell"),
}

TUNER_NAMES: tuple[str, ...] = (*_TUNERS, "fixed:i,j")


def make_tuner(name: str, arg: str = "name") -> tuple[Any, str]:
    """A fresh tuner for ``name`` (one of :data:`TUNER_NAMES`) and its action mode.

    ``arg`` names the caller's argument in the ``ValueError`` of an unknown name, which lists
    the valid names. The cell of ``fixed:i,j`` is checked against the grid at ``reset(env)``.
    """
    cell = fixed_cell(name, arg)
    if cell is not None:
        return FixedCellTuner(cell), "cell"
    if isinstance(name, str) and name in _TUNERS:
        factory, mode = _TUNERS[name]
        return factory(), mode
    raise ValueError(f"{arg}={name!r}: not a tuner name; must be one of {', '.join(TUNER_NAMES)}")
