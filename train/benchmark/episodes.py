"""The benchmark's episodes: the fixed-cell scan and evaluation, and every other tuner's episodes,
as jobs a worker process runs (one job: one tuner on one task, condition and list of seeds).

Every deployable tuner runs through :func:`~mas_rukf_env.policy_runner.run_policy` with
``view=True`` (:mod:`mas_rukf_env.envs.view`): it sees the spaces, the agents, the scenario's
design and the deployable infos, never the true error or the simulator's state. Each decision is
timed; one over ``decision_limit`` seconds stops the job with an error naming the tuner.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from mas_rukf_env.envs.view import PeekError
from mas_rukf_env.errors import TunerError

from .entries import CLOCK, V1, Entry, make_factory_tuner
from .schedules import V1_SCHEDULE, ScheduleTuner
from .tasks import WINDOW, episode_row, task_config

__all__ = [
    "batched_policy_rows",
    "batched_rows",
    "batched_schedule_rows",
    "benchmark_episode",
    "cells_job",
    "job",
    "scan_job",
]

_RUNS: dict[str, Any] = {}


class DecisionTimeout(RuntimeError, TunerError):
    """A tuner's decision took longer than the benchmark's per-decision limit."""


class _Timed:
    """``tuner`` with every ``reset``/``act``/``finish`` timed against ``limit`` seconds."""

    def __init__(self, tuner: Any, label: str, limit: float | None) -> None:
        self._tuner, self._label, self._limit = tuner, label, limit
        self.action_mode = getattr(tuner, "action_mode", "move")
        self.obs_history = getattr(tuner, "obs_history", 1)

    @property
    def tables(self) -> Any:
        return getattr(self._tuner, "tables", None)

    def _call(self, name: str, *a: Any) -> Any:
        t0 = time.perf_counter()
        try:
            out = getattr(self._tuner, name)(*a)
        except PeekError as e:
            raise PeekError(f"tuner {self._label!r}: {e}") from None
        dt = time.perf_counter() - t0
        if self._limit is not None and dt > self._limit:
            raise DecisionTimeout(
                f"tuner {self._label!r}: {name}() took {dt:.2f} s, over the per-decision limit of "
                f"{self._limit:g} s (--decision-limit)"
            )
        return out

    def reset(self, env: Any) -> None:
        self._call("reset", env)

    def act(self, observations: dict[str, Any], infos: dict[str, dict[str, Any]]) -> dict[str, Any]:
        return self._call("act", observations, infos)

    def finish(self, infos: dict[str, dict[str, Any]]) -> None:
        if hasattr(self._tuner, "finish"):
            self._call("finish", infos)


def _load(d: str) -> Any:
    from ..learn.train import load_run
    from .agents import is_agent, load_agent

    if d not in _RUNS:
        _RUNS[d] = load_agent(d) if is_agent(d) else load_run(d)
    return _RUNS[d]


def _schedule(entry: Entry, clock: Any) -> ScheduleTuner:
    if entry.spec == V1:
        return ScheduleTuner(V1_SCHEDULE)
    assert entry.spec == CLOCK
    if not clock:
        raise ValueError("clock-schedule: the reference has no fitted clock schedule for this task")
    return ScheduleTuner([(float(t), (int(c[0]), int(c[1]))) for t, c in clock])


def _tuner(entry: Entry, best: tuple[int, int] | None, clock: Any, cfg: Any) -> tuple[Any, str | None]:
    """The tuner object of a policy-like entry and the action mode its env needs."""
    if entry.kind == "event":
        from mas_rukf_env.agents import EventOracleTuner

        assert best is not None
        g = cfg.grid
        return EventOracleTuner(np.log10(g.q_values[best[0]]), np.log10(g.r_values[best[1]])), None
    if entry.kind == "policy":
        from mas_rukf_env.agents import make_tuner

        return make_tuner(entry.spec)
    if entry.kind == "schedule":
        return _schedule(entry, clock), "cell"
    if entry.kind == "factory":
        return make_factory_tuner(entry.spec), None
    if entry.kind == "run":
        tuner = _load(entry.spec).make_tuner()
        if entry.learn is not None:
            tuner.learn = entry.learn
        return tuner, None
    raise ValueError(f"entry kind {entry.kind!r}")


def benchmark_episode(
    entry: Entry,
    cfg: Any,
    seed: int,
    best: tuple[int, int] | None,
    clock: Any = None,
    decision_limit: float | None = None,
) -> dict[str, float]:
    """One episode of ``entry`` (:func:`~.tasks.episode_row`)."""
    import mas_rukf_env as mre
    from mas_rukf_env.policy_runner import run_policy

    if entry.kind == "simulate":
        return episode_row(mre.simulate(cfg, entry.spec, seed=seed, record=True), cfg)
    tuner, mode = _tuner(entry, best, clock, cfg)
    run_cfg = cfg
    if entry.kind == "event":
        from mas_rukf_env.agents import widened_grid_config

        run_cfg = widened_grid_config(cfg)
    timed = _Timed(tuner, entry.label, decision_limit)
    res = run_policy(run_cfg, timed, seed, action_mode=mode, view=not entry.privileged)
    return episode_row(res, cfg)


class _Episode:
    """The part of a :class:`~mas_rukf_env.results.SimResult` that :func:`episode_row` reads,
    for one scenario of a batch (the same methods, so the same numbers)."""

    from mas_rukf_env.results import SimResult as _R

    window_rms = _R.window_rms
    event_flags = _R.event_flags
    event_rms = _R.event_rms

    def __init__(self, cfg: Any, x: np.ndarray, x_hat: np.ndarray, state: Any, b: int) -> None:
        from mas_rukf_env.core import metrics as M

        self.t = (np.arange(x.shape[0]) + 1) * cfg.plant.dt
        self.x, self.x_hat = x, x_hat
        self.rmse = M.trajectory_metrics(x, x_hat, M.leader(self.t)[0])["rmse"]
        self.diverged = bool(state.diverged[b])
        self.t_div = float(state.t_div[b])
        self.extra = {"vscale": state.vscale[b], "wscale": state.wscale[b]}


def batched_rows(
    cfg: Any, seeds: list[int], action_mode: str, obs_history: int, decide: Any
) -> list[dict[str, float]]:
    """:func:`episode_row` of the episodes ``seeds``, all stepped in one batched core:
    ``decide(obs (live * A, d), period) -> actions (live, A) or (live, A, 2)`` chooses every
    live episode's actions from its observations only (deployable by construction)."""
    from mas_rukf_env.envs.base import TuningCore

    B, A = len(seeds), cfg.n_agents
    core = TuningCore(cfg, B, action_mode, record=True, obs_history=obs_history)
    obs, _ = core.reset(seeds=list(seeds))
    xs: list[list[np.ndarray]] = [[] for _ in range(B)]
    xhs: list[list[np.ndarray]] = [[] for _ in range(B)]
    live = np.arange(B)
    period = 0
    while live.size:
        X = np.asarray(obs, dtype=np.float32).reshape(live.size * A, -1)
        acts = decide(X, period)
        if action_mode == "continuous":
            acts = np.clip(np.asarray(acts, dtype=np.float32).reshape(live.size, A, 2), -1.0, 1.0)
        else:
            acts = np.asarray(acts, dtype=np.int64).reshape(live.size, A)
        obs, _, term, trunc, _ = core.step(acts, index=live, with_infos=False)
        period += 1
        out = core.last_output
        assert out.x is not None and out.x_hat is not None  # core.record is on
        for k, b in enumerate(live):
            n = int(out.steps[k])
            xs[b].append(out.x[k, :n])
            xhs[b].append(out.x_hat[k, :n])
        keep = ~(term | trunc)
        live, obs = live[keep], obs[keep]
    st = core.state
    return [
        episode_row(_Episode(cfg, np.concatenate(xs[b]), np.concatenate(xhs[b]), st, b), cfg)
        for b in range(B)
    ]


def batched_policy_rows(tuner: Any, cfg: Any, seeds: list[int]) -> list[dict[str, float]]:
    """:func:`batched_rows` of an SB3 policy tuner (:class:`~mas_rukf_env.agents.SB3PolicyTuner`,
    shared, not recurrent): the same episodes as ``run_policy(cfg, tuner, seed)`` one by one
    (``tests/train/test_benchmark.py`` holds them equal), ~10x faster."""

    def decide(X: np.ndarray, period: int) -> np.ndarray:
        acts, _ = tuner.model.predict(tuner._normalise(X), deterministic=tuner.deterministic)
        return np.asarray(acts)

    return batched_rows(cfg, seeds, tuner.action_mode, tuner.obs_history, decide)


def batched_schedule_rows(tuner: ScheduleTuner, cfg: Any, seeds: list[int]) -> list[dict[str, float]]:
    """:func:`batched_rows` of an open-loop schedule: the same episodes as ``run_policy`` (tested)."""
    D = cfg.grid.shape[1]
    period_s = float(cfg.tuning.period) * float(cfg.plant.dt)

    def decide(X: np.ndarray, period: int) -> np.ndarray:
        i, j = tuner.cell_at(period * period_s)
        return np.full(X.shape[0], i * D + j)

    return batched_rows(cfg, seeds, "cell", 1, decide)


def _batchable(entry: Entry) -> bool:
    if entry.kind != "run":
        return False
    run = _load(entry.spec)
    return run.args.algo not in ("tabular-q", "recurrent-ppo") and run.args.sharing == "shared"


def _row(job: dict[str, Any], entry: Entry, seed: int, m: dict[str, float]) -> dict[str, Any]:
    return {
        "task": job["task"],
        "condition": job["condition"],
        "seed": seed,
        "tuner": entry.label,
        "family": entry.family,
        "train_seed": entry.train_seed,
        **{k: v for k, v in m.items() if k != "rmse_pen"},
    }


def job(job: dict[str, Any]) -> list[dict[str, Any]]:
    """All seeds of one (tuner, task, condition)."""
    entry: Entry = job["entry"]
    cfg = task_config(job["task"], job["condition"], entry.overrides)
    best = tuple(job["best"]) if job.get("best") else None
    rows = None
    if entry.kind == "schedule":
        rows = batched_schedule_rows(_schedule(entry, job.get("clock")), cfg, job["seeds"])
    elif _batchable(entry):
        rows = batched_policy_rows(_load(entry.spec).make_tuner(), cfg, job["seeds"])
    if rows is not None:
        return [_row(job, entry, s, m) for s, m in zip(job["seeds"], rows, strict=True)]
    return [
        _row(
            job,
            entry,
            s,
            benchmark_episode(entry, cfg, s, best, job.get("clock"), job.get("decision_limit")),  # type: ignore[arg-type]
        )
        for s in job["seeds"]
    ]


def _cells(cfg: Any, seed: int, windows: bool) -> list[tuple[tuple[int, int], dict[str, float]]]:
    import mas_rukf_env as mre

    C, D = cfg.grid.shape
    H = cfg.plant.horizon
    out = []
    for i in range(C):
        for j in range(D):
            res = mre.simulate(cfg, f"fixed:{i},{j}", seed=seed, record=True)
            m = episode_row(res, cfg)
            if windows:
                edges = np.arange(0.0, H + 1e-9, WINDOW)
                for k, (a, b) in enumerate(zip(edges[:-1], edges[1:], strict=True)):
                    m[f"win_{k}"] = float(res.window_rms("rmse", float(a), float(b)))
            out.append(((i, j), m))
    return out


def cells_job(job: dict[str, Any]) -> list[dict[str, Any]]:
    """Every fixed cell on the evaluation episodes ``seeds`` of one task and condition: the rows
    of the ``fixed:i,j`` tuners (family ``constant``), from which the best constant and the
    hindsight-best cell are computed."""
    cfg = task_config(job["task"], job["condition"])
    rows = []
    for s in job["seeds"]:
        for (i, j), m in _cells(cfg, s, windows=False):
            rows.append(_row(job, Entry(f"fixed:{i},{j}", "constant", "simulate", ""), s, m))
    return rows


def scan_job(job: dict[str, Any]) -> list[dict[str, Any]]:
    """Every fixed cell on the scan's training episodes ``seeds`` (train condition), with the
    per-window RMSE (``win_k``: :data:`~.tasks.WINDOW` s windows) the clock schedule is fitted on."""
    cfg = task_config(job["task"], "train")
    return [
        {"task": job["task"], "seed": s, "cell": c, **{k: v for k, v in m.items() if k != "rmse_pen"}}
        for s in job["seeds"]
        for c, m in _cells(cfg, s, windows=True)
    ]
