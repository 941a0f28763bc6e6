"""The RUKF wiring of Algorithms 1-2 around one period: which cells the grid UKF (the probe) and
the output filter use, and which filter is synchronised with which before and after the period.

One place for the rules that the env (:meth:`mas_rukf_env.envs.base.TuningCore.step`) and the
stepwise episode (``simulate._simulate_stepwise``) share; the compiled episode
(:func:`mas_rukf_env.core.episode.run_episode`) is their twin, tested equal bit for bit.

* ``literal`` (the paper as written): the grid UKF and the output filter both use the new cell
  s' = s + a; after the period the grid UKF restarts from the nominal UKF (Algorithm 1 line 20).
* ``safe`` (our default reading): the output filter keeps the learner's cell s, the grid UKF
  tries s + a_probe, starting from the output filter's posterior; a_probe is drawn from the
  scenario's ``probe`` stream: uniform over the 5 moves (``random-move``), uniform over the moves
  that stay on the grid and change the cell (``random-neighbour``), or "stay" (``none``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..config import ScenarioConfig
from . import grid as G
from . import sim
from .layout import NOM, OUT, PROBE
from .rng import NoiseStreams

__all__ = ["after_period", "before_period", "probe_moves"]


def probe_moves(cfg: ScenarioConfig, streams: Sequence[NoiseStreams], cells: np.ndarray) -> np.ndarray:
    """The safe wiring's probe moves ``(n, A)`` int from the cells ``(n, A, 2)`` the output
    filter keeps; one draw per agent from each scenario's ``probe`` stream (none for ``none``)."""
    n, A = cells.shape[:2]
    probe = cfg.tuning.probe
    if probe == "random-move":
        return np.stack([st.probe.integers(0, 5, size=A) for st in streams]).astype(np.int64)
    if probe == "random-neighbour":
        u = np.stack([st.probe.random(A) for st in streams])
        return G.neighbour_moves(cells, u, cfg.grid.shape)
    return np.full((n, A), 4, dtype=np.int64)


def before_period(cfg: ScenarioConfig, state: sim.SimState) -> sim.SimState:
    """safe: the grid UKF starts the period from the output filter's posterior."""
    return sim.sync_filter(state, PROBE, OUT) if cfg.tuning.mode == "safe" else state


def after_period(cfg: ScenarioConfig, state: sim.SimState) -> sim.SimState:
    """literal: the grid UKF restarts from the nominal UKF (Algorithm 1 line 20)."""
    return sim.sync_filter(state, PROBE, NOM) if cfg.tuning.mode == "literal" else state
