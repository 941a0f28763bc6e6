"""The suite: its tasks, conditions, seed blocks and the per-episode row every score reads.

Benchmark v2 runs the ``bench/*`` presets (:data:`mas_rukf_env.scenarios.BENCH_TASKS`): the
default presets with the times of the Table-1 switches and the phase of the disturbance and
communication faults drawn per episode, and events from 5 s on, so that nothing in an episode
comes at a time a clock could learn. Each task runs under two conditions (``train``: held-out
episodes of the training distribution; ``test``: the test split's shifted noise levels, faults
and dynamics).

Three disjoint seed blocks, so that nothing is chosen on the episodes it is reported on:

* ``SCAN_SEED0 + k`` (train condition): the best-constant scan and the fit of the clock schedule;
* ``VALID_SEED0 + k`` (both conditions): validation, for hyperparameters (v1's evaluation seeds);
* ``EVAL_SEED0 + k`` (both conditions): the evaluation episodes of the leaderboard.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = [
    "CONDITIONS",
    "EVAL_SEED0",
    "PENALTY",
    "ROW_FIELDS",
    "SCAN_SEED0",
    "TASKS",
    "TASK_NOTES",
    "VALID_SEED0",
    "WINDOW",
    "episode_row",
    "task_config",
]

TASKS = (
    "bench/sensor-degradation",
    "bench/measurement-outliers",
    "bench/process-bursts",
    "bench/uncertain-dynamics",
)
TASK_NOTES = {
    "bench/sensor-degradation": "R rises 10-100x in two windows per agent (4-10 s each, from 5 s on)",
    "bench/measurement-outliers": "bursts of 10-sigma outliers (20 % of steps, two windows per agent)",
    "bench/process-bursts": "process-noise bursts (variance x 10^3.25-3.75) on every agent at once",
    "bench/uncertain-dynamics": "stationary control: no noise events, the dynamics switch at random times over the whole episode",
}
CONDITIONS = ("train", "test")
EVAL_SEED0 = 50_000
VALID_SEED0 = 20_000
SCAN_SEED0 = 30_000
PENALTY = 10.0
"""v1's lost-plant penalty (m): only the v1 view of the leaderboard (:mod:`.score`) uses it."""
WINDOW = 5.0
"""The width (s) of the windows of the scan's per-window RMSE (the clock schedule's fit)."""

ROW_FIELDS = (
    "task",
    "condition",
    "seed",
    "tuner",
    "family",
    "train_seed",
    "rmse",
    "rmse_event",
    "survived",
    "t_div",
)


def task_config(task: str, condition: str, overrides: tuple[tuple[str, Any], ...] = ()) -> Any:
    """The task's scenario under ``condition`` (randomised, train or test split), with a tuned
    baseline's ``overrides`` (``get_scenario`` keys such as ``sage_husa__b``) applied."""
    from mas_rukf_env.envs.base import make_config

    return make_config(task, True, condition, **dict(overrides))


def episode_row(res: Any, cfg: Any) -> dict[str, float]:
    """One episode's metrics: ``rmse`` (the whole-episode true position RMSE, m; nan when the
    plant was lost), ``rmse_event`` (the RMSE over the event windows), ``survived`` (1/0),
    ``t_div`` (s, the time of the loss; inf for a survivor) and v1's ``rmse_pen`` (``rmse``
    with a lost plant counted as :data:`PENALTY`)."""
    H = cfg.plant.horizon
    r = res.window_rms("rmse", 0.0, H)
    failed = bool(res.diverged) or not np.isfinite(r)
    ev = res.event_rms() if cfg.events.enabled else float("nan")
    return {
        "rmse": float("nan") if failed else float(r),
        "rmse_event": float("nan") if failed else float(ev),
        "survived": float(not failed),
        "t_div": float(res.t_div) if failed else float("inf"),
        "rmse_pen": PENALTY if failed else float(r),
    }
