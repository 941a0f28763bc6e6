"""The runs, scenarios and episodes of ``mas-rukf evaluate`` (steps 1-3 of its docstring).

Which run folders are evaluated (:func:`discover_runs`: complete runs, duplicates left out),
the scenario groups and their ``train``/``test`` conditions (:func:`condition_config`,
:func:`split_description`), the per-episode metrics (:func:`episode_metrics`), one episode of
a tuner (:func:`episode_job`, run in a worker process; the per-episode hindsight-best cell
:func:`hindsight_best`) and the fixed-cell scan on the training distribution (:func:`_scan_job`,
:func:`scan_table`, the best cell by :func:`mas_rukf_env.train.study.selection.best_fixed_cell`).
:mod:`mas_rukf_env.train.study.evaluate` runs them.
"""

from __future__ import annotations

import dataclasses
import glob
import json
import os
from collections import Counter
from typing import Any

import numpy as np

from mas_rukf_env.resolver import resolve

from ..parallel import pmap
from . import selection
from .eval_args import CONDITIONS, EvaluateArgs

# ---------------------------------------------------------------------------------------------
# 1. runs and scenarios


# TrainArgs fields that do not change what a run learns (two runs that differ only in these
# are the same training, counted once)
_SESSION_ARGS = (
    "runs_dir", "run_name", "resume", "restart", "progress_bar", "torch_threads", "verbose",
    "max_env_memory_gb", "tensorboard", "device",
)  # fmt: skip


def discover_runs(args: EvaluateArgs) -> list[str]:
    """Run folders: ``--runs`` as given, else every folder with a config.json under ``--runs-dir``.

    Runs that are not complete (no final model, a damaged ``final.json`` or config.json, an older
    pickled normaliser) and duplicates (the same training arguments as a run listed earlier, e.g.
    a sweep job that was retried in a second folder) are skipped and reported on stderr."""
    import sys

    from ..learn.train import args_from_config, run_status

    if args.runs:
        dirs = list(args.runs)
    else:
        dirs = sorted(os.path.dirname(p) for p in glob.glob(os.path.join(args.runs_dir, "*", "config.json")))
    for d in dirs:
        if not os.path.exists(os.path.join(d, "config.json")):
            raise ValueError(f"{d}: not a run folder (no config.json)")
    keep: list[str] = []
    skipped: list[str] = []
    seen: dict[str, str] = {}
    for d in dirs:
        status, why = run_status(d)
        if status != "complete":
            skipped.append(f"{d} ({status}: {why})")
            continue
        targs = dataclasses.asdict(args_from_config(d))
        key = json.dumps({k: v for k, v in targs.items() if k not in _SESSION_ARGS}, sort_keys=True)
        if key in seen:
            skipped.append(f"{d} (duplicate of {seen[key]}: the same training arguments)")
            continue
        seen[key] = d
        keep.append(d)
    if skipped:
        print(f"evaluate: skipped {len(skipped)} run folder(s):", file=sys.stderr)
        for line in skipped:
            print(f"  {line}", file=sys.stderr)
    return keep


def group_key(scenario: str, overrides: dict[str, Any]) -> str:
    """The scenario as the tables name it: the preset, plus its overrides if any."""
    if not overrides:
        return scenario
    return scenario + " [" + ", ".join(f"{k}={v}" for k, v in sorted(overrides.items())) + "]"


def condition_config(scenario: str, overrides: dict[str, Any], condition: str) -> Any:
    """The scenario under an evaluation condition (randomised, ``train`` or ``test`` split)."""
    from mas_rukf_env.envs.base import make_config

    if condition not in CONDITIONS:
        raise ValueError(f"condition={condition!r}: must be one of {CONDITIONS}")
    return make_config(scenario, True, condition, **overrides)


def split_description(cfg: Any) -> str:
    """What the ``test`` condition changes against ``train``, read from ``cfg.randomization``."""
    rc = cfg.randomization

    def rng(name: str) -> str:
        te, tr = getattr(rc, f"{name}_test"), getattr(rc, f"{name}_train")
        return f"[{te[0]:g}, {te[1]:g}] instead of [{tr[0]:g}, {tr[1]:g}]"

    parts = [
        f"log10 r {rng('log10_r')}",
        f"log10 velocity q {rng('log10_qv')}",
        f"communication fault scale {rng('fault_scale')}",
    ]
    dyn_te = getattr(rc, "dynamics_scale_test", None)
    dyn_tr = getattr(rc, "dynamics_scale_train", None)
    if dyn_te is not None and dyn_tr is not None and tuple(dyn_te) != tuple(dyn_tr):
        parts.append(f"dynamics fault and disturbance scale {rng('dynamics_scale')}")
        return "the test split shifts the noise levels, the communication faults and the dynamics: " + (
            "; ".join(parts)
        )
    return "the test split shifts noise levels and communication fault scale only: " + "; ".join(parts)


def nearest_true_cell(cfg: Any, Q_true: np.ndarray, R_true: np.ndarray) -> tuple[int, int]:
    """The grid cell whose scales are nearest (in log10) to the episode's true Q and R."""
    Qs = np.diag(np.asarray(cfg.grid.Q_shape))
    Rs = np.diag(np.asarray(cfg.grid.R_shape))
    with np.errstate(divide="ignore"):
        lq = float(np.mean(np.log10(np.maximum(np.diag(Q_true), 1e-300) / Qs)))
        lr = float(np.mean(np.log10(np.maximum(np.diag(R_true), 1e-300) / Rs)))
    i = int(np.argmin(np.abs(np.log10(np.asarray(cfg.grid.q_values)) - lq)))
    j = int(np.argmin(np.abs(np.log10(np.asarray(cfg.grid.r_values)) - lr)))
    return i, j


# ---------------------------------------------------------------------------------------------
# episodes (run in worker processes)

_RUN_CACHE: dict[str, Any] = {}


def _init_worker(threads: int) -> None:
    import torch

    torch.set_num_threads(max(1, threads))


def _peak(series: np.ndarray, t: np.ndarray, t0: float) -> float:
    sel = series[t >= t0 - 1e-9]
    sel = sel[np.isfinite(sel)]
    return float(sel.max()) if sel.size else float("nan")


def episode_metrics(res: Any, cfg: Any, penalty: float, is_policy: bool) -> dict[str, Any]:
    """The per-episode metrics of a :class:`~mas_rukf_env.simulate.SimResult`.

    RMSE windows (:mod:`mas_rukf_env.train.study.selection`): ``0_50`` the whole episode, ``5_15`` the fault window,
    ``15_50`` after settling; ``*_pen`` count a diverged episode with ``penalty``. The peak true
    AEM is over the whole episode (``aem_true_peak``; its start is the initial condition's
    transient, the same for every tuner) and from the fault window's start on
    (``aem_true_peak_fault``: how close the tuner came to losing the plant).
    """
    H = cfg.plant.horizon
    f0, f1 = selection.fault_window(H)
    s0, _ = selection.settle_window(H)
    r_all = res.window_rms("rmse", 0.0, H)
    r_fault = res.window_rms("rmse", f0, f1)
    r_late = res.window_rms("rmse", s0, H)
    failed = bool(res.diverged)
    cells = np.asarray(res.cells).reshape(-1, 2)
    grid = cells[(cells >= 0).all(axis=1)]
    mode = Counter(map(tuple, grid.tolist())).most_common(1)
    Qt, Rt = res.extra["Q_true"], res.extra["R_true"]
    with np.errstate(divide="ignore"):
        log_r = float(np.mean(np.log10(np.diag(Rt) / np.diag(np.asarray(cfg.grid.R_shape)))))
    t = np.asarray(res.t)
    aem_true = np.asarray(res.aem_true)
    return {
        "rmse_0_50": r_all,
        "rmse_5_15": r_fault,
        "rmse_15_50": r_late,
        "rmse_0_50_pen": penalty if failed or not np.isfinite(r_all) else r_all,
        "rmse_5_15_pen": penalty if failed else r_fault,
        "rmse_15_50_pen": penalty if failed or not np.isfinite(r_late) else r_late,
        "aem_true_peak": _peak(aem_true, t, 0.0),
        "aem_true_peak_fault": _peak(aem_true, t, f0),
        "aem_est_50": res.at("aem", H),
        "rem_est_50": res.at("rem", H),
        "survived": float(not failed),
        "t_div": float(res.t_div),
        "return": float(res.rewards.mean(axis=1).sum()) if is_policy and res.rewards.size else float("nan"),
        "cell_mode": f"{mode[0][0][0]},{mode[0][0][1]}" if mode else "",
        "cell_q_mean": float(grid[:, 0].mean()) if grid.size else float("nan"),
        "cell_r_mean": float(grid[:, 1].mean()) if grid.size else float("nan"),
        "log10_r_true": log_r,
        "true_cell": "{},{}".format(*nearest_true_cell(cfg, Qt, Rt)),
        "wall_s": float(res.wall_time),
    }


def hindsight_best(cfg: Any, seed: int, penalty: float) -> tuple[Any, tuple[int, int]]:
    """The episode ``seed`` of ``cfg`` with every fixed cell; the best by :mod:`mas_rukf_env.train.study.selection`
    on this one episode (the lowest penalised 0-50 s RMSE). Returns ``(result, cell)``."""
    import mas_rukf_env as mre

    C, D = cfg.grid.shape
    results, rows = {}, []
    for i in range(C):
        for j in range(D):
            res = mre.simulate(cfg, f"fixed:{i},{j}", seed=seed, record=True)
            results[(i, j)] = res
            rows.append({"cell": (i, j), **episode_metrics(res, cfg, penalty, False)})
    cell = selection.best_fixed_cell(rows, (C, D), cfg.plant.horizon)
    return results[cell], cell


def episode_job(job: dict[str, Any]) -> dict[str, Any]:
    """One episode of one tuner: ``job`` names the scenario, condition, tuner and seed."""
    import mas_rukf_env as mre
    from mas_rukf_env.policy_runner import run_policy

    cfg = condition_config(job["scenario"], job["overrides"], job["condition"])
    kind = job["kind"]
    extra: dict[str, Any] = {}
    if kind == "run":
        from ..learn.train import load_run

        d = job["run_dir"]
        if d not in _RUN_CACHE:
            _RUN_CACHE[d] = load_run(d)
        run = _RUN_CACHE[d]
        tuner = run.make_tuner()  # a fresh tuner (tabular: the saved tables) for every episode
        if job.get("learn") is not None:
            tuner.learn = bool(job["learn"])  # tabular Q: frozen or still learning online
        # the run's env as config.json has it (its run name is only a label)
        res = run_policy(
            cfg, tuner, job["seed"], reward_mode=run.args.reward_mode, obs_history=run.args.obs_history
        )
        policy = True
    elif kind == "hindsight-best":
        res, cell = hindsight_best(cfg, job["seed"], job["penalty"])
        extra["hindsight_cell"] = f"{cell[0]},{cell[1]}"
        policy = False
    else:  # a compiled estimator, or a tuner of the registry (heuristic, ..., a plugin's)
        res = mre.simulate(cfg, kind, seed=job["seed"], record=True)
        policy = not resolve(kind).compiled
    row = {
        "scenario": job["group"],
        "condition": job["condition"],
        "tuner": job["tuner"],
        "family": job["family"],
        "reward_mode": job.get("reward_mode", ""),
        "train_seed": job.get("train_seed"),
        "seed": job["seed"],
        **episode_metrics(res, cfg, job["penalty"], policy),
        **extra,
    }
    if job.get("trajectory"):
        P = res.cells.shape[0]
        row["trajectory"] = {
            "t": ((np.arange(P) + 1) * cfg.tuning.period * cfg.plant.dt).tolist(),
            "cells": np.asarray(res.cells).tolist(),
            "rmse": res.rmse[:: cfg.tuning.period].tolist(),
        }
    return row


def pmap_with_threads(
    fn: Any, jobs: list[dict[str, Any]], workers: int, threads: int, desc: str, bar: bool
) -> list[Any]:
    """:func:`mas_rukf_env.train.parallel.pmap` with torch's thread count set in every worker."""
    return pmap(fn, jobs, workers, desc, unit="ep", bar=bar, initializer=_init_worker, initargs=(threads,))


# ---------------------------------------------------------------------------------------------
# 2. best fixed cell


def best_fixed_cell(rows: list[dict[str, Any]], shape: tuple[int, int], horizon: float) -> tuple[int, int]:
    """The best cell of a scan: :func:`mas_rukf_env.train.study.selection.best_fixed_cell` (one rule for every command)."""
    return selection.best_fixed_cell(rows, shape, horizon)


def _scan_job(job: dict[str, Any]) -> dict[str, Any]:
    """One episode of a fixed cell through the env (the output filter's trajectory is exactly
    ``simulate(cfg, "fixed:i,j")``'s), so that the scan also measures the env's reward there."""
    from mas_rukf_env.agents.baselines import FixedCellTuner

    from mas_rukf_env.policy_runner import run_policy

    cfg = condition_config(job["scenario"], job["overrides"], "train")
    i, j = job["cell"]
    res = run_policy(cfg, FixedCellTuner((i, j)), job["seed"], action_mode="cell")
    m = episode_metrics(res, cfg, job["penalty"], True)
    return {"group": job["group"], "cell": (i, j), "decisions": int(res.cells.shape[0]), **m}


def scan_table(rows: list[dict[str, Any]], shape: tuple[int, int]) -> dict[str, np.ndarray]:
    """Per cell ``(C, D)``: survival, mean RMSE 0-50 s and 15-50 s of the survivors
    (:func:`mas_rukf_env.train.study.selection.scan_table`), mean env reward per decision (the
    quantity a policy trained on the env's reward maximises)."""
    C, D = shape
    out = selection.scan_table(rows, shape) | {"reward": np.full((C, D), np.nan)}
    for i in range(C):
        for j in range(D):
            sel = [r for r in rows if r["cell"] == (i, j)]
            out["reward"][i, j] = np.mean([r["return"] / max(r["decisions"], 1) for r in sel])
    return out
