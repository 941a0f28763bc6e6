"""Open-loop tuners: cell schedules keyed to the clock, with no feedback at all.

They are the adversaries the score must not reward (issue: "an open-loop schedule wins" in v1).
A :class:`ScheduleTuner` counts its own decisions, so it knows the time and nothing else.

* ``v1-schedule``: the schedule that scored 0.96-1.51 on v1's fixed-time presets: cell (1, 1),
  and (2, 1) from 5 s to 10 s (v1's dynamics-fault window);
* ``clock-schedule``: per :data:`~.tasks.WINDOW`-second window of the episode, the fixed cell with
  the lowest mean log RMSE over that window on the scan's training episodes (:func:`fit_clock`):
  the best a time-only schedule can learn from data.

On the v2 tasks both should score near 0 against the best constant (tested, and measured in
``docs/benchmark.md``).
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

__all__ = ["V1_SCHEDULE", "ScheduleTuner", "fit_clock"]

V1_SCHEDULE: tuple[tuple[float, tuple[int, int]], ...] = ((0.0, (1, 1)), (5.0, (2, 1)), (10.0, (1, 1)))
"""``(start time s, cell)`` pairs: v1's winning open-loop schedule."""


class ScheduleTuner:
    """Hold ``schedule``'s cell for the time it has reached (``(start s, (i, j))`` pairs, the
    first at 0), timed by counting its own decisions; ``action_mode="cell"``."""

    action_mode = "cell"

    def __init__(self, schedule: Iterable[tuple[float, tuple[int, int]]]) -> None:
        sched = sorted((float(t), (int(c[0]), int(c[1]))) for t, c in schedule)
        if not sched or sched[0][0] != 0.0:
            raise ValueError(f"schedule={sched!r}: needs (start s, cell) pairs, the first at 0 s")
        self.schedule = sched

    def reset(self, env: Any) -> None:
        core = env.core
        if core.action_mode != "cell":
            raise ValueError(f"ScheduleTuner needs action_mode='cell', the env has {core.action_mode!r}")
        C, D = core.grid_shape
        for _, (i, j) in self.schedule:
            if not (0 <= i < C and 0 <= j < D):
                raise ValueError(f"schedule cell ({i}, {j}): outside the {C}x{D} grid")
        self.D = D
        self.period = float(core.cfg.tuning.period) * float(core.cfg.plant.dt)
        self.decisions = 0

    def cell_at(self, t: float) -> tuple[int, int]:
        cell = self.schedule[0][1]
        for start, c in self.schedule:
            if t + 1e-9 >= start:
                cell = c
        return cell

    def act(self, observations: dict[str, Any], infos: dict[str, dict[str, Any]]) -> dict[str, Any]:
        i, j = self.cell_at(self.decisions * self.period)
        self.decisions += 1
        return {a: i * self.D + j for a in observations}


def fit_clock(
    scan_rows: Iterable[Mapping[str, Any]], horizon: float, window: float
) -> tuple[tuple[float, tuple[int, int]], ...]:
    """The clock schedule of a scan: per window ``[k w, (k + 1) w)`` the cell whose mean log
    window RMSE over the scan's surviving episodes (``win_k`` fields of the rows) is lowest;
    a cell that lost any episode is not used. Consecutive windows of one cell are merged."""
    logs: dict[tuple[int, int], list[np.ndarray]] = defaultdict(list)
    lost: set[tuple[int, int]] = set()
    n_win = int(np.ceil(horizon / window - 1e-9))
    for r in scan_rows:
        c = (int(r["cell"][0]), int(r["cell"][1]))
        if float(r["survived"]) < 0.5:
            lost.add(c)
            continue
        logs[c].append(np.log([float(r[f"win_{k}"]) for k in range(n_win)]))
    usable = {c: np.mean(v, axis=0) for c, v in logs.items() if c not in lost}
    if not usable:
        raise ValueError("fit_clock: no cell kept the plant in every scan episode")
    cells = sorted(usable)
    M = np.array([usable[c] for c in cells])  # (cells, windows)
    out: list[tuple[float, tuple[int, int]]] = []
    for k in range(n_win):
        c = cells[int(np.argmin(M[:, k]))]
        if not out or out[-1][1] != c:
            out.append((k * window, c))
    return tuple(out)
