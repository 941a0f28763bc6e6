"""The one rule that picks a fixed grid cell, and the time windows every results table reports.

``mas-rukf evaluate`` (the best fixed cell of its training-distribution scan, the per-episode
hindsight-best cell) and ``mas-rukf reproduce`` (the best fixed cell of its scan) both use
:func:`best_fixed_cell`, so that the two commands cannot disagree on what "best" means.

The rule, per cell over the scan's episodes:

1. highest survival (fraction of episodes that keep the plant);
2. lowest whole-episode (0 s to the horizon) true position RMSE, mean over the surviving
   episodes. Not the 15-50 s window: ranking after settling hides the 5-10 s dynamics fault and
   picks cells that nearly lose the plant there;
3. lowest time-to-divergence loss: mean over episodes of ``horizon - t_div`` for an episode that
   lost the plant, 0 for one that kept it (this orders the cells of a grid where nothing
   survives: the one that holds on longest wins);
4. lowest cell index ``(i, j)``.

On the episodes of a single seed (the hindsight-best cell) the rule is the lowest penalised
0-50 s RMSE, as long as every survivor's RMSE is below the divergence penalty.

Both commands lay out their fixed-cell scan with :func:`scan_jobs` (every cell, every seed) and
tabulate it per cell with :func:`scan_table` (survival, the survivors' mean RMSE).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "FAULT_WINDOW",
    "CellScore",
    "best_fixed_cell",
    "cell_scores",
    "fault_window",
    "scan_jobs",
    "scan_table",
    "settle_window",
    "window_labels",
]

FAULT_WINDOW = (5.0, 15.0)  # the Table-1 dynamics fault (5-10 s) and the recovery after it


def settle_window(horizon: float) -> tuple[float, float]:
    """The 'after settling' window: 15 s to the end, or from 30 % of a horizon shorter than 30 s."""
    return (15.0 if horizon >= 30.0 else 0.3 * horizon), horizon


def fault_window(horizon: float) -> tuple[float, float]:
    """The fault window, 5-15 s (for a horizon shorter than 15 s: 10-30 % of it)."""
    if horizon >= FAULT_WINDOW[1]:
        return FAULT_WINDOW
    return 0.1 * horizon, 0.3 * horizon


def window_labels(horizon: float) -> dict[str, str]:
    """Labels of the windows actually used for an episode of ``horizon`` seconds: ``all`` (0 to
    the horizon), ``fault`` (:func:`fault_window`), ``settle`` (:func:`settle_window`) and ``end``
    (the final time). The metric names (``rmse_0_50``, ``rmse_5_15``, ``rmse_15_50``,
    ``aem_est_50``) keep the 50 s horizon's numbers; tables and figures print these labels."""
    f0, f1 = fault_window(horizon)
    s0, s1 = settle_window(horizon)
    return {
        "all": f"0-{horizon:g} s",
        "fault": f"{f0:g}-{f1:g} s",
        "settle": f"{s0:g}-{s1:g} s",
        "end": f"{horizon:g} s",
    }


@dataclass(frozen=True)
class CellScore:
    """One cell's place in the ranking (smaller :attr:`key` is better)."""

    cell: tuple[int, int]
    n: int
    survival: float
    rmse_0_50: float  # mean over survivors; inf when none survived
    tdiv_loss: float  # mean over episodes of horizon - t_div (0 for a survivor), seconds

    @property
    def key(self) -> tuple[float, float, float, int, int]:
        return (-self.survival, self.rmse_0_50, self.tdiv_loss, self.cell[0], self.cell[1])


def _survived(row: Mapping[str, Any]) -> bool:
    return float(row["survived"]) > 0.5


def cell_scores(rows: Iterable[Mapping[str, Any]], shape: tuple[int, int], horizon: float) -> list[CellScore]:
    """The score of every cell of a ``shape`` grid from scan rows.

    Each row needs ``cell`` (``(i, j)``, any sequence), ``survived`` (1 or 0), ``t_div`` (s;
    anything non-finite for a survivor) and ``rmse_0_50`` (the whole-episode true RMSE; ignored
    for an episode that lost the plant). A cell without rows raises ``ValueError``.
    """
    by_cell: dict[tuple[int, int], list[Mapping[str, Any]]] = {}
    for r in rows:
        c = r["cell"]
        by_cell.setdefault((int(c[0]), int(c[1])), []).append(r)
    out = []
    C, D = shape
    for i in range(C):
        for j in range(D):
            sel = by_cell.get((i, j), [])
            if not sel:
                raise ValueError(f"cell ({i}, {j}) has no scan episodes")
            alive = [float(r["rmse_0_50"]) for r in sel if _survived(r) and np.isfinite(r["rmse_0_50"])]
            lost = [
                0.0 if _survived(r) or not np.isfinite(r["t_div"]) else max(0.0, horizon - float(r["t_div"]))
                for r in sel
            ]
            out.append(
                CellScore(
                    cell=(i, j),
                    n=len(sel),
                    survival=float(np.mean([_survived(r) for r in sel])),
                    rmse_0_50=float(np.mean(alive)) if alive else float("inf"),
                    tdiv_loss=float(np.mean(lost)),
                )
            )
    return out


def best_fixed_cell(
    rows: Iterable[Mapping[str, Any]], shape: tuple[int, int], horizon: float
) -> tuple[int, int]:
    """The best cell by the module's rule (survival, 0-50 s RMSE, time lost, index)."""
    return min(cell_scores(rows, shape, horizon), key=lambda s: s.key).cell


def scan_jobs(shape: tuple[int, int], seeds: Iterable[int], **fields: Any) -> list[dict[str, Any]]:
    """The jobs of a fixed-cell scan of a ``shape`` grid: one per (cell, seed), cells in
    row-major order and the seeds within each cell; each job is ``fields`` plus ``cell``
    ``(i, j)`` and ``seed``."""
    C, D = shape
    seeds = list(seeds)
    return [{**fields, "cell": (i, j), "seed": s} for i in range(C) for j in range(D) for s in seeds]


def scan_table(
    rows: Iterable[Mapping[str, Any]],
    shape: tuple[int, int],
    metrics: tuple[str, ...] = ("rmse_0_50", "rmse_15_50"),
) -> dict[str, np.ndarray]:
    """Per cell ``(C, D)`` of scan rows (``cell``, ``survived`` and each of ``metrics``):
    ``survival``, the fraction of the cell's episodes that kept the plant, and per metric the
    mean over the episodes that kept it with a finite value (nan where none did)."""
    by_cell: dict[tuple[int, int], list[Mapping[str, Any]]] = {}
    for r in rows:
        c = r["cell"]
        by_cell.setdefault((int(c[0]), int(c[1])), []).append(r)
    C, D = shape
    out = {k: np.full((C, D), np.nan) for k in ("survival", *metrics)}
    for i in range(C):
        for j in range(D):
            sel = by_cell.get((i, j), [])
            out["survival"][i, j] = np.mean([r["survived"] for r in sel])
            for m in metrics:
                fin = [r[m] for r in sel if _survived(r) and np.isfinite(r[m])]
                out[m][i, j] = np.mean(fin) if fin else np.nan
    return out
