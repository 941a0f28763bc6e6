"""``mas-rukf evaluate``: trained tuners against the baselines on held-out episodes.

Reads top to bottom:

1. find the trained runs (``--runs DIR ...`` or every run folder under ``--runs-dir``) and group
   them by scenario (preset and overrides);
2. per scenario, a fixed-cell scan on the *training* distribution picks the best fixed cell
   (highest survival, then longest time to divergence, then lowest RMSE after settling, as in
   ``mas-rukf reproduce``);
3. every tuner (each run's final model; the NIS-band heuristic, the best fixed cell, the
   nominal UKF, the oracle UKF (true Q, R) and the AUKF) runs the same seeds under each
   condition: ``train`` (held-out seeds of the training distribution) and ``test`` (the test
   split of the randomisation: noise levels partly outside the training range), so that all
   tuners see the same episode noise for a seed;
4. per tuner, scenario and condition: mean and interquartile mean (IQM) of the true position
   RMSE with stratified-bootstrap 95 % intervals (:mod:`train.stats`; a diverged episode counts
   with ``--penalty-rmse``), survival, AEM_est/REM_est at the end, return, chosen cells, wall
   time; the probability that each deep-RL tuner improves on tabular Q (lower RMSE);
5. CSV, a markdown table, figures (IQM bars, performance profiles, learning curves, chosen-cell
   trajectories) into ``--out``.

``--quick`` first trains PPO (parameter sharing) and tabular Q on ``default/uncertain-dynamics``
with equal budgets (in parallel, one process each) and then evaluates them.
"""

from __future__ import annotations

import csv
import dataclasses
import glob
import json
import math
import os
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import stats

__all__ = ["BASELINES", "EvaluateArgs", "run_evaluate"]

BASELINES = ("heuristic", "best-fixed", "nominal", "oracle", "aukf")
CONDITIONS = ("train", "test")
QUICK_SCENARIO = "default/uncertain-dynamics"


@dataclass(frozen=True)
class EvaluateArgs:
    runs: tuple[str, ...] = field(
        default=(), metadata={"help": "run folders to evaluate (default: every run under --runs-dir)"}
    )
    runs_dir: str = field(default="runs", metadata={"help": "where to discover run folders"})
    scenario: str | None = field(default=None, metadata={"help": "only runs of this scenario preset"})
    seeds: int = field(default=10, metadata={"help": "evaluation seeds per (tuner, scenario, condition)"})
    seed_offset: int = field(
        default=20_000,
        metadata={"help": "evaluation seeds are offset+0..offset+n-1 (training never uses them)"},
    )
    conditions: tuple[str, ...] = field(
        default=CONDITIONS,
        metadata={"help": "train: held-out seeds, training noise ranges; test: the held-out test ranges"},
    )
    baselines: tuple[str, ...] = field(default=BASELINES, metadata={"help": f"baselines among {BASELINES}"})
    scan_seeds: int = field(default=3, metadata={"help": "seeds per cell of the best-fixed-cell scan"})
    penalty_rmse: float = field(default=10.0, metadata={"help": "RMSE (m) a diverged episode counts with"})
    n_boot: int = field(default=2000, metadata={"help": "bootstrap resamples"})
    out: str = field(default="results/evaluate", metadata={"help": "output folder"})
    workers: int = field(default=2, metadata={"help": "worker processes"})
    quick: bool = field(
        default=False,
        metadata={"help": f"train PPO (shared) and tabular Q on {QUICK_SCENARIO} first, then evaluate them"},
    )
    quick_timesteps: int = field(
        default=2_500_000, metadata={"help": "--quick: training timesteps (agent-decisions) of each learner"}
    )
    progress_bar: bool = field(default=True, metadata={"help": "progress bars"})
    torch_threads: int = field(default=1, metadata={"help": "torch threads per process"})


# ---------------------------------------------------------------------------------------------
# 1. runs and scenarios


def discover_runs(args: EvaluateArgs) -> list[str]:
    """Run folders: ``--runs`` as given, else every folder with a config.json under ``--runs-dir``."""
    if args.runs:
        dirs = list(args.runs)
    else:
        dirs = sorted(os.path.dirname(p) for p in glob.glob(os.path.join(args.runs_dir, "*", "config.json")))
    for d in dirs:
        if not os.path.exists(os.path.join(d, "config.json")):
            raise ValueError(f"{d}: not a run folder (no config.json)")
    return dirs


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


def _settle(horizon: float) -> float:
    """Start of the 'after settling' window: 15 s, or 30 % of a horizon shorter than 30 s."""
    return 15.0 if horizon >= 30.0 else 0.3 * horizon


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


def episode_metrics(res: Any, cfg: Any, penalty: float, is_policy: bool) -> dict[str, Any]:
    """The per-episode metrics of a :class:`~mas_rukf_env.simulate.SimResult`."""
    H = cfg.plant.horizon
    ts = _settle(H)
    r_all = res.window_rms("rmse", 0.0, H)
    r_late = res.window_rms("rmse", ts, H)
    failed = bool(res.diverged)
    cells = np.asarray(res.cells).reshape(-1, 2)
    grid = cells[(cells >= 0).all(axis=1)]
    mode = Counter(map(tuple, grid.tolist())).most_common(1)
    Qt, Rt = res.extra["Q_true"], res.extra["R_true"]
    with np.errstate(divide="ignore"):
        log_r = float(np.mean(np.log10(np.diag(Rt) / np.diag(np.asarray(cfg.grid.R_shape)))))
    return {
        "rmse_0_50": r_all,
        "rmse_15_50": r_late,
        "rmse_0_50_pen": penalty if failed or not np.isfinite(r_all) else r_all,
        "rmse_15_50_pen": penalty if failed or not np.isfinite(r_late) else r_late,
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


def _episode_job(job: dict[str, Any]) -> dict[str, Any]:
    """One episode of one tuner: ``job`` names the scenario, condition, tuner and seed."""
    import mas_rukf_env as mre
    from mas_rukf_env.policy_runner import run_policy

    cfg = condition_config(job["scenario"], job["overrides"], job["condition"])
    kind = job["kind"]
    if kind == "run":
        from .train import load_run

        d = job["run_dir"]
        if d not in _RUN_CACHE:
            _RUN_CACHE[d] = load_run(d)
        run = _RUN_CACHE[d]
        res = run_policy(cfg, run.make_tuner(), job["seed"], reward_mode=run.args.reward_mode)
        policy = True
    elif kind == "heuristic":
        from agents.heuristic import NisBandTuner

        res = run_policy(cfg, NisBandTuner(), job["seed"])
        policy = True
    else:
        res = mre.simulate(cfg, kind, seed=job["seed"], record=True)
        policy = False
    row = {
        "scenario": job["group"],
        "condition": job["condition"],
        "tuner": job["tuner"],
        "seed": job["seed"],
        **episode_metrics(res, cfg, job["penalty"], policy),
    }
    if job.get("trajectory"):
        P = res.cells.shape[0]
        row["trajectory"] = {
            "t": ((np.arange(P) + 1) * cfg.tuning.period * cfg.plant.dt).tolist(),
            "cells": np.asarray(res.cells).tolist(),
            "rmse": res.rmse[:: cfg.tuning.period].tolist(),
        }
    return row


def _pmap(fn: Any, jobs: list[dict[str, Any]], workers: int, threads: int, desc: str, bar: bool) -> list[Any]:
    from tqdm import tqdm

    if workers <= 1:
        _init_worker(threads)
        return [fn(j) for j in tqdm(jobs, desc=desc, unit="ep", disable=not bar)]
    with ProcessPoolExecutor(max_workers=workers, initializer=_init_worker, initargs=(threads,)) as ex:
        return list(
            tqdm(ex.map(fn, jobs, chunksize=1), total=len(jobs), desc=desc, unit="ep", disable=not bar)
        )


# ---------------------------------------------------------------------------------------------
# 2. best fixed cell


def best_fixed_cell(rows: list[dict[str, Any]], shape: tuple[int, int]) -> tuple[int, int]:
    """Highest survival, then longest time to divergence, then lowest RMSE after settling."""
    C, D = shape
    keys = []
    for i in range(C):
        for j in range(D):
            sel = [r for r in rows if r["cell"] == (i, j)]
            surv = float(np.mean([r["survived"] for r in sel]))
            tdiv = float(np.mean([r["t_div"] if np.isfinite(r["t_div"]) else 1e9 for r in sel]))
            fin = [r["rmse_15_50"] for r in sel if np.isfinite(r["rmse_15_50"])]
            rm = float(np.mean(fin)) if fin else np.inf
            keys.append((-surv, -tdiv, rm, i, j))
    best = min(keys)
    return best[3], best[4]


def _scan_job(job: dict[str, Any]) -> dict[str, Any]:
    """One episode of a fixed cell through the env (the output filter's trajectory is exactly
    ``simulate(cfg, "fixed:i,j")``'s), so that the scan also measures the env's reward there."""
    from agents.baselines import FixedCellTuner
    from mas_rukf_env.policy_runner import run_policy

    cfg = condition_config(job["scenario"], job["overrides"], "train")
    i, j = job["cell"]
    res = run_policy(cfg, FixedCellTuner((i, j)), job["seed"], action_mode="cell")
    m = episode_metrics(res, cfg, job["penalty"], True)
    return {"group": job["group"], "cell": (i, j), "decisions": int(res.cells.shape[0]), **m}


def scan_table(rows: list[dict[str, Any]], shape: tuple[int, int]) -> dict[str, np.ndarray]:
    """Per cell ``(C, D)``: survival, mean RMSE 15-50 s of the survivors, mean env reward per
    decision (the quantity a policy trained on the env's reward maximises)."""
    C, D = shape
    out = {k: np.full((C, D), np.nan) for k in ("survival", "rmse_15_50", "reward")}
    for i in range(C):
        for j in range(D):
            sel = [r for r in rows if r["cell"] == (i, j)]
            out["survival"][i, j] = np.mean([r["survived"] for r in sel])
            fin = [r["rmse_15_50"] for r in sel if np.isfinite(r["rmse_15_50"])]
            out["rmse_15_50"][i, j] = np.mean(fin) if fin else np.nan
            out["reward"][i, j] = np.mean([r["return"] / max(r["decisions"], 1) for r in sel])
    return out


# ---------------------------------------------------------------------------------------------
# 4. aggregation


def _fin(v: np.ndarray) -> np.ndarray:
    return v[np.isfinite(v)]


def aggregate(rows: list[dict[str, Any]], n_boot: int, conditions: tuple[str, ...]) -> list[dict[str, Any]]:
    """Per (scenario, tuner, condition) and per (scenario, tuner) over all conditions (the
    conditions are the strata of the bootstrap)."""
    out = []
    groups = sorted({r["scenario"] for r in rows})
    tuners = list(dict.fromkeys(r["tuner"] for r in rows))
    for g in groups:
        for tu in tuners:
            for cond in (*conditions, "all"):
                conds = conditions if cond == "all" else (cond,)
                strata_rows = [
                    [r for r in rows if r["scenario"] == g and r["tuner"] == tu and r["condition"] == c]
                    for c in conds
                ]
                if not all(strata_rows):
                    continue
                sel = [r for s in strata_rows for r in s]
                a: dict[str, Any] = {"scenario": g, "tuner": tu, "condition": cond, "n": len(sel)}
                for m in ("rmse_15_50_pen", "rmse_0_50_pen"):
                    strata = [np.array([r[m] for r in s]) for s in strata_rows]
                    for sname, fn in (("iqm", stats.iqm), ("mean", stats.mean)):
                        est, lo, hi = stats.stratified_bootstrap_ci(strata, fn, n_boot=n_boot)  # type: ignore[arg-type]
                        a[f"{m}_{sname}"], a[f"{m}_{sname}_lo"], a[f"{m}_{sname}_hi"] = est, lo, hi
                surv = [np.array([r["survived"] for r in s]) for s in strata_rows]
                a["survival"], a["survival_lo"], a["survival_hi"] = stats.stratified_bootstrap_ci(
                    surv,
                    stats.mean,
                    n_boot=n_boot,  # type: ignore[arg-type]
                )
                for m in ("aem_est_50", "rem_est_50", "return", "wall_s"):
                    v = _fin(np.array([r[m] for r in sel], dtype=np.float64))
                    a[m] = float(v.mean()) if v.size else float("nan")
                    a[m + "_n"] = int(v.size)
                cells = Counter(r["cell_mode"] for r in sel if r["cell_mode"])
                a["cell_mode"] = cells.most_common(1)[0][0] if cells else ""
                a["cells_used"] = len(cells)
                out.append(a)
    return out


def improvement(
    rows: list[dict[str, Any]], x: str, y: str, conditions: tuple[str, ...], n_boot: int
) -> list[dict[str, Any]]:
    """Tuner x against tuner y on the penalised RMSE 15-50 s, per scenario and condition and
    over all conditions (the strata):

    * ``p``: the probability of improvement P(RMSE_x < RMSE_y) (ties one half) over all pairs of
      episodes, as rliable computes it;
    * ``win``: the paired win rate over seeds (every tuner runs the same seeds, i.e. the same
      episode noise), and ``diff``: the mean paired difference RMSE_x - RMSE_y (m).
    """
    out = []
    for g in sorted({r["scenario"] for r in rows}):
        per: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = {}
        for c in conditions:
            vx = {
                r["seed"]: r["rmse_15_50_pen"]
                for r in rows
                if (r["scenario"], r["tuner"], r["condition"]) == (g, x, c)
            }
            vy = {
                r["seed"]: r["rmse_15_50_pen"]
                for r in rows
                if (r["scenario"], r["tuner"], r["condition"]) == (g, y, c)
            }
            common = sorted(set(vx) & set(vy))
            if vx and vy:
                px, py = np.array([vx[k] for k in common]), np.array([vy[k] for k in common])
                win = (px < py) + 0.5 * (px == py)
                per[c] = (np.array(list(vx.values())), np.array(list(vy.values())), win, px - py)
        keys = list(per) + (["all"] if len(per) > 1 else [])
        for c in keys:
            parts = list(per.values()) if c == "all" else [per[c]]
            p, lo, hi = stats.probability_of_improvement(
                [q[0] for q in parts], [q[1] for q in parts], lower_is_better=True, n_boot=n_boot
            )
            row = {"scenario": g, "x": x, "y": y, "condition": c, "p": p, "lo": lo, "hi": hi}
            if all(q[2].size for q in parts):
                w = stats.stratified_bootstrap_ci([q[2] for q in parts], stats.mean, n_boot=n_boot)  # type: ignore[arg-type]
                d = stats.stratified_bootstrap_ci([q[3] for q in parts], stats.mean, n_boot=n_boot)  # type: ignore[arg-type]
                row.update(win=w[0], win_lo=w[1], win_hi=w[2], diff=d[0], diff_lo=d[1], diff_hi=d[2])
            out.append(row)
    return out


def _ci(a: dict[str, Any], key: str, digits: int = 4) -> str:
    v = a[key]
    if not np.isfinite(v):
        return "—"
    return f"{v:.{digits}f} [{a[key + '_lo']:.{digits}f}, {a[key + '_hi']:.{digits}f}]"


def _num(v: float, digits: int = 3) -> str:
    return "—" if not np.isfinite(v) else f"{v:.{digits}g}"


def markdown_table(aggs: list[dict[str, Any]], pois: list[dict[str, Any]], penalty: float) -> str:
    lines = []
    for g in sorted({a["scenario"] for a in aggs}):
        lines += [
            f"**{g}** (RMSE in m; a diverged episode counts as {penalty:g} m; 95% stratified-bootstrap CIs)",
            "",
            "| condition | tuner | n | survival | RMSE 15-50 s IQM | RMSE 15-50 s mean | RMSE 0-50 s IQM "
            "| AEM_est 50 s | REM_est 50 s | return | modal cell | s/episode |",
            "|" + "---|" * 12,
        ]
        for a in (a for a in aggs if a["scenario"] == g):
            lines.append(
                f"| {a['condition']} | {a['tuner']} | {a['n']} | {a['survival']:.2f} "
                f"| {_ci(a, 'rmse_15_50_pen_iqm')} | {_ci(a, 'rmse_15_50_pen_mean')} "
                f"| {_ci(a, 'rmse_0_50_pen_iqm')} | {_num(a['aem_est_50'])} | {_num(a['rem_est_50'])} "
                f"| {_num(a['return'])} | {a['cell_mode'] or '—'} | {a['wall_s']:.2f} |"
            )
        sel = [p for p in pois if p["scenario"] == g]
        if sel:
            lines += [
                "",
                "| X vs Y (lower RMSE 15-50 s is better) | condition | P(X better than Y) | paired win rate "
                "| mean paired difference X - Y (m) |",
                "|---|---|---|---|---|",
            ]
            for p in sel:
                win = f"{p['win']:.2f} [{p['win_lo']:.2f}, {p['win_hi']:.2f}]" if "win" in p else "—"
                diff = f"{p['diff']:+.4f} [{p['diff_lo']:+.4f}, {p['diff_hi']:+.4f}]" if "diff" in p else "—"
                lines.append(
                    f"| {p['x']} vs {p['y']} | {p['condition']} | {p['p']:.2f} [{p['lo']:.2f}, {p['hi']:.2f}] "
                    f"| {win} | {diff} |"
                )
        lines.append("")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------
# 5. figures


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _slug(s: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in s).strip("_")


def _color(tuner: str) -> str:
    if tuner.split("-")[0] in ("ppo", "a2c", "dqn", "sac"):
        return "tab:red"
    return "tab:blue" if tuner.startswith("tabular") else "0.6"


def fig_bars(
    aggs: list[dict[str, Any]], group: str, conditions: tuple[str, ...], penalty: float, path: str
) -> None:
    """IQM (bar) and mean (dot) of the penalised RMSE 15-50 s with 95% CIs, per condition.

    The axis covers the tuners that mostly survive; a tuner whose IQM is the divergence penalty
    is written out instead of drawn."""
    plt = _plt()
    conds = [*conditions, "all"]
    n = len({a["tuner"] for a in aggs if a["scenario"] == group})
    fig, axes = plt.subplots(1, len(conds), figsize=(4.4 * len(conds), 0.42 * n + 1.7), sharey=True)
    axes = np.atleast_1d(axes)
    for ax, c in zip(axes, conds):
        sel = [a for a in aggs if a["scenario"] == group and a["condition"] == c]
        y = np.arange(len(sel))
        iq = np.array([a["rmse_15_50_pen_iqm"] for a in sel])
        lo = np.array([a["rmse_15_50_pen_iqm_lo"] for a in sel])
        hi = np.array([a["rmse_15_50_pen_iqm_hi"] for a in sel])
        ok = iq < 0.5 * penalty
        xmax = 1.25 * float(hi[ok].max()) if ok.any() else penalty * 1.1
        ax.barh(y[ok], iq[ok], xerr=np.vstack([iq - lo, np.minimum(hi, xmax) - iq])[:, ok],
                color=[_color(a["tuner"]) for a, k in zip(sel, ok) if k], alpha=0.85, capsize=3)  # fmt: skip
        ax.plot([a["rmse_15_50_pen_mean"] for a, k in zip(sel, ok) if k], y[ok], "k.", label="mean")
        for kd in np.flatnonzero(~ok):
            ax.text(
                0.02 * xmax,
                int(kd),
                f"diverged: IQM = penalty {penalty:g} m",
                va="center",
                fontsize=7,
                color="0.3",
            )
        for k, a in enumerate(sel):
            ax.text(
                0.99 * xmax, k - 0.3, f"survival {a['survival']:.2f}", ha="right", va="center", fontsize=7
            )
        ax.set_yticks(y, [a["tuner"] for a in sel], fontsize=8)
        ax.set_xlim(0, xmax)
        ax.set_ylim(len(sel) - 0.4, -0.7)
        ax.set_title(f"condition: {c}", fontsize=10)
        ax.set_xlabel("true position RMSE 15-50 s (m)")
        ax.grid(alpha=0.3, axis="x")
    axes[0].legend(fontsize=7, loc="lower right")
    fig.suptitle(
        f"{group}: IQM (bar) with 95% stratified-bootstrap CI, mean (dot); diverged episodes count "
        f"{penalty:g} m",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def fig_profiles(rows: list[dict[str, Any]], group: str, penalty: float, path: str) -> None:
    """Performance profiles: fraction of episodes (all conditions) with RMSE 15-50 s <= tau."""
    plt = _plt()
    sel = [r for r in rows if r["scenario"] == group]
    vals = np.array([r["rmse_15_50_pen"] for r in sel])
    alive = vals[vals < penalty]
    lo = max(float(vals.min()) * 0.8, 1e-4)
    top = float(alive.max()) * 1.3 if alive.size else penalty * 1.2
    taus = np.logspace(np.log10(lo), np.log10(max(top, lo * 2)), 300)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for tu in dict.fromkeys(r["tuner"] for r in sel):
        v = np.array([r["rmse_15_50_pen"] for r in sel if r["tuner"] == tu])
        style = "-" if tu.startswith(("ppo", "a2c", "dqn", "sac", "tabular")) else "--"
        ax.plot(
            taus, (v[None, :] <= taus[:, None]).mean(axis=1), style, label=tu, lw=1.6 if style == "-" else 1.0
        )
    ax.set_xscale("log")
    ticks = [
        v for v in (0.01, 0.02, 0.03, 0.05, 0.1, 0.2, 0.3, 0.5, 1, 2, 3, 5, 10) if taus[0] <= v <= taus[-1]
    ]
    ax.set_xticks(ticks, [f"{v:g}" for v in ticks])
    ax.minorticks_off()
    ax.set_xlabel(r"$\tau$: true position RMSE 15-50 s (m); a diverged episode never counts")
    ax.set_ylabel(r"fraction of episodes with RMSE $\leq \tau$")
    ax.set_title(f"{group}: performance profiles (train and test conditions pooled)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def fig_return_vs_rmse(rows: list[dict[str, Any]], group: str, path: str) -> None:
    """Per episode: the env return against the true RMSE 15-50 s (survivors), for the tuners that
    run through the env: is a higher return a lower error?"""
    plt = _plt()
    sel = [r for r in rows if r["scenario"] == group and np.isfinite(r["return"]) and r["survived"] > 0]
    fig, ax = plt.subplots(figsize=(7, 4.5))
    markers = {"train": "o", "test": "^"}
    for tu in dict.fromkeys(r["tuner"] for r in sel):
        for c, mk in markers.items():
            pts = [(r["return"], r["rmse_15_50"]) for r in sel if r["tuner"] == tu and r["condition"] == c]
            if pts:
                a = np.array(pts)
                ax.scatter(a[:, 0], a[:, 1], marker=mk, s=22, alpha=0.75, color=_color(tu) if _color(tu) != "0.6" else None,
                           label=f"{tu} ({c})")  # fmt: skip
    ax.set_yscale("log")
    ax.set_xlabel("return: sum over decisions of the env reward (mean over agents)")
    ax.set_ylabel("true position RMSE 15-50 s (m)")
    ax.set_title(f"{group}: return against true error, one point per episode", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def fig_scan(
    scan: dict[str, np.ndarray], cfg: Any, best: tuple[int, int], marks: dict[str, str], title: str, path: str
) -> None:
    """Heatmaps over the grid: the env's mean reward per decision with the cell held fixed (what
    a policy trained on that reward climbs) and the true RMSE 15-50 s (what we want low), with
    the best fixed cell and the learners' modal cells marked."""
    plt = _plt()
    from matplotlib import patheffects

    stroke = [patheffects.withStroke(linewidth=1.2, foreground="k")]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.8))
    q, r = cfg.grid.q_values, cfg.grid.r_values
    panels = (
        (axes[0], scan["reward"], "mean env reward per decision (higher: more reward)", "viridis"),
        (axes[1], scan["rmse_15_50"], "true position RMSE 15-50 s, survivors (lower: better)", "viridis_r"),
    )
    for ax, data, label, cmap in panels:
        im = ax.imshow(data, origin="lower", cmap=cmap)
        for i in range(data.shape[0]):
            for j in range(data.shape[1]):
                v = data[i, j]
                txt = "—" if not np.isfinite(v) else f"{v:.3f}"
                if scan["survival"][i, j] < 1:
                    txt += f"\nsurv {scan['survival'][i, j]:.2f}"
                ax.text(j, i, txt, ha="center", va="center", color="w", fontsize=8, path_effects=stroke)
        ax.add_patch(plt.Rectangle((best[1] - 0.5, best[0] - 0.5), 1, 1, fill=False, ec="r", lw=2.5))
        for k, (name, cell) in enumerate(marks.items()):
            ci, cj = (int(v) for v in cell.split(","))
            ax.plot(
                cj - 0.3 + 0.2 * k,
                ci + 0.32,
                marker="os^v"[k % 4],
                color="w",
                mec="k",
                ms=8,
                ls="none",
                label=name,
            )
        ax.set_xticks(range(len(r)), [f"{v:.2g}" for v in r])
        ax.set_yticks(range(len(q)), [f"{v:.2g}" for v in q])
        ax.set_xlabel("r (R = r R_shape)")
        ax.set_ylabel("q (Q = q Q_shape)")
        ax.set_title(label, fontsize=9)
        fig.colorbar(im, ax=ax)
    if marks:
        fig.legend(*axes[0].get_legend_handles_labels(), loc="lower center", ncol=len(marks) + 1, fontsize=8,
                   title="markers: the learners' modal cells", title_fontsize=8)  # fmt: skip
    fig.suptitle(title + "; red square: best fixed cell", fontsize=10)
    fig.tight_layout(rect=(0, 0.08 if marks else 0, 1, 1))
    fig.savefig(path, dpi=100)
    plt.close(fig)


def read_monitor(run_dir: str) -> tuple[np.ndarray, np.ndarray]:
    """(timesteps at each episode's end, reward per step) from the run's monitor CSVs."""
    rs, ls = [], []
    for p in sorted(glob.glob(os.path.join(run_dir, "monitor", "*.monitor.csv"))):
        with open(p) as f:
            lines = [ln for ln in f if not ln.startswith("#")]
        for row in csv.DictReader(lines):
            rs.append(float(row["r"]))
            ls.append(float(row["l"]))
    r, ln = np.array(rs), np.array(ls)
    return np.cumsum(ln), r / np.maximum(ln, 1)


def fig_learning_curves(run_dirs: list[str], labels: list[str], path: str) -> None:
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    for d, lab in zip(run_dirs, labels):
        t, r = read_monitor(d)
        if t.size:
            k = max(1, t.size // 60)
            n = (t.size // k) * k
            axes[0].plot(t[:n].reshape(-1, k)[:, -1], r[:n].reshape(-1, k).mean(axis=1), label=lab)
        p = os.path.join(d, "evaluations.npz")
        if os.path.exists(p):
            with np.load(p) as z:
                if z["timesteps"].size:
                    rm = z["rmse"]
                    axes[1].plot(z["timesteps"], rm.mean(axis=1), "o-", label=lab)
    axes[0].set_title("training episodes: mean reward per decision (binned)", fontsize=10)
    axes[0].set_xlabel("timesteps (agent-decisions)")
    axes[1].set_title("held-out test-split episodes during training: true RMSE 0-end", fontsize=10)
    axes[1].set_xlabel("timesteps (agent-decisions)")
    axes[1].set_ylabel("RMSE (m), diverged = penalty")
    axes[1].set_yscale("log")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def fig_cells(
    trajs: dict[str, dict[str, Any]], best: tuple[int, int], true_cell: str, title: str, path: str
) -> None:
    """Chosen cells over time (mean over agents, band: min-max over agents) of the tuners in
    ``trajs``, against the best fixed cell and the cell nearest the episode's true noise."""
    plt = _plt()
    tc = tuple(int(v) for v in true_cell.split(","))
    fig, axes = plt.subplots(2, 1, figsize=(10, 5.5), sharex=True)
    for name, tr in trajs.items():
        t = np.array(tr["t"])
        cells = np.array(tr["cells"], dtype=np.float64)  # (P, A, 2)
        rl = name.split("-")[0] in ("ppo", "a2c", "dqn", "sac")
        for k, ax in enumerate(axes):
            (line,) = ax.plot(
                t, cells[:, :, k].mean(axis=1), lw=1.8 if rl else 1.1, zorder=3 if rl else 2, label=name
            )
            ax.fill_between(
                t, cells[:, :, k].min(axis=1), cells[:, :, k].max(axis=1), color=line.get_color(), alpha=0.12
            )
    for k, (ax, lab) in enumerate(zip(axes, ("Q index i (q)", "R index j (r)"))):
        ax.axhline(best[k], color="k", lw=1.5, ls="-", alpha=0.6, label=f"best fixed cell {best}")
        ax.axhline(tc[k], color="k", lw=1.0, ls=":", label=f"nearest true noise {tc}")
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, ncol=3)
    axes[1].set_xlabel("t (s)")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------
# main


def _quick_train(args: EvaluateArgs) -> tuple[list[str], dict[str, Any]]:
    """Train PPO (shared) and tabular Q with equal budgets, one process each."""
    import multiprocessing as mp

    from .train import TrainArgs, run_train

    common: dict[str, Any] = {
        "scenario": QUICK_SCENARIO,
        "total_timesteps": args.quick_timesteps,
        "seed": 0,
        "eval_freq": max(50_000, args.quick_timesteps // 10),
        "eval_episodes": 3,
        "checkpoint_freq": max(50_000, args.quick_timesteps // 4),
        "runs_dir": args.runs_dir,
        "torch_threads": args.torch_threads,
    }
    jobs = [
        TrainArgs(algo="ppo", sharing="shared", progress_bar=args.progress_bar, **common),
        TrainArgs(algo="tabular-q", sharing="shared", progress_bar=False, **common),
    ]
    t0 = time.perf_counter()
    if args.workers <= 1:
        outs = [run_train(j) for j in jobs]
    else:
        with ProcessPoolExecutor(max_workers=2, mp_context=mp.get_context("spawn")) as ex:
            outs = [f.result() for f in [ex.submit(run_train, j) for j in jobs]]
    info = {
        "train_wall_s": time.perf_counter() - t0,
        "runs": {o["label"]: {"run_dir": o["run_dir"], **o["timing"]} for o in outs},
    }
    return [o["run_dir"] for o in outs], info


def run_evaluate(args: EvaluateArgs) -> dict[str, Any]:
    import mas_rukf_env as mre

    from .train import load_run

    t_start = time.perf_counter()
    for b in args.baselines:
        if b not in BASELINES:
            raise ValueError(f"baselines: {b!r} is not one of {BASELINES}")
    for c in args.conditions:
        if c not in CONDITIONS:
            raise ValueError(f"conditions: {c!r} is not one of {CONDITIONS}")
    if args.seeds < 1:
        raise ValueError(f"seeds={args.seeds!r}: must be >= 1")
    quick_info: dict[str, Any] = {}
    if args.quick:
        run_dirs, quick_info = _quick_train(args)
    else:
        run_dirs = discover_runs(args)
    runs = [load_run(d) for d in run_dirs]
    if args.scenario is not None:
        runs = [r for r in runs if r.args.scenario == args.scenario]
    if not runs and not args.scenario:
        raise ValueError(
            f"no trained runs found (looked in {list(args.runs) or args.runs_dir}); train one first"
        )
    os.makedirs(args.out, exist_ok=True)

    # groups of runs that share a scenario (preset + overrides); a label used twice gets its seed
    groups: dict[str, dict[str, Any]] = {}
    for r in runs:
        g = group_key(r.args.scenario, r.overrides)
        groups.setdefault(g, {"scenario": r.args.scenario, "overrides": r.overrides, "runs": []})[
            "runs"
        ].append(r)
    if args.scenario is not None and not groups:
        groups[args.scenario] = {"scenario": args.scenario, "overrides": {}, "runs": []}
    labels: dict[str, str] = {}
    for ginfo in groups.values():
        seen = Counter(r.label for r in ginfo["runs"])
        named: Counter[str] = Counter()
        for r in ginfo["runs"]:
            lab = r.label if seen[r.label] == 1 else f"{r.label}@{r.args.seed}"
            named[lab] += 1
            labels[r.run_dir] = lab if named[lab] == 1 else f"{lab}#{named[lab]}"
    mre.simulate(mre.get_scenario("default/uncertain-dynamics", plant__horizon=0.1), "nominal")  # compile

    # 2. best fixed cell per scenario, scanned on the training distribution
    best: dict[str, tuple[int, int]] = {}
    scans: dict[str, dict[str, np.ndarray]] = {}
    if "best-fixed" in args.baselines:
        scan_jobs = []
        for g, info in groups.items():
            C, D = condition_config(info["scenario"], info["overrides"], "train").grid.shape
            for i in range(C):
                for j in range(D):
                    for s in range(args.scan_seeds):
                        scan_jobs.append(
                            {
                                "group": g,
                                "scenario": info["scenario"],
                                "overrides": info["overrides"],
                                "cell": (i, j),
                                "seed": 30_000 + s,
                                "penalty": args.penalty_rmse,
                            }
                        )
        scan = _pmap(
            _scan_job, scan_jobs, args.workers, args.torch_threads, "fixed-cell scan", args.progress_bar
        )
        for g, info in groups.items():
            shape = condition_config(info["scenario"], info["overrides"], "train").grid.shape
            best[g] = best_fixed_cell([r for r in scan if r["group"] == g], shape)
            scans[g] = scan_table([r for r in scan if r["group"] == g], shape)
        _write_csv(
            os.path.join(args.out, "scan.csv"),
            [{k: v for k, v in r.items()} | {"cell": f"{r['cell'][0]},{r['cell'][1]}"} for r in scan],
        )

    # 3. every tuner on the same seeds under each condition
    jobs = []
    for g, info in groups.items():
        tuners: list[tuple[str, dict[str, Any]]] = [
            (labels[r.run_dir], {"kind": "run", "run_dir": r.run_dir}) for r in info["runs"]
        ]
        for b in args.baselines:
            if b == "heuristic":
                tuners.append(("heuristic", {"kind": "heuristic"}))
            elif b == "best-fixed":
                tuners.append(
                    (f"best-fixed {best[g][0]},{best[g][1]}", {"kind": f"fixed:{best[g][0]},{best[g][1]}"})
                )
            else:
                tuners.append((b, {"kind": b}))
        for cond in args.conditions:
            for name, spec in tuners:
                for k in range(args.seeds):
                    jobs.append(
                        {
                            "group": g,
                            "scenario": info["scenario"],
                            "overrides": info["overrides"],
                            "condition": cond,
                            "tuner": name,
                            "seed": args.seed_offset + k,
                            "penalty": args.penalty_rmse,
                            "trajectory": k == 0,
                            **spec,
                        }
                    )
    rows = _pmap(_episode_job, jobs, args.workers, args.torch_threads, "evaluation", args.progress_bar)

    # 4. aggregates and probability of improvement over tabular Q
    aggs = aggregate(rows, args.n_boot, tuple(args.conditions))
    all_tuners = list(dict.fromkeys(r["tuner"] for r in rows))
    pois: list[dict[str, Any]] = []
    for tab in (t for t in all_tuners if t.startswith("tabular-q")):
        for x in (t for t in all_tuners if t.split("-")[0] in ("ppo", "a2c", "dqn", "sac")):
            pois += improvement(rows, x, tab, tuple(args.conditions), args.n_boot)

    # 5. files and figures
    flat = [{k: v for k, v in r.items() if k != "trajectory"} for r in rows]
    _write_csv(os.path.join(args.out, "episodes.csv"), flat)
    _write_csv(os.path.join(args.out, "summary.csv"), aggs)
    if pois:
        _write_csv(os.path.join(args.out, "improvement.csv"), pois)
    table = markdown_table(aggs, pois, args.penalty_rmse)
    with open(os.path.join(args.out, "table.md"), "w") as f:
        f.write(table + "\n")
    figures = []
    for g in groups:
        slug = _slug(g)
        p = os.path.join(args.out, f"bars_{slug}.png")
        fig_bars(aggs, g, tuple(args.conditions), args.penalty_rmse, p)
        figures.append(p)
        p = os.path.join(args.out, f"return_vs_rmse_{slug}.png")
        fig_return_vs_rmse(rows, g, p)
        figures.append(p)
        p = os.path.join(args.out, f"profiles_{slug}.png")
        fig_profiles(rows, g, args.penalty_rmse, p)
        figures.append(p)
        cond = "test" if "test" in args.conditions else args.conditions[0]
        first = [r for r in rows if r["scenario"] == g and r["condition"] == cond and "trajectory" in r]
        keep = {
            r["tuner"]: r["trajectory"]
            for r in first
            if r["tuner"].split("-")[0] in ("ppo", "a2c", "dqn", "sac", "tabular", "heuristic")
        }
        if keep and g in best:
            p = os.path.join(args.out, f"cells_{slug}.png")
            ref = first[0]
            fig_cells(
                keep,
                best[g],
                ref["true_cell"],
                f"{g}, {cond} condition, seed {ref['seed']} (log10 r_true = {ref['log10_r_true']:.2f}): "
                "chosen cells (line: mean over agents, band: range)",
                p,
            )
            figures.append(p)
        if g in scans:
            p = os.path.join(args.out, f"scan_{slug}.png")
            modal = {
                a["tuner"]: a["cell_mode"] for a in aggs if a["scenario"] == g and a["condition"] == "all"
            }
            marks = {
                t: c
                for t, c in modal.items()
                if c and t.split("-")[0] in ("ppo", "a2c", "dqn", "sac", "tabular")
            }
            fig_scan(scans[g], condition_config(groups[g]["scenario"], groups[g]["overrides"], "train"), best[g], marks,
                     f"{g}: fixed cells on the training distribution ({args.scan_seeds} seeds per cell)", p)  # fmt: skip
            figures.append(p)
    if runs:
        p = os.path.join(args.out, "learning_curves.png")
        fig_learning_curves([r.run_dir for r in runs], [labels[r.run_dir] for r in runs], p)
        figures.append(p)
    wall = time.perf_counter() - t_start
    summary = {
        "args": dataclasses.asdict(args),
        "runs": {labels[r.run_dir]: r.run_dir for r in runs},
        "best_cells": {g: list(c) for g, c in best.items()},
        "aggregate": aggs,
        "improvement": pois,
        "quick": quick_info,
        "wall_s": wall,
        "eval_wall_s": wall - quick_info.get("train_wall_s", 0.0),
    }
    with open(os.path.join(args.out, "summary.json"), "w") as f:
        json.dump(summary, f, indent=1, default=_json_default)
    print(table)
    print(f"best fixed cells (scanned on the training distribution): {best}")
    if quick_info:
        for lab, t in quick_info["runs"].items():
            print(
                f"{lab}: {t['timesteps']} timesteps, learn {t['learn_s']:.0f} s, env share "
                f"{100 * t['env_share_of_learn']:.0f}% of learn() ({100 * t['env_share_of_training']:.0f}% "
                f"without evaluation/checkpoints); {t['run_dir']}"
            )
        print(f"training wall time {quick_info['train_wall_s']:.0f} s (both learners in parallel)")
    print(f"figures: {', '.join(figures)}")
    print(f"tables: {os.path.join(args.out, 'table.md')}, summary.csv, episodes.csv in {args.out}")
    print(f"wall time: {wall:.0f} s")
    return summary


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, float) and math.isnan(o):
        return None
    return str(o)


def _write_csv(path: str, rows: list[dict[str, Any]]) -> None:
    if not rows:
        return
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
