"""``mas-rukf benchmark``: rank a covariance tuner on the suite where adaptation pays.

The suite (:data:`TASKS`) is three non-stationary presets, where no constant (Q, R) is right for
the whole episode, and the stationary control ``default/uncertain-dynamics``, where the
hindsight-best constant cell is only a few per cent from the untrained RUKF. Each task runs under
both conditions (``train``: held-out seeds of the training distribution; ``test``: the test split,
shifted noise levels, faults and dynamics) on fixed evaluation seeds ``20000 + k``.

A tuner is scored per task against two references on the *same* episodes::

    score = (best constant - tuner) / (best constant - ceiling)

with each term the mean over the task's episodes (both conditions) of the true position RMSE
over the whole episode, an episode that loses the plant counted as :data:`PENALTY` m. 0 is the
best constant cell (picked by a scan of every cell on training seeds ``30000 + k``: it needs no
hindsight), 1 the ceiling: per episode the better of two privileged baselines that need no
training, the hindsight-best constant cell and the event oracle
(:class:`~mas_rukf_env.agents.EventOracleTuner`). A score above 1 beats both. Intervals are
95 % percentile bootstraps over training seeds and evaluation episodes (crossed: every seed
runs the same episodes); the aggregate over tasks is the mean and the IQM of the per-(task,
training seed) scores (as rliable reports them) with a bootstrap stratified by task, and the
probability of improvement over the best constant and the untrained RUKF is the share of paired
episodes the tuner wins (ties count half), averaged over tasks.

The baselines and learners of the leaderboard are not rerun: their per-episode results ship with
the package (:data:`REFERENCE`, a compact CSV) and every table and figure is computed from them.
``mas-rukf benchmark TUNER ...`` evaluates only the given tuners, then prints their score table
beside the reference's. A tuner is

* a built-in name: ``rukf``, ``nominal``, ``oracle``, ``aukf``, ``sage-husa``, ``vb-akf``,
  ``fixed:i,j``, ``heuristic``, ``random``, ``nearest-oracle``, ``best-constant``,
  ``hindsight-best``, ``event-oracle``, or any other tuner of the registry
  (:mod:`mas_rukf_env.tuners`: ``mas_rukf_env.register_tuner``, an installed
  ``mas_rukf_env.tuners`` entry point);
* a trained run folder (``mas-rukf train``; evaluated on its own task; tabular Q frozen and
  online), or ``--runs-dir DIR`` for every finished run under DIR;
* a Python factory ``module:callable``: a zero-argument callable returning a tuner
  (``reset(env)``, ``act(observations, infos)``, optional ``action_mode``/``obs_history``).

Python: :func:`run_benchmark` with :class:`BenchmarkArgs`; :func:`scores` on any rows.
"""

from __future__ import annotations

import csv
import dataclasses
import gzip
import importlib
import io
import json
import os
import re
import sys
import time
from collections import defaultdict
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mas_rukf_env.modes import ADAPTIVE_FILTERS

from . import selection, stats

__all__ = [
    "CEILING",
    "CONDITIONS",
    "PENALTY",
    "REFERENCE",
    "TASKS",
    "BenchmarkArgs",
    "by_condition",
    "load_reference",
    "resolve_tuners",
    "run_benchmark",
    "scores",
]

TASKS = (
    "default/sensor-degradation",
    "default/measurement-outliers",
    "default/process-bursts",
    "default/uncertain-dynamics",
)
TASK_NOTES = {
    "default/sensor-degradation": "R rises 10-100x in two windows per agent (4-10 s each, after 15 s)",
    "default/measurement-outliers": "bursts of 10-sigma outliers (20 % of steps, two windows per agent)",
    "default/process-bursts": "process-noise bursts (variance x 10^3.25-3.75) on every agent at once",
    "default/uncertain-dynamics": "stationary control: no events, nothing for a schedule to win",
}
CONDITIONS = ("train", "test")
PENALTY = 10.0
EVAL_SEED0 = 20_000
SCAN_SEED0 = 30_000
BEST = "best-constant"
HINDSIGHT = "hindsight-best"
EVENT_ORACLE = "event-oracle"
CEILING = "ceiling"  # per episode, the better of HINDSIGHT and EVENT_ORACLE (computed, not run)
RUKF = "rukf"
_SIMULATE = ("rukf", "nominal", "oracle", *ADAPTIVE_FILTERS.names)
_POLICIES = ("heuristic", "random", "nearest-oracle")
BUILTIN = (*_SIMULATE, *_POLICIES, BEST, HINDSIGHT, EVENT_ORACLE, "fixed:i,j")
REFERENCE_BASELINES = (BEST, HINDSIGHT, EVENT_ORACLE, RUKF, "heuristic", *ADAPTIVE_FILTERS.names)
REFERENCE = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "data", "benchmark")
if not os.path.isdir(REFERENCE):  # a source checkout: train/ beside mas_rukf_env/
    REFERENCE = os.path.join(
        os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "mas_rukf_env", "data", "benchmark"
    )
ROW_FIELDS = (
    "task",
    "condition",
    "seed",
    "tuner",
    "family",
    "train_seed",
    "rmse_pen",
    "rmse",
    "rmse_event",
    "survived",
)
_FACTORY = re.compile(r"^[A-Za-z_][\w.]*:[A-Za-z_]\w*$")


@dataclass(frozen=True)
class BenchmarkArgs:
    """Arguments of ``mas-rukf benchmark``."""

    tuners: tuple[str, ...] = field(
        default=(),
        metadata={
            "help": "tuners to rank: built-in names (rukf, fixed:i,j, heuristic, event-oracle, ...), "
            "trained run folders, or module:callable factories",
            "positional": True,
        },
    )
    runs_dir: str | None = field(
        default=None, metadata={"help": "also every finished run folder under this folder"}
    )
    tasks: tuple[str, ...] = field(default=TASKS, metadata={"help": "tasks of the suite to run"})
    conditions: tuple[str, ...] = field(default=CONDITIONS, metadata={"help": "evaluation conditions"})
    seeds: int = field(
        default=20, metadata={"help": "evaluation episodes per task and condition (seeds 20000 + k)"}
    )
    scan_seeds: int = field(
        default=10, metadata={"help": "--build-reference: episodes per cell of the best-cell scan"}
    )
    reference: str = field(
        default=REFERENCE, metadata={"help": "folder of the reference results (rows.csv.gz, meta.json)"}
    )
    build_reference: bool = field(
        default=False,
        metadata={"help": "run the baselines too and write them, with the given tuners, into --reference"},
    )
    update_reference: bool = field(
        default=False,
        metadata={"help": "write the evaluated tuners' rows into --reference (replacing theirs)"},
    )
    workers: int = field(default=2, metadata={"help": "worker processes"})
    n_boot: int = field(default=2000, metadata={"help": "bootstrap resamples"})
    out: str = field(default="results/benchmark", metadata={"help": "output folder (JSON, CSV, figure)"})
    fig_format: str = field(default="png", metadata={"help": "figure format: png | pdf | svg"})
    progress_bar: bool = field(default=True, metadata={"help": "progress bars"})
    docs: str | None = field(
        default=None,
        metadata={
            "help": "also write the leaderboard into this markdown file (between its benchmark markers)"
        },
    )

    def __post_init__(self) -> None:
        if isinstance(self.tuners, str):
            object.__setattr__(self, "tuners", (self.tuners,))
        for t in self.tasks:
            if t not in TASKS:
                raise ValueError(f"tasks: {t!r} is not a task of the suite; must be among {list(TASKS)}")
        for c in self.conditions:
            if c not in CONDITIONS:
                raise ValueError(f"conditions: {c!r} must be one of {list(CONDITIONS)}")
        if not isinstance(self.seeds, int) or self.seeds < 2:
            raise ValueError(f"seeds={self.seeds!r}: must be an integer >= 2")
        if not isinstance(self.workers, int) or self.workers < 1:
            raise ValueError(f"workers={self.workers!r}: must be an integer >= 1")
        if self.fig_format not in ("png", "pdf", "svg"):
            raise ValueError(f"fig_format={self.fig_format!r}: must be png, pdf or svg")


# ---------------------------------------------------------------------------------------------
# 1. tuners


@dataclass(frozen=True)
class Entry:
    """One tuner to evaluate: ``kind`` is ``simulate`` (a built-in estimator string), ``policy``
    (a registered tuner name), ``factory`` (module:callable), ``run`` (a run folder; ``learn``
    for tabular Q), or one of the benchmark baselines (``best``, ``hindsight``, ``event``)."""

    label: str
    family: str
    kind: str
    spec: str
    train_seed: int = -1
    task: str | None = None  # a run folder is evaluated on its own task only
    learn: bool | None = None


def _run_entries(d: str) -> list[Entry]:
    from .train import load_run, run_status

    status, why = run_status(d)
    if status != "complete":
        raise ValueError(f"{d}: not a finished run ({status}: {why})")
    run = load_run(d)
    if run.overrides:
        raise ValueError(
            f"{d}: trained with overrides {run.overrides}; the suite's tasks are the presets as they are"
        )
    if run.args.scenario not in TASKS:
        raise ValueError(f"{d}: trained on {run.args.scenario!r}, not a task of the suite {list(TASKS)}")
    fam = "learner (privileged reward)" if run.args.reward_mode == "error" else "learner"
    if run.args.algo == "tabular-q":
        return [
            Entry(f"{run.label} ({m})", fam, "run", d, run.args.seed, run.args.scenario, m == "online")
            for m in ("frozen", "online")
        ]
    return [Entry(run.label, fam, "run", d, run.args.seed, run.args.scenario)]


def resolve_tuners(specs: tuple[str, ...] | list[str], runs_dir: str | None = None) -> list[Entry]:
    """The :class:`Entry` list of tuner specs (names, run folders, ``module:callable``) and of
    every finished run under ``runs_dir``; an unknown spec is a ``ValueError`` naming it."""
    from mas_rukf_env.simulate import fixed_cell, runs_as_tuner
    from mas_rukf_env.tuners import tuner_entry

    out: list[Entry] = []
    for spec in specs:
        if not isinstance(spec, str) or not spec:
            raise ValueError(f"tuner {spec!r}: must be a non-empty string")
        if spec in _SIMULATE:
            fam = "baseline (privileged)" if spec == "oracle" else "baseline"
            out.append(Entry(spec, fam, "simulate", spec))
        elif spec.startswith("fixed:"):
            fixed_cell(spec, "tuner")
            out.append(Entry(spec, "baseline", "simulate", spec))
        elif runs_as_tuner(spec):  # a tuner of the registry: heuristic, ..., a plugin's
            out.append(Entry(spec, tuner_entry(spec).family, "policy", spec))
        elif spec == BEST:
            out.append(Entry(BEST, "baseline", "best", spec))
        elif spec == HINDSIGHT:
            out.append(Entry(HINDSIGHT, "ceiling (privileged)", "hindsight", spec))
        elif spec == EVENT_ORACLE:
            out.append(Entry(EVENT_ORACLE, "ceiling (privileged)", "event", spec))
        elif os.path.isdir(spec):
            out.extend(_run_entries(spec))
        elif _FACTORY.match(spec):
            _load_factory(spec)  # fails now, not in a worker
            out.append(Entry(spec, "user", "factory", spec))
        else:
            raise ValueError(
                f"tuner {spec!r}: not a built-in name ({', '.join(BUILTIN)}), a registered tuner, a run "
                "folder or a module:callable factory"
            )
    if runs_dir is not None:
        if not os.path.isdir(runs_dir):
            raise ValueError(f"runs_dir={runs_dir!r}: not a folder")
        from .train import run_status

        for name in sorted(os.listdir(runs_dir)):
            d = os.path.join(runs_dir, name)
            if os.path.exists(os.path.join(d, "config.json")) and run_status(d)[0] == "complete":
                out.extend(_run_entries(d))
    return out


def _load_factory(spec: str) -> Any:
    mod, _, name = spec.partition(":")
    try:
        fn = getattr(importlib.import_module(mod), name)
    except (ImportError, AttributeError) as e:
        raise ValueError(f"tuner {spec!r}: cannot import it ({e})") from e
    if not callable(fn):
        raise ValueError(f"tuner {spec!r}: not callable")
    return fn


# ---------------------------------------------------------------------------------------------
# 2. episodes


def task_config(task: str, condition: str) -> Any:
    """The task's scenario under ``condition`` (randomised, train or test split)."""
    from mas_rukf_env.envs.base import make_config

    return make_config(task, True, condition)


def episode_row(res: Any, cfg: Any) -> dict[str, float]:
    """The per-episode metrics of the benchmark (see the module docstring)."""
    H = cfg.plant.horizon
    r = res.window_rms("rmse", 0.0, H)
    failed = bool(res.diverged) or not np.isfinite(r)
    ev = res.event_rms() if cfg.events.enabled else float("nan")
    return {
        "rmse_pen": PENALTY if failed else float(r),
        "rmse": float(r),
        "rmse_event": PENALTY if failed and cfg.events.enabled else float(ev),
        "survived": float(not failed),
        "t_div": float(res.t_div),
    }


def _cell_rows(cfg: Any, seed: int) -> list[dict[str, Any]]:
    import mas_rukf_env as mre

    C, D = cfg.grid.shape
    rows = []
    for i in range(C):
        for j in range(D):
            res = mre.simulate(cfg, f"fixed:{i},{j}", seed=seed, record=True)
            rows.append(
                {
                    "cell": (i, j),
                    "res": res,
                    **episode_row(res, cfg),
                    "rmse_0_50": res.window_rms("rmse", 0, cfg.plant.horizon),
                }
            )
    return rows


_RUNS: dict[str, Any] = {}


def benchmark_episode(entry: Entry, cfg: Any, seed: int, best: tuple[int, int] | None) -> dict[str, float]:
    import mas_rukf_env as mre
    from mas_rukf_env.policy_runner import run_policy

    if entry.kind == "simulate":
        return episode_row(mre.simulate(cfg, entry.spec, seed=seed, record=True), cfg)
    if entry.kind == "best":
        assert best is not None
        return episode_row(mre.simulate(cfg, f"fixed:{best[0]},{best[1]}", seed=seed, record=True), cfg)
    if entry.kind == "hindsight":
        rows = _cell_rows(cfg, seed)
        hc = selection.best_fixed_cell(rows, cfg.grid.shape, cfg.plant.horizon)
        return next(episode_row(r["res"], cfg) for r in rows if r["cell"] == hc)
    if entry.kind == "event":
        from mas_rukf_env.agents import EventOracleTuner, widened_grid_config

        assert best is not None
        g = cfg.grid
        tuner = EventOracleTuner(np.log10(g.q_values[best[0]]), np.log10(g.r_values[best[1]]))
        return episode_row(run_policy(widened_grid_config(cfg), tuner, seed), cfg)
    if entry.kind == "policy":
        from mas_rukf_env.agents import make_tuner

        tuner, mode = make_tuner(entry.spec)
        return episode_row(run_policy(cfg, tuner, seed, action_mode=mode), cfg)
    if entry.kind == "factory":
        tuner = _load_factory(entry.spec)()
        return episode_row(run_policy(cfg, tuner, seed), cfg)
    if entry.kind == "run":
        tuner = _load(entry.spec).make_tuner()
        if entry.learn is not None:
            tuner.learn = entry.learn
        return episode_row(run_policy(cfg, tuner, seed), cfg)
    raise ValueError(f"entry kind {entry.kind!r}")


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


def batched_policy_rows(tuner: Any, cfg: Any, seeds: list[int]) -> list[dict[str, float]]:
    """:func:`episode_row` of an SB3 policy tuner (:class:`~mas_rukf_env.agents.SB3PolicyTuner`,
    shared, not recurrent) on the episodes ``seeds``, all stepped in one batched core with one
    policy call per period: the same episodes as ``run_policy(cfg, tuner, seed)`` one by one
    (``tests/train/test_benchmark.py`` holds them equal), ~10x faster."""
    from mas_rukf_env.envs.base import TuningCore

    B, A = len(seeds), cfg.n_agents
    core = TuningCore(cfg, B, tuner.action_mode, record=True, obs_history=tuner.obs_history)
    obs, _ = core.reset(seeds=list(seeds))
    xs: list[list[np.ndarray]] = [[] for _ in range(B)]
    xhs: list[list[np.ndarray]] = [[] for _ in range(B)]
    live = np.arange(B)
    while live.size:
        X = np.asarray(obs, dtype=np.float32).reshape(live.size * A, -1)
        acts, _ = tuner.model.predict(tuner._normalise(X), deterministic=tuner.deterministic)
        if tuner.action_mode == "continuous":
            acts = np.clip(np.asarray(acts, dtype=np.float32).reshape(live.size, A, 2), -1.0, 1.0)
        else:
            acts = np.asarray(acts, dtype=np.int64).reshape(live.size, A)
        obs, _, term, trunc, _ = core.step(acts, index=live, with_infos=False)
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


def _batchable(entry: Entry) -> bool:
    if entry.kind != "run":
        return False
    run = _load(entry.spec)
    return run.args.algo != "tabular-q" and run.args.algo != "recurrent-ppo" and run.args.sharing == "shared"


def _load(d: str) -> Any:
    from .train import load_run

    if d not in _RUNS:
        _RUNS[d] = load_run(d)
    return _RUNS[d]


def _job(job: dict[str, Any]) -> list[dict[str, Any]]:
    """All evaluation seeds of one (tuner, task, condition)."""
    entry: Entry = job["entry"]
    cfg = task_config(job["task"], job["condition"])
    best = tuple(job["best"]) if job.get("best") else None
    rows = []
    batched = (
        batched_policy_rows(_load(entry.spec).make_tuner(), cfg, job["seeds"]) if _batchable(entry) else None
    )
    for k, s in enumerate(job["seeds"]):
        rows.append(
            {
                "task": job["task"],
                "condition": job["condition"],
                "seed": s,
                "tuner": entry.label,
                "family": entry.family,
                "train_seed": entry.train_seed,
                **(batched[k] if batched is not None else benchmark_episode(entry, cfg, s, best)),  # type: ignore[arg-type]
            }
        )
    return rows


def _scan_job(job: dict[str, Any]) -> list[dict[str, Any]]:
    import mas_rukf_env as mre

    cfg = task_config(job["task"], "train")
    i, j = job["cell"]
    out = []
    for s in job["seeds"]:
        res = mre.simulate(cfg, f"fixed:{i},{j}", seed=s, record=True)
        out.append(
            {
                "cell": (i, j),
                **episode_row(res, cfg),
                "rmse_0_50": res.window_rms("rmse", 0, cfg.plant.horizon),
            }
        )
    return out


def _init(threads: int) -> None:
    try:
        import torch

        torch.set_num_threads(threads)
    except ImportError:  # pragma: no cover - the rl extra is optional for built-in tuners
        pass


def _pmap(fn: Any, jobs: list[Any], args: BenchmarkArgs, desc: str) -> list[Any]:
    from .parallel import pmap

    return pmap(
        fn, jobs, args.workers, desc, unit="job", bar=args.progress_bar, initializer=_init, initargs=(1,)
    )


# ---------------------------------------------------------------------------------------------
# 3. the reference


def load_reference(folder: str = REFERENCE) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """``(rows, meta)`` of a reference folder (``rows.csv.gz`` and ``meta.json``); empty if absent."""
    path = os.path.join(folder, "rows.csv.gz")
    meta_path = os.path.join(folder, "meta.json")
    if not os.path.exists(path):
        return [], {}
    with gzip.open(path, "rt", newline="") as f:
        rows = [_typed(r) for r in csv.DictReader(f)]
    meta = json.load(open(meta_path)) if os.path.exists(meta_path) else {}
    return rows, meta


def _typed(r: dict[str, str]) -> dict[str, Any]:
    missing = [k for k in ROW_FIELDS if k not in r]
    if missing:
        raise ValueError(f"reference row without {missing}")
    out: dict[str, Any] = {k: r[k] for k in ("task", "condition", "tuner", "family")}
    out["seed"] = int(r["seed"])
    out["train_seed"] = int(r["train_seed"])
    for k in ("rmse_pen", "rmse", "rmse_event", "survived"):
        out[k] = float(r[k])
    return out


def write_rows(path: str, rows: list[dict[str, Any]]) -> None:
    """Rows as a gzipped CSV, 6 significant digits (byte-stable: no timestamp in the header)."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=ROW_FIELDS, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (f"{r[k]:.6g}" if isinstance(r[k], float) else r[k]) for k in ROW_FIELDS})
    tmp = path + ".tmp"
    with open(tmp, "wb") as f, gzip.GzipFile(filename="", fileobj=f, mode="wb", mtime=0) as g:
        g.write(buf.getvalue().encode())
    os.replace(tmp, path)


def _merge(old: list[dict[str, Any]], new: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """``old`` with the (tuner, task) groups that ``new`` has replaced by ``new``'s."""
    replaced = {(r["tuner"], r["task"], r["train_seed"]) for r in new}
    kept = [r for r in old if (r["tuner"], r["task"], r["train_seed"]) not in replaced]
    return sorted(
        kept + new, key=lambda r: (r["task"], r["tuner"], r["train_seed"], r["condition"], r["seed"])
    )


# ---------------------------------------------------------------------------------------------
# 4. scores


def _table(
    rows: list[dict[str, Any]], tuner: str, task: str, episodes: list[tuple[str, int]]
) -> np.ndarray | None:
    """``(S, E)`` penalised RMSE of ``tuner`` on ``task``: a row per training seed, the columns in
    the order of ``episodes``; ``None`` if the tuner lacks any of those episodes."""
    by_seed: dict[int, dict[tuple[str, int], float]] = defaultdict(dict)
    for r in rows:
        if r["tuner"] == tuner and r["task"] == task:
            by_seed[r["train_seed"]][(r["condition"], r["seed"])] = r["rmse_pen"]
    out = []
    for s in sorted(by_seed):
        d = by_seed[s]
        if not all(e in d for e in episodes):
            return None
        out.append([d[e] for e in episodes])
    return np.array(out) if out else None


def _survival(rows: list[dict[str, Any]], tuner: str, task: str) -> tuple[int, int]:
    v = [r["survived"] for r in rows if r["tuner"] == tuner and r["task"] == task]
    return int(sum(v)), len(v)


def scores(
    rows: list[dict[str, Any]], tasks: tuple[str, ...] = TASKS, n_boot: int = 2000, seed: int = 0
) -> dict[str, Any]:
    """The score table of every tuner in ``rows`` (which must hold the ``best-constant``,
    ``hindsight-best`` and ``event-oracle`` rows of each task): per task the normalised score with
    its interval, per training seed, the paired differences to the best constant and to the
    untrained RUKF, survival; and the aggregate over the tasks the tuner has."""
    rng = np.random.default_rng(seed)
    per_task: dict[str, dict[str, Any]] = {}
    refs: dict[str, dict[str, np.ndarray]] = {}
    for task in tasks:
        eps = sorted({(r["condition"], r["seed"]) for r in rows if r["task"] == task and r["tuner"] == BEST})
        if not eps:
            continue
        bc = _table(rows, BEST, task, eps)
        hs = _table(rows, HINDSIGHT, task, eps)
        eo = _table(rows, EVENT_ORACLE, task, eps)
        if bc is None or hs is None or eo is None:
            continue
        ce = np.minimum(hs[0], eo[0])
        ref = {"best": bc[0], "ceiling": ce, "episodes": np.array(eps, dtype=object)}
        rk = _table(rows, RUKF, task, eps)
        if rk is not None:
            ref["rukf"] = rk[0]
        refs[task] = ref
        per_task[task] = {
            "episodes": len(eps),
            "best_constant": float(bc.mean()),
            "ceiling": float(ce.mean()),
            "headroom": float(1.0 - ce.mean() / bc.mean()),
        }
    tuners = sorted({r["tuner"] for r in rows}, key=lambda t: (t != CEILING, t))
    family = {r["tuner"]: r["family"] for r in rows}
    board: dict[str, Any] = {}
    for t in tuners:
        res: dict[str, Any] = {"family": family[t], "tasks": {}}
        per_seed_scores: dict[str, np.ndarray] = {}
        boots: dict[str, np.ndarray] = {}
        wins: dict[str, dict[str, float]] = {}
        for task, ref in refs.items():
            X = _table(rows, t, task, [tuple(e) for e in ref["episodes"]])
            if X is None:
                continue
            bc, ce = ref["best"], ref["ceiling"]
            den = bc.mean() - ce.mean()
            S, E = X.shape
            sc = (bc.mean() - X.mean()) / den
            seed_sc = (bc.mean() - X.mean(axis=1)) / den
            si = rng.integers(0, S, (n_boot, S))
            ei = rng.integers(0, E, (n_boot, E))
            Xb = X[si[:, :, None], ei[:, None, :]]  # (n_boot, S, E)
            bcb, ceb = bc[ei].mean(1), ce[ei].mean(1)
            seed_b = (bcb[:, None] - Xb.mean(2)) / (bcb - ceb)[:, None]
            boots[task] = seed_b
            sc_b = seed_b.mean(1)
            entry: dict[str, Any] = {
                "score": (float(sc), *map(float, np.quantile(sc_b, [0.025, 0.975]))),
                "rmse": float(X.mean()),
                "train_seeds": S,
                "per_seed_score": [float(v) for v in seed_sc],
                "seeds_beating_best_constant": int((X.mean(axis=1) < bc.mean()).sum()),
                "survival": _survival(rows, t, task),
            }
            wins[task] = {}
            for name in ("best", "rukf"):
                if name not in ref:
                    continue
                Y = ref[name]
                d = X - Y[None, :]
                db = d[si[:, :, None], ei[:, None, :]].mean((1, 2))
                entry[f"diff_vs_{name}"] = (float(d.mean()), *map(float, np.quantile(db, [0.025, 0.975])))
                entry[f"gain_vs_{name}"] = float(1.0 - X.mean() / Y.mean())
                wins[task][name] = float((d < 0).mean() + 0.5 * (d == 0).mean())
            res["tasks"][task] = entry
            per_seed_scores[task] = seed_sc
        if res["tasks"]:
            allsc = np.concatenate(list(per_seed_scores.values()))
            bb = np.concatenate([boots[k] for k in per_seed_scores], axis=1)
            res["aggregate"] = {
                "tasks": len(per_seed_scores),
                "mean": (float(np.mean([v.mean() for v in per_seed_scores.values()])),
                         *map(float, np.quantile(np.mean([boots[k].mean(1) for k in per_seed_scores], axis=0), [0.025, 0.975]))),
                "iqm": (float(stats.iqm(allsc)), *map(float, np.quantile(stats.iqm(bb), [0.025, 0.975]))),
                "poi_vs_best_constant": float(np.mean([w["best"] for w in wins.values() if "best" in w])),
                "poi_vs_rukf": float(np.mean([w["rukf"] for w in wins.values() if "rukf" in w]))
                if any("rukf" in w for w in wins.values())
                else float("nan"),
            }  # fmt: skip
        board[t] = res
    return {"tasks": per_task, "tuners": board}


def ceiling_rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The ``ceiling`` tuner's rows: per episode the better of hindsight-best and event-oracle."""
    idx = {(r["tuner"], r["task"], r["condition"], r["seed"]): r for r in rows}
    out = []
    for (t, task, cond, s), h in idx.items():
        if t != HINDSIGHT or (EVENT_ORACLE, task, cond, s) not in idx:
            continue
        e = idx[(EVENT_ORACLE, task, cond, s)]
        best = h if h["rmse_pen"] <= e["rmse_pen"] else e
        out.append({**best, "tuner": CEILING, "family": "ceiling (privileged)"})
    return out


# ---------------------------------------------------------------------------------------------
# 5. tables, figure


def _f(v: float, d: int = 2) -> str:
    return "—" if not np.isfinite(v) else f"{round(v, d) + 0.0:.{d}f}"


def _ci(t: tuple[float, float, float], d: int = 2) -> str:
    return f"{_f(t[0], d)} [{_f(t[1], d)}, {_f(t[2], d)}]"


def by_condition(
    rows: list[dict[str, Any]], tasks: tuple[str, ...] = TASKS, n_boot: int = 2000
) -> dict[str, Any]:
    """:func:`scores` of both conditions together, with ``"conditions"``: the same table of each
    condition alone (``train``: in distribution; ``test``: under the test split's shift)."""
    board = scores(rows, tasks, n_boot)
    board["conditions"] = {
        c: scores([r for r in rows if r["condition"] == c], tasks, n_boot)
        for c in CONDITIONS
        if any(r["condition"] == c for r in rows)
    }
    return board


def _boards(board: dict[str, Any]) -> dict[str, dict[str, Any]]:
    return board.get("conditions") or {"both": board}


def _seeds(res: dict[str, Any]) -> str:
    return "/".join(map(str, sorted({v["train_seeds"] for v in res["tasks"].values()})))


def markdown(board: dict[str, Any], tasks: tuple[str, ...] = TASKS, highlight: tuple[str, ...] = ()) -> str:
    """The leaderboard as markdown: per condition the headroom, the aggregate and per-task scores,
    and the learners per training seed; ``highlight`` tuners in bold. ``board`` comes from
    :func:`by_condition` (or :func:`scores`: one block for all episodes)."""
    boards = _boards(board)
    label = {"train": "train condition (held-out seeds of the training distribution)",
             "test": "test condition (the test split: shifted noise, faults and dynamics)",
             "both": "both conditions"}  # fmt: skip
    present = [t for t in tasks if any(t in b["tasks"] for b in boards.values())]
    short = {t: t.split("/")[-1] for t in present}
    lines = [
        "| task | condition | best constant (m) | survived | ceiling (m) | headroom |",
        "|---|---|---|---|---|---|",
    ]
    for t in present:
        for c, b in boards.items():
            if t not in b["tasks"]:
                continue
            p = b["tasks"][t]
            sv = b["tuners"].get(BEST, {}).get("tasks", {}).get(t, {}).get("survival", (0, 0))
            lines.append(
                f"| {short[t]} | {c} | {p['best_constant']:.4f} | {sv[0]}/{sv[1]} | {p['ceiling']:.4f} | "
                f"{100 * p['headroom']:.1f} % |"
            )
    names = sorted(
        {n for b in boards.values() for n, r in b["tuners"].items() if "aggregate" in r},
        key=lambda n: (
            -max(b["tuners"].get(n, {}).get("aggregate", {}).get("iqm", (-1e9,))[0] for b in boards.values())
        ),
    )
    conds = list(boards)
    head = "| tuner | family | seeds | tasks | " + " | ".join(
        f"{c}: score mean [95 % CI] | {c}: IQM [95 % CI] | {c}: P(> best const.) | {c}: P(> rukf)"
        for c in conds
    )
    lines += [
        "",
        "Aggregate over the tasks each tuner was run on (`tasks`): compare rows with the same tasks.",
        "",
        head + " |",
        "|---|---|---|---|" + "---|---|---|---|" * len(conds),
    ]
    for n in names:
        cells, fam, seeds, n_tasks = [], "", "", 0
        for c in conds:
            res = boards[c]["tuners"].get(n, {})
            ag = res.get("aggregate")
            if ag is None:
                cells += ["—"] * 4
                continue
            fam, seeds, n_tasks = res["family"], _seeds(res), max(n_tasks, int(ag["tasks"]))
            cells += [_ci(ag["mean"]), _ci(ag["iqm"]), _f(ag["poi_vs_best_constant"]), _f(ag["poi_vs_rukf"])]
        lines.append(
            f"| {f'**{n}**' if n in highlight else n} | {fam} | {seeds} | {n_tasks} | "
            + " | ".join(cells)
            + " |"
        )
    for c in conds:
        b = boards[c]
        lines += ["", f"Per task, {label.get(c, c)}: score [95 % CI] (episodes survived / run)", ""]
        lines += [
            "| tuner | " + " | ".join(short[t] for t in present) + " |",
            "|---|" + "---|" * len(present),
        ]
        for n in names:
            res = b["tuners"].get(n)
            if not res or "aggregate" not in res:
                continue
            row = []
            for t in present:
                v = res["tasks"].get(t)
                row.append("—" if v is None else f"{_ci(v['score'])} ({v['survival'][0]}/{v['survival'][1]})")
            lines.append(f"| {f'**{n}**' if n in highlight else n} | " + " | ".join(row) + " |")
    per_seed = ["| tuner | task | condition | per-seed scores | seeds beating the best constant | "
                "paired diff. vs best constant (m) [95 % CI] | vs rukf (m) [95 % CI] |",
                "|---|---|---|---|---|---|---|"]  # fmt: skip
    for n in names:
        for t in present:
            for c in conds:
                v = boards[c]["tuners"].get(n, {}).get("tasks", {}).get(t)
                if v is None or v["train_seeds"] < 2:
                    continue
                per_seed.append(
                    f"| {n} | {short[t]} | {c} | {', '.join(_f(s) for s in v['per_seed_score'])} | "
                    f"{v['seeds_beating_best_constant']}/{v['train_seeds']} | "
                    f"{_ci(v.get('diff_vs_best', (np.nan,) * 3), 4)} | {_ci(v.get('diff_vs_rukf', (np.nan,) * 3), 4)} |"
                )
    if len(per_seed) > 2:
        lines += ["", "Learners per training seed:", "", *per_seed]
    return "\n".join(lines)


def figure(board: dict[str, Any], path: str, highlight: tuple[str, ...] = ()) -> str:
    """Score bars, one panel per condition: per tuner the IQM of its per-(task, seed) scores with
    the interval, each task's score as a marker; scores below -3 are drawn at -3 and labelled."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    boards = _boards(board)
    names = sorted({n for b in boards.values() for n, r in b["tuners"].items() if "aggregate" in r})
    first = next(iter(boards.values()))  # ordered by the first panel's IQM (the train condition)
    key = {n: first["tuners"].get(n, {}).get("aggregate", {}).get("iqm", (-1e9,))[0] for n in names}
    names.sort(key=lambda n: key[n])
    lo_x = -3.0
    fig, axes = plt.subplots(
        1,
        len(boards),
        figsize=(4.6 * len(boards) + 1.2, 0.34 * max(len(names), 3) + 1.6),
        sharey=True,
        squeeze=False,
    )
    markers = dict(zip(TASKS, "os^D", strict=True))
    for ax, (c, b) in zip(axes[0], boards.items(), strict=True):
        if not names:
            ax.text(0.5, 0.5, "no tuner with scores", ha="center", va="center", transform=ax.transAxes)
        for y, n in enumerate(names):
            ag = b["tuners"].get(n, {}).get("aggregate")
            if ag is None:
                continue
            m, lo, hi = ag["iqm"]
            ax.barh(y, max(m, lo_x), color="#c44e52" if n in highlight else "#8da0cb", alpha=0.8)
            ax.plot([max(lo, lo_x), max(min(hi, 1.6), lo_x)], [y, y], color="k", lw=1.5)
            if m < lo_x:
                ax.text(lo_x + 0.05, y, f"{m:.1f}", va="center", fontsize=6)
            for t, v in b["tuners"][n]["tasks"].items():
                ax.plot(max(v["score"][0], lo_x), y, markers.get(t, "o"), color="k", ms=4, mfc="none")
        for t, mk in markers.items():
            ax.plot([], [], mk, color="k", mfc="none", ms=4, label=t.split("/")[-1])
        ax.axvline(0, color="grey", lw=0.8)
        ax.axvline(1, color="grey", lw=0.8, ls="--")
        ax.set_xlim(lo_x, 1.6)
        ax.set_title(f"{c} condition" if c != "both" else "both conditions", fontsize=9)
        ax.set_xlabel("normalised score (0: best constant, 1: ceiling)\nbar: IQM over (task, seed), 95 % CI")
        if names:
            ax.legend(fontsize=6, loc="lower right", title="task score", title_fontsize=6)
    axes[0][0].set_yticks(range(len(names)), names, fontsize=7)
    axes[0][0].set_ylabel("tuner")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


# ---------------------------------------------------------------------------------------------
# 6. the command


def _best_cells(args: BenchmarkArgs, meta: dict[str, Any]) -> dict[str, tuple[int, int]]:
    """The best constant cell per task: the reference's, or (``--build-reference``) a new scan."""
    cells = {t: tuple(c) for t, c in meta.get("best_cells", {}).items()}
    todo = [t for t in args.tasks if args.build_reference or t not in cells]
    if not todo:
        return cells  # type: ignore[return-value]
    jobs = []
    for t in todo:
        cfg = task_config(t, "train")
        C, D = cfg.grid.shape
        seeds = [SCAN_SEED0 + k for k in range(args.scan_seeds)]
        jobs += [{"task": t, "cell": (i, j), "seeds": seeds} for i in range(C) for j in range(D)]
    out = _pmap(_scan_job, jobs, args, "best-cell scan")
    for t in todo:
        cfg = task_config(t, "train")
        rows = [r for j, rs in zip(jobs, out, strict=True) if j["task"] == t for r in rs]
        cells[t] = selection.best_fixed_cell(rows, cfg.grid.shape, cfg.plant.horizon)
    return cells  # type: ignore[return-value]


BEGIN = "<!-- mas-rukf benchmark: begin -->"
END = "<!-- mas-rukf benchmark: end -->"


def write_docs(path: str, md: str, args: BenchmarkArgs) -> None:
    """Replace the block between :data:`BEGIN` and :data:`END` of ``path`` (appended if absent)."""
    tuners = " ".join(args.tuners)
    cmd = f"mas-rukf benchmark {tuners}".rstrip() + f" --seeds {args.seeds} --docs {path}"
    block = f"{BEGIN}\n_Generated by `{cmd}` from the reference results; do not edit by hand._\n\n{md}\n{END}"
    text = open(path).read() if os.path.exists(path) else ""
    a, b = text.find(BEGIN), text.find(END)
    text = (
        text[:a] + block + text[b + len(END) :] if 0 <= a < b else text.rstrip("\n") + "\n\n" + block + "\n"
    )
    with open(path, "w") as f:
        f.write(text)


def run_benchmark(args: BenchmarkArgs) -> dict[str, Any]:
    """Evaluate ``args.tuners`` (and, with ``build_reference``, the baselines) on the suite, score
    them with the reference's rows, write ``benchmark.json``, ``rows.csv``, ``leaderboard.md`` and
    the figure into ``args.out``, print the table; returns the score table."""
    t0 = time.perf_counter()
    entries = resolve_tuners(args.tuners, args.runs_dir)
    ref_rows, meta = load_reference(args.reference)
    if args.build_reference:
        entries = resolve_tuners(REFERENCE_BASELINES) + entries
    elif not ref_rows:
        raise ValueError(
            f"reference={args.reference!r}: no reference results there (build them with --build-reference)"
        )
    if not entries and not ref_rows:
        raise ValueError("no tuner given (positional TUNER, or --runs-dir)")
    seeds = [EVAL_SEED0 + k for k in range(args.seeds)]
    if ref_rows and not args.build_reference and meta.get("seeds") and meta["seeds"] != args.seeds:
        print(
            f"benchmark: the reference has {meta['seeds']} seeds per condition; scoring on the episodes both have",
            file=sys.stderr,
        )
    best = _best_cells(args, meta)
    jobs = [
        {"entry": e, "task": t, "condition": c, "seeds": seeds, "best": list(best[t])}
        for e in entries
        for t in args.tasks
        if e.task in (None, t)
        for c in args.conditions
    ]
    new = [r for rs in _pmap(_job, jobs, args, "benchmark episodes") for r in rs]
    new_labels = {r["tuner"] for r in new}
    clash = (
        new_labels & {r["tuner"] for r in ref_rows}
        if not (args.build_reference or args.update_reference)
        else set()
    )
    shown = [r for r in ref_rows if r["tuner"] not in clash] if not args.build_reference else []
    if args.build_reference or args.update_reference:
        merged = _merge(
            ref_rows
            if not args.build_reference
            else [r for r in ref_rows if r["family"].startswith("learner")],
            new,
        )
        merged = [r for r in merged if r["tuner"] != CEILING]
        os.makedirs(args.reference, exist_ok=True)
        write_rows(os.path.join(args.reference, "rows.csv.gz"), merged)
        meta = {
            **meta,
            "tasks": list(TASKS),
            "conditions": list(CONDITIONS),
            "seeds": args.seeds,
            "eval_seed0": EVAL_SEED0,
            "scan_seeds": args.scan_seeds if args.build_reference else meta.get("scan_seeds"),
            "best_cells": {t: list(c) for t, c in best.items()},
            "penalty": PENALTY,
        }
        with open(os.path.join(args.reference, "meta.json"), "w") as f:
            json.dump(meta, f, indent=1, sort_keys=True)
        shown = merged
    else:
        shown = shown + [r for r in new]
    allrows = [r for r in shown if r["tuner"] != CEILING]
    allrows += ceiling_rows(allrows)
    board = by_condition(allrows, args.tasks, args.n_boot)
    os.makedirs(args.out, exist_ok=True)
    md = markdown(board, args.tasks, tuple(sorted(new_labels)))
    with open(os.path.join(args.out, "leaderboard.md"), "w") as f:
        f.write(md + "\n")
    with open(os.path.join(args.out, "benchmark.json"), "w") as f:
        json.dump(
            {"args": dataclasses.asdict(args), "best_cells": {t: list(c) for t, c in best.items()}, **board},
            f,
            indent=1,
        )
    with open(os.path.join(args.out, "rows.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=ROW_FIELDS, lineterminator="\n")
        w.writeheader()
        w.writerows({k: r[k] for k in ROW_FIELDS} for r in new)
    fig = figure(board, os.path.join(args.out, f"scores.{args.fig_format}"), tuple(sorted(new_labels)))
    if args.docs:
        write_docs(args.docs, md, args)
    print(md)
    print(f"\nwrote {args.out}/leaderboard.md, benchmark.json, rows.csv, {os.path.basename(fig)} "
          f"({len(new)} episodes in {time.perf_counter() - t0:.0f} s)")  # fmt: skip
    return board
