"""The tuners usable by name, as :mod:`mas_rukf_env.agents` exports them.

The table itself is :mod:`mas_rukf_env.tuners` (built-in entries, ``register_tuner`` and the
``mas_rukf_env.tuners`` entry points) and what a name is, :mod:`mas_rukf_env.resolver`; this
module keeps its names where they were.

``make_tuner(name)`` returns a fresh tuner and the ``action_mode`` of the env it runs in;
``simulate(cfg, name)``, ``mas-rukf simulate``, the dataset export (``mas-rukf dataset
--estimator``), ``mas-rukf evaluate``, ``mas-rukf reproduce`` and ``mas-rukf benchmark`` take
their tuners from there.

* ``rukf``, ``tabular-q``: :class:`TabularQTuner` (the safe or literal learner, as
  ``cfg.tuning`` says), ``"move"`` (``rukf``'s is the env twin of the compiled estimator
  ``simulate`` runs under that name);
* ``heuristic``: :class:`NisBandTuner`, ``"move"``;
* ``fixed:i,j``: :class:`FixedCellTuner` on cell (i, j), ``"cell"`` (also the compiled
  estimator's twin);
* ``random``: :class:`RandomTuner` (seed 0), ``"move"``;
* ``nearest-oracle``: :class:`NearestOracleTuner`, ``"cell"``.

Each tuner takes its default arguments. ``random`` moves like ``simulate(cfg, RandomTuner())``
(a random walk over the grid); ``nearest-oracle`` sets the cell nearest the true noise at once
rather than walking there.
"""

from __future__ import annotations

from mas_rukf_env.resolver import make_tuner
from mas_rukf_env.tuners import tuner_names

__all__ = ["TUNER_NAMES", "make_tuner"]

# the built-in names and the fixed:i,j pattern (tuner_names() adds the registered and plugin ones)
TUNER_NAMES: tuple[str, ...] = tuner_names(plugins=False)
