"""``mas-rukf benchmark``: rank covariance tuners on a suite where adaptation pays, with a score
that survival cannot dominate and a tuner cannot game.

The suite (:mod:`.tasks`) is three non-stationary presets and a stationary control, with the
times of their switches and events drawn per episode, each under two conditions (held-out
episodes of the training distribution, and the test split's shift). A tuner sees only what it
could deploy (:mod:`mas_rukf_env.envs.view`). Its score (:mod:`.score`) is its survival, with an
interval, beside its accuracy: the geometric-mean RMSE gain over the best constant cell (picked
by a scan of 100 training episodes, :func:`.command.stability` says how firmly) on the episodes
both kept, aggregated over tasks with intervals, rliable's run-level probability of
improvement, and performance profiles. Open-loop schedules (:mod:`.schedules`) are in the
reference to show that a clock alone earns nothing.

The baselines' and the shipped learners' per-episode rows are the reference (:mod:`.reference`),
so ``mas-rukf benchmark TUNER ...`` runs only the given tuners. The modules: :mod:`.tasks`,
:mod:`.entries` (tuner specs), :mod:`.episodes` (the jobs), :mod:`.schedules`, :mod:`.score`,
:mod:`.board` (tables, figures), :mod:`.reference`, :mod:`.agents` (the shipped learners),
:mod:`.command`.
"""

from __future__ import annotations

from .board import figure, markdown, profiles_figure
from .command import REFERENCE_BASELINES, BenchmarkArgs, best_cell, run_benchmark, stability, write_docs
from .entries import BEST, CEILING, CLOCK, EVENT_ORACLE, HINDSIGHT, RUKF, V1, Entry, resolve_tuners
from .episodes import batched_policy_rows, benchmark_episode
from .reference import REFERENCE, load_reference, merge_rows, user_reference, write_reference
from .schedules import V1_SCHEDULE, ScheduleTuner, fit_clock
from .score import derived_rows, gain, penalised, performance_profile, scores, wilson
from .tasks import (
    CONDITIONS,
    EVAL_SEED0,
    PENALTY,
    ROW_FIELDS,
    SCAN_SEED0,
    TASKS,
    VALID_SEED0,
    episode_row,
    task_config,
)

__all__ = [
    "BEST",
    "CEILING",
    "CLOCK",
    "CONDITIONS",
    "EVAL_SEED0",
    "EVENT_ORACLE",
    "HINDSIGHT",
    "PENALTY",
    "REFERENCE",
    "REFERENCE_BASELINES",
    "ROW_FIELDS",
    "RUKF",
    "SCAN_SEED0",
    "TASKS",
    "V1",
    "V1_SCHEDULE",
    "VALID_SEED0",
    "BenchmarkArgs",
    "Entry",
    "ScheduleTuner",
    "batched_policy_rows",
    "benchmark_episode",
    "best_cell",
    "derived_rows",
    "episode_row",
    "figure",
    "fit_clock",
    "gain",
    "load_reference",
    "markdown",
    "merge_rows",
    "penalised",
    "performance_profile",
    "profiles_figure",
    "resolve_tuners",
    "run_benchmark",
    "scores",
    "stability",
    "task_config",
    "user_reference",
    "wilson",
    "write_docs",
    "write_reference",
]
