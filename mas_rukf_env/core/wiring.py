"""The RUKF wiring of Algorithms 1-2 around one period: which cells the grid UKF (the probe) and
the output filter use, and which filter is synchronised with which before and after the period.

One place for the rules that the env (:meth:`mas_rukf_env.envs.base.TuningCore.step`) and the
tests' stepwise episode (``tests/core/stepwise.py``) share; the compiled episode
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

__all__ = ["after_period", "before_period", "moves_from_draw", "probe_draw", "probe_moves"]


def probe_draw(cfg: ScenarioConfig, gen: np.random.Generator, size: tuple[int, ...]) -> np.ndarray | None:
    """The safe wiring's raw probe draws of ``size`` (``(A,)`` per period) from one ``probe``
    stream: ints in [0, 5) (``random-move``), uniforms (``random-neighbour``), ``None`` (``none``)."""
    if cfg.tuning.probe == "random-move":
        return gen.integers(0, 5, size=size)
    if cfg.tuning.probe == "random-neighbour":
        return gen.random(size)
    return None


def moves_from_draw(cfg: ScenarioConfig, raw: np.ndarray | None, cells: np.ndarray) -> np.ndarray:
    """The probe moves ``(n, A)`` int from the raw draws ``(n, A)`` of :func:`probe_draw` and the
    cells ``(n, A, 2)`` the output filter keeps."""
    if raw is None:
        return np.full(cells.shape[:2], 4, dtype=np.int64)
    if cfg.tuning.probe == "random-neighbour":
        return G.neighbour_moves(cells, raw, cfg.grid.shape)
    return raw.astype(np.int64, copy=False)


def probe_moves(cfg: ScenarioConfig, streams: Sequence[NoiseStreams], cells: np.ndarray) -> np.ndarray:
    """The safe wiring's probe moves ``(n, A)`` int from the cells ``(n, A, 2)`` the output
    filter keeps; one draw per agent from each scenario's ``probe`` stream (none for ``none``)."""
    A = cells.shape[1]
    if cfg.tuning.probe not in ("random-move", "random-neighbour"):
        return moves_from_draw(cfg, None, cells)
    raw = np.stack([probe_draw(cfg, st.probe, (A,)) for st in streams])  # type: ignore[misc]
    return moves_from_draw(cfg, raw, cells)


def before_period(
    cfg: ScenarioConfig, state: sim.SimState, inplace: bool = False, rows: np.ndarray | None = None
) -> sim.SimState:
    """safe: the grid UKF starts the period from the output filter's posterior (``inplace``,
    ``rows``: see :func:`~mas_rukf_env.core.sim.sync_filter`)."""
    return sim.sync_filter(state, PROBE, OUT, inplace, rows) if cfg.tuning.mode == "safe" else state


def after_period(
    cfg: ScenarioConfig, state: sim.SimState, inplace: bool = False, rows: np.ndarray | None = None
) -> sim.SimState:
    """literal: the grid UKF restarts from the nominal UKF (Algorithm 1 line 20)."""
    return sim.sync_filter(state, PROBE, NOM, inplace, rows) if cfg.tuning.mode == "literal" else state
