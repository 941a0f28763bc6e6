"""Set up an adaptive filter the way a practitioner would: its start cell and forgetting factor.

Sage-Husa, VB-AKF and the AUKF started from the nominal covariances (``R_nominal = I`` against a
true R of 1e-3 to 1e-1) read the 5-10 s dynamics fault as measurement noise and lose the plant
(``docs/adaptive.md``). A practitioner starts them from a good constant (Q, R) and picks their
memory on data. :func:`tune_adaptive` does that on *training* episodes only: every
(forgetting factor, start cell) candidate runs on the same training seeds, and the candidates
are ranked by the rule that picks the best constant cell
(:func:`mas_rukf_env.train.study.selection.cell_scores`: survival, then the survivors' whole-episode
RMSE, then the time lost, then the index), so the tuned filter and the best constant are chosen
alike. The multiple-model banks (IMM, MMAE) start from every cell at once; for them the
scan picks the switching probability ``stay`` (IMM) or the probability floor (MMAE).

>>> setup = tune_adaptive(cfg, "vb-akf")        # doctest: +SKIP
>>> mre.simulate(setup.config, "vb-akf", seed=s)  # the tuned filter  # doctest: +SKIP
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from mas_rukf_env.train.study.selection import CellScore, cell_scores

from mas_rukf_env.config import ScenarioConfig
from mas_rukf_env.modes import ADAPTIVE_FILTERS, MULTIPLE_MODEL
from mas_rukf_env.simulate import simulate_many

__all__ = ["BANK_FACTORS", "FACTORS", "TRAIN_SEEDS", "AdaptiveSetup", "tune_adaptive"]

# the training seeds of every scan (the best-constant scan's 30000 + k); evaluation seeds
# (20000 + k, 50000 + k) are refused
TRAIN_SEEDS = range(30_000, 40_000)

# the memory parameter scanned per filter and its candidates: the effective memory
# 1 / (1 - b) of Sage-Husa and VB spans 20-200 measured steps, the AUKF's window the same
FACTORS: dict[str, tuple[str, tuple[float, ...]]] = {
    "sage-husa": ("b", (0.95, 0.98, 0.99, 0.995)),
    "vb-akf": ("rho", (0.95, 0.98, 0.99, 0.995)),
    "aukf": ("window", (20, 50, 100, 200)),
}

# the multiple-model banks start from every cell at once: only their switching / floor is
# scanned (a separate table: FACTORS' filters are the ones with a start cell, ``name@i,j``)
BANK_FACTORS: dict[str, tuple[str, tuple[float, ...]]] = {
    "imm": ("stay", (0.9, 0.98, 0.995, 0.999)),
    "mmae": ("prob_floor", (1e-4, 1e-3, 1e-2, 5e-2)),
}


@dataclass(frozen=True)
class AdaptiveSetup:
    """The chosen setup of one adaptive filter.

    ``config`` is the scenario with the filter's section set (``start_cell``, the factor);
    ``scores[f]`` are the :class:`~mas_rukf_env.train.study.selection.CellScore` of every start cell
    with factor ``f`` on the training seeds ``seeds``."""

    name: str
    field: str
    factor: float
    cell: tuple[int, int]
    config: ScenarioConfig
    seeds: tuple[int, ...]
    scores: dict[float, list[CellScore]]

    @property
    def best(self) -> CellScore:
        return next(s for s in self.scores[self.factor] if s.cell == self.cell)


def _with(
    cfg: ScenarioConfig, name: str, field: str, factor: float, cell: tuple[int, int] | None
) -> ScenarioConfig:
    value: Any = int(factor) if field == "window" else float(factor)
    if name in MULTIPLE_MODEL:
        section = MULTIPLE_MODEL[name].config
        return replace(cfg, **{section: replace(getattr(cfg, section), **{field: value})})
    section = ADAPTIVE_FILTERS[name].config
    return replace(cfg, **{section: replace(getattr(cfg, section), **{field: value, "start_cell": cell})})


def tune_adaptive(
    cfg: ScenarioConfig,
    name: str,
    seeds: Iterable[int] = range(30_000, 30_010),
    factors: Sequence[float] | None = None,
    cells: Sequence[tuple[int, int]] | None = None,
    threads: int | None = None,
) -> AdaptiveSetup:
    """Pick ``name``'s forgetting factor (:data:`FACTORS`) and start cell by a scan on training seeds.

    Parameters
    ----------
    cfg : the scenario in its training condition (e.g. ``make_config(task, True, "train")``).
    name : ``"sage-husa"``, ``"vb-akf"``, ``"aukf"``, or a bank, ``"imm"`` / ``"mmae"`` (its
        switching ``stay`` / its ``prob_floor`` is scanned; it has no start cell, and
        :attr:`AdaptiveSetup.cell` is then ``(0, 0)``, a placeholder).
    seeds : training seeds, all in :data:`TRAIN_SEEDS` (default 30000-30009, the best-constant
        scan's); an evaluation seed raises ``ValueError``.
    factors : candidates of the filter's memory parameter (default :data:`FACTORS`,
        :data:`BANK_FACTORS`).
    cells : candidate start cells (default every cell of the grid).
    threads : episodes run side by side (:func:`mas_rukf_env.simulate.simulate_many`).

    Ties in the ranking go to the earlier factor of ``factors``, then the lower cell index.
    """
    table = {**FACTORS, **BANK_FACTORS}
    if name not in table:
        raise ValueError(f"name={name!r}: must be one of {', '.join(table)}")
    seeds = tuple(int(s) for s in seeds)
    if not seeds:
        raise ValueError("seeds: at least one training seed is needed")
    bad = [s for s in seeds if s not in TRAIN_SEEDS]
    if bad:
        raise ValueError(
            f"seeds: {bad[0]} is not a training seed ({TRAIN_SEEDS.start}-{TRAIN_SEEDS.stop - 1}); "
            "scanning evaluation seeds would tune the baseline on its test"
        )
    field, default = table[name]
    factors = tuple(default if factors is None else factors)
    bank = name in MULTIPLE_MODEL
    C, D = (1, 1) if bank else cfg.grid.shape
    if bank:
        cells = [(0, 0)]
    elif cells is None:
        cells = [(i, j) for i in range(C) for j in range(D)]
    else:
        cells = [(int(c[0]), int(c[1])) for c in cells]
    horizon = cfg.plant.horizon
    scores: dict[float, list[CellScore]] = {}
    best: tuple[Any, ...] | None = None
    for fi, f in enumerate(factors):
        rows = []
        for cell in cells:
            variant = _with(cfg, name, field, f, None if bank else cell)
            for s, res in zip(
                seeds, simulate_many(variant, name, seeds, record=True, threads=threads), strict=True
            ):
                rows.append(
                    {
                        "cell": cell,
                        "seed": s,
                        "survived": 0.0 if res.diverged else 1.0,
                        "t_div": float(res.t_div) if res.diverged else float("nan"),
                        "rmse_0_50": res.window_rms("rmse", 0.0, horizon),
                    }
                )
        # cell_scores ranks a full grid; a scan of some cells scores those only
        sc = _scores(rows, (C, D), horizon, cells)
        scores[f] = sc
        for s in sc:
            key = (*s.key[:3], fi, *s.key[3:])
            if best is None or key < best[0]:
                best = (key, f, s.cell)
    assert best is not None
    _, f, cell = best
    return AdaptiveSetup(
        name, field, f, cell, _with(cfg, name, field, f, None if bank else cell), seeds, scores
    )


def _scores(
    rows: list[dict[str, Any]], shape: tuple[int, int], horizon: float, cells: list[tuple[int, int]]
) -> list[CellScore]:
    if len(set(cells)) == shape[0] * shape[1]:
        return cell_scores(rows, shape, horizon)
    # fill the cells not scanned with one lost episode, then drop them
    filler = [{"cell": (i, j), "survived": 0.0, "t_div": 0.0, "rmse_0_50": np.nan}
              for i in range(shape[0]) for j in range(shape[1]) if (i, j) not in cells]  # fmt: skip
    return [s for s in cell_scores(rows + filler, shape, horizon) if s.cell in cells]
