"""``mas-rukf evaluate``: trained tuners against the baselines on held-out episodes.

Reads top to bottom:

1. find the trained runs (``--runs DIR ...`` or every run folder under ``--runs-dir``) and group
   them by scenario (preset and overrides). Runs with the same label (algorithm, sharing,
   reward) and different training seeds are *one* tuner: its intervals cover the training
   seeds as well as the evaluation episodes;
2. per scenario, a fixed-cell scan on the *training* distribution picks the best fixed cell by
   the rule of :mod:`mas_rukf_env.train.study.selection` (survival, then whole-episode true RMSE, then time lost to
   divergence, then the cell index), the same rule as ``mas-rukf reproduce``;
3. every tuner runs the same evaluation seeds under each condition, so that all tuners see the
   same episode noise for a seed and every comparison is paired: ``train`` (held-out seeds of
   the training distribution) and ``test`` (the test split of the randomisation,
   :func:`split_description`). Tuners: each run's final model (tabular Q twice: frozen and
   still learning online); the baselines ``rukf`` (the untrained safe RUKF, online learning
   only), the best fixed cell, the per-episode hindsight-best fixed cell (every cell run on the
   episode, the lowest penalised 0-50 s RMSE kept: the ceiling of any constant tuner), the
   NIS-band heuristic, the nominal UKF, the oracle UKF (true Q, R), the AUKF and the Sage-Husa and VB adaptive UKFs;
4. per tuner, scenario and condition: IQM and mean of the true position RMSE over the whole
   episode (0-50 s, the primary metric), the fault window (5-15 s) and after settling
   (15-50 s), with 95 % intervals (a stratified bootstrap over the evaluation episodes; for a
   tuner with several training seeds a hierarchical bootstrap, training seeds then the shared
   evaluation episodes, :func:`mas_rukf_env.train.study.stats.hierarchical_bootstrap_ci`), the spread of the
   per-training-seed means, survival, the peak true AEM, AEM_est/REM_est at the end, return,
   chosen cells, wall time. Paired comparisons on the penalised 0-50 s RMSE: every learner
   against every baseline, and learners against each other only when they were trained on the
   same reward mode; the mean paired difference (hierarchical bootstrap over training seeds)
   and the paired win rate (Wilson interval);
5. CSV, a markdown table, figures (IQM bars, performance profiles, learning curves, chosen-cell
   trajectories, the scan) into ``--out``.

``--protocol`` first trains every learner of ``--learners`` on ``--train-seeds`` training seeds
with the same budget of ``--budget`` agent-decisions (``--workers`` processes at a time) and then
evaluates them. ``--quick`` is its small special case: PPO (shared) and tabular Q, one seed each.

This module trains (``--protocol``), runs the steps and writes the files; the arguments are in
:mod:`~mas_rukf_env.train.study.eval_args`, steps 1-3 (runs, scenarios, episodes, the scan) in
:mod:`~mas_rukf_env.train.study.eval_episodes`, step 4 in
:mod:`~mas_rukf_env.train.study.eval_tables` and the figures in
:mod:`~mas_rukf_env.train.study.eval_figures`.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np

from mas_rukf_env.envs.spec import check_obs_history

from ..args import check_each
from ..learn.train_base import is_deep_rl
from . import selection
from .eval_args import (
    BASELINE_CHOICES,
    BASELINE_LABELS,
    BASELINES,
    CONDITIONS,
    QUICK_SCENARIO,
    TABULAR_MODES,
    EvaluateArgs,
)
from .eval_episodes import (
    _scan_job,
    best_fixed_cell,
    condition_config,
    discover_runs,
    episode_job,
    group_key,
    pmap_with_threads,
    scan_table,
    split_description,
)
from .eval_episodes import episode_metrics as episode_metrics
from .eval_episodes import hindsight_best as hindsight_best
from .eval_episodes import nearest_true_cell as nearest_true_cell
from .eval_figures import (
    fig_bars,
    fig_cells,
    fig_learning_curves,
    fig_profiles,
    fig_return_vs_rmse,
    fig_scan,
    filename_slug,
)
from .eval_tables import PRIMARY, aggregate, comparisons, improvement, markdown_table
from .figures import check_figure_args, figure_path

__all__ = ["BASELINES", "EvaluateArgs", "run_evaluate"]

# ---------------------------------------------------------------------------------------------
# main


def parse_learner(spec: str) -> tuple[str, str, int]:
    """``"ppo:shared"`` -> ("ppo", "shared", 1); a bare algorithm takes ``shared``; a third
    part ``hK`` sets the observation history (``"ppo:shared:h4"`` -> ("ppo", "shared", 4))."""
    algo, _, rest = spec.partition(":")
    sharing, _, hist = rest.partition(":")
    if not hist:
        return algo, sharing or "shared", 1
    if not (hist[0] == "h" and hist[1:].isdigit()):
        raise ValueError(f"learners: {spec!r}: the third part must be hK, the observation history (h4)")
    try:
        return algo, sharing or "shared", check_obs_history(int(hist[1:]))
    except ValueError as e:
        raise ValueError(f"learners: {spec!r}: {e}") from None


def _train_one(targs: Any) -> dict[str, Any]:
    """One training run in a worker process, with its wall time (spawned: a fresh interpreter)."""
    from ..learn.train import run_train

    t0 = time.perf_counter()
    out = run_train(targs)
    out["wall_s"] = time.perf_counter() - t0
    return out


def train_learners(
    args: EvaluateArgs, learners: tuple[str, ...], n_seeds: int, budget: int
) -> tuple[list[str], dict[str, Any]]:
    """Train every learner on training seeds ``0..n_seeds-1`` with the same ``budget`` of
    agent-decisions, ``args.workers`` processes at a time (spawned), with a bar over runs."""
    import multiprocessing as mp
    from concurrent.futures import as_completed

    from tqdm import tqdm

    from ..learn.train import TrainArgs

    if n_seeds < 1:
        raise ValueError(f"train_seeds={n_seeds!r}: must be >= 1")
    if budget < 1:
        raise ValueError(f"budget={budget!r}: must be >= 1")
    options = json.loads(args.train_options) if args.train_options else {}
    if not isinstance(options, dict):
        raise ValueError(f"train_options={args.train_options!r}: must be a JSON object")
    scenarios = args.scenario or (QUICK_SCENARIO,)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    common: dict[str, Any] = {
        "total_timesteps": budget,
        "eval_freq": max(50_000, budget // 10),
        "eval_episodes": 3,
        "checkpoint_freq": max(50_000, budget // 4),
        "runs_dir": args.runs_dir,
        "torch_threads": args.torch_threads,
        "overrides": tuple(args.train_overrides),
        "progress_bar": False,
        **({"reward_mode": args.reward_mode} if args.reward_mode is not None else {}),
        **options,
    }
    jobs = []
    for seed in range(n_seeds):  # seed-major: the pool works on every learner from the start
        for scenario in scenarios:
            for spec in learners:
                algo, sharing, hist = parse_learner(spec)
                h = f"-h{hist}" if hist > 1 else ""
                name = f"{scenario}__{algo}-{sharing}{h}__{seed}__{stamp}"
                jobs.append(
                    TrainArgs(
                        algo=algo,
                        sharing=sharing,
                        seed=seed,
                        run_name=name,
                        scenario=scenario,
                        **{"obs_history": hist, **common},
                    )
                )
    t0 = time.perf_counter()
    outs: list[dict[str, Any]] = []
    bar = tqdm(total=len(jobs), desc="training", unit="run", disable=not args.progress_bar)
    if args.workers <= 1:
        for j in jobs:
            outs.append(_train_one(j))
            bar.update()
    else:
        with ProcessPoolExecutor(max_workers=args.workers, mp_context=mp.get_context("spawn")) as ex:
            futures = {ex.submit(_train_one, j): k for k, j in enumerate(jobs)}
            done: dict[int, dict[str, Any]] = {}
            for f in as_completed(futures):
                done[futures[f]] = f.result()
                bar.update()
            outs = [done[k] for k in range(len(jobs))]
    bar.close()
    info = {
        "scenario": scenarios[0] if len(scenarios) == 1 else list(scenarios),
        "learners": list(learners),
        "train_seeds": n_seeds,
        "budget": budget,
        "reward_mode": args.reward_mode,
        "workers": args.workers,
        "train_wall_s": time.perf_counter() - t0,
        "runs": {
            (f"{o['label']}@{j.seed}" if len(scenarios) == 1 else f"{j.scenario}:{o['label']}@{j.seed}"): {
                "run_dir": o["run_dir"],
                "wall_s": o["wall_s"],
                **o["timing"],
            }
            for o, j in zip(outs, jobs)
        },
    }
    return [o["run_dir"] for o in outs], info


def _tuner_specs(
    info: dict[str, Any], base: dict[str, str], best: tuple[int, int] | None, args: EvaluateArgs
) -> list[tuple[str, dict[str, Any]]]:
    """(label, job fields) of every tuner of a scenario group: the runs, then the baselines."""
    out: list[tuple[str, dict[str, Any]]] = []
    for r in info["runs"]:
        spec = {"kind": "run", "run_dir": r.run_dir, "family": "learner", "train_seed": r.args.seed,
                "reward_mode": r.args.reward_mode}  # fmt: skip
        if r.args.algo == "tabular-q":
            for mode in args.tabular_modes:
                out.append((f"{base[r.run_dir]} ({mode})", {**spec, "learn": mode == "online"}))
        else:
            out.append((base[r.run_dir], spec))
    for b in args.baselines:
        spec = {"family": "baseline"}
        if b == "best-fixed":
            assert best is not None
            out.append((f"best-fixed {best[0]},{best[1]}", {**spec, "kind": f"fixed:{best[0]},{best[1]}"}))
        else:
            out.append((BASELINE_LABELS.get(b, b), {**spec, "kind": b}))
    return out


def run_evaluate(args: EvaluateArgs) -> dict[str, Any]:
    import mas_rukf_env as mre

    from ..learn.train import load_run

    t_start = time.perf_counter()
    check_each(
        "baselines",
        args.baselines,
        BASELINE_CHOICES,
        f"is not one of {BASELINE_CHOICES} nor a registered tuner",
    )
    check_each("conditions", args.conditions, CONDITIONS)
    check_each("tabular_modes", args.tabular_modes, TABULAR_MODES)
    if args.seeds < 1:
        raise ValueError(f"seeds={args.seeds!r}: must be >= 1")
    if args.protocol and args.quick:
        raise ValueError("protocol and quick: choose one")
    check_figure_args(args.fig_format, args.dpi)
    training: dict[str, Any] = {}
    if args.protocol:
        run_dirs, training = train_learners(args, args.learners, args.train_seeds, args.budget)
    elif args.quick:
        run_dirs, training = train_learners(args, ("ppo:shared", "tabular-q"), 1, args.quick_timesteps)
    else:
        run_dirs = discover_runs(args)
    runs = [load_run(d) for d in run_dirs]
    if args.scenario:
        runs = [r for r in runs if r.args.scenario in args.scenario]
    if not runs and not args.scenario:
        raise ValueError(
            f"no trained runs found (looked in {list(args.runs) or args.runs_dir}); train one first"
        )
    os.makedirs(args.out, exist_ok=True)

    # groups of runs that share a scenario (preset + overrides); runs with the same label are one
    # tuner over their training seeds (a second run of the same label and seed: label#2)
    groups: dict[str, dict[str, Any]] = {}
    for r in runs:
        g = group_key(r.args.scenario, r.overrides)
        groups.setdefault(g, {"scenario": r.args.scenario, "overrides": r.overrides, "runs": []})[
            "runs"
        ].append(r)
    for sc in args.scenario:  # a listed preset without runs: its baselines
        if not any(i["scenario"] == sc for i in groups.values()):
            groups[sc] = {"scenario": sc, "overrides": {}, "runs": []}
    base: dict[str, str] = {}
    for ginfo in groups.values():
        named: Counter[tuple[str, int]] = Counter()
        for r in ginfo["runs"]:
            named[(r.label, r.args.seed)] += 1
            k = named[(r.label, r.args.seed)]
            base[r.run_dir] = r.label if k == 1 else f"{r.label}#{k}"
    run_names = {r.run_dir: f"{base[r.run_dir]}@{r.args.seed}" for r in runs}
    splits = {
        g: split_description(condition_config(i["scenario"], i["overrides"], "test"))
        for g, i in groups.items()
    }
    # the RMSE windows of each group's horizon, for the labels of tables and figures
    windows = {
        g: selection.window_labels(condition_config(i["scenario"], i["overrides"], "train").plant.horizon)
        for g, i in groups.items()
    }
    mre.simulate(mre.get_scenario("default/uncertain-dynamics", plant__horizon=0.1), "nominal")  # compile

    # 2. best fixed cell per scenario, scanned on the training distribution
    best: dict[str, tuple[int, int]] = {}
    scans: dict[str, dict[str, np.ndarray]] = {}
    if "best-fixed" in args.baselines:
        scan_jobs = []
        for g, info in groups.items():
            scan_jobs += selection.scan_jobs(
                condition_config(info["scenario"], info["overrides"], "train").grid.shape,
                [30_000 + s for s in range(args.scan_seeds)],
                group=g,
                scenario=info["scenario"],
                overrides=info["overrides"],
                penalty=args.penalty_rmse,
            )
        scan = pmap_with_threads(
            _scan_job, scan_jobs, args.workers, args.torch_threads, "fixed-cell scan", args.progress_bar
        )
        for g, info in groups.items():
            cfg_tr = condition_config(info["scenario"], info["overrides"], "train")
            mine = [r for r in scan if r["group"] == g]
            best[g] = best_fixed_cell(mine, cfg_tr.grid.shape, cfg_tr.plant.horizon)
            scans[g] = scan_table(mine, cfg_tr.grid.shape)
        _write_csv(
            os.path.join(args.out, "scan.csv"),
            [{k: v for k, v in r.items()} | {"cell": f"{r['cell'][0]},{r['cell'][1]}"} for r in scan],
        )

    # 3. every tuner on the same seeds under each condition
    jobs = []
    for g, info in groups.items():
        first_seed: dict[str, str] = {}
        for r in info["runs"]:
            first_seed.setdefault(base[r.run_dir], r.run_dir)
        for name, spec in _tuner_specs(info, base, best.get(g), args):
            traj = spec.get("run_dir") is None or first_seed.get(base[spec["run_dir"]]) == spec["run_dir"]
            for cond in args.conditions:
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
                            "trajectory": k == 0 and traj,
                            **spec,
                        }
                    )
    rows = pmap_with_threads(
        episode_job, jobs, args.workers, args.torch_threads, "evaluation", args.progress_bar
    )

    # 4. aggregates and paired comparisons on the penalised RMSE 0-50 s
    aggs = aggregate(rows, args.n_boot, tuple(args.conditions))
    pois: list[dict[str, Any]] = []
    for x, y in comparisons(aggs):
        pois += improvement(rows, x, y, tuple(args.conditions), args.n_boot)

    # 5. files and figures
    flat = [{k: v for k, v in r.items() if k != "trajectory"} for r in rows]
    _write_csv(os.path.join(args.out, "episodes.csv"), flat)
    _write_csv(os.path.join(args.out, "summary.csv"), aggs)
    if pois:
        _write_csv(os.path.join(args.out, "improvement.csv"), pois)
    table = markdown_table(aggs, pois, args.penalty_rmse, splits, windows)
    with open(os.path.join(args.out, "table.md"), "w") as f:
        f.write(table + "\n")
    figures = []

    def learner(t: str) -> bool:
        return is_deep_rl(t) or t.startswith("tabular")

    for g in groups:
        slug = filename_slug(g)
        win, fmt, dpi = windows[g]["all"], args.fig_format, args.dpi
        p = figure_path(args.out, f"bars_{slug}", fmt)
        fig_bars(aggs, g, tuple(args.conditions), args.penalty_rmse, p, win, dpi)
        figures.append(p)
        p = figure_path(args.out, f"return_vs_rmse_{slug}", fmt)
        fig_return_vs_rmse(rows, g, p, win, dpi)
        figures.append(p)
        p = figure_path(args.out, f"profiles_{slug}", fmt)
        fig_profiles(rows, g, args.penalty_rmse, p, win, dpi)
        figures.append(p)
        cond = "test" if "test" in args.conditions else args.conditions[0]
        first = [r for r in rows if r["scenario"] == g and r["condition"] == cond and "trajectory" in r]
        keep = {
            r["tuner"]: r["trajectory"]
            for r in first
            if learner(r["tuner"]) or r["tuner"].startswith("heuristic")
        }
        if keep and g in best:
            p = figure_path(args.out, f"cells_{slug}", fmt)
            ref = first[0]
            fig_cells(
                keep,
                best[g],
                ref["true_cell"],
                f"{g}, {cond} condition, seed {ref['seed']} (log10 r_true = {ref['log10_r_true']:.2f}): "
                "chosen cells (line: mean over agents, band: range; learners: first training seed)",
                p,
                dpi,
            )
            figures.append(p)
        if g in scans:
            p = figure_path(args.out, f"scan_{slug}", fmt)
            modal = {
                a["tuner"]: a["cell_mode"] for a in aggs if a["scenario"] == g and a["condition"] == "all"
            }
            marks = {t: c for t, c in modal.items() if c and learner(t)}
            fig_scan(scans[g], condition_config(groups[g]["scenario"], groups[g]["overrides"], "train"), best[g], marks,
                     f"{g}: fixed cells on the training distribution ({args.scan_seeds} seeds per cell)", p, dpi)  # fmt: skip
            figures.append(p)
    if runs:
        p = figure_path(args.out, "learning_curves", args.fig_format)
        fig_learning_curves([r.run_dir for r in runs], [run_names[r.run_dir] for r in runs], p, args.dpi)
        figures.append(p)
    wall = time.perf_counter() - t_start
    by_label: dict[str, list[str]] = {}
    for r in runs:
        by_label.setdefault(base[r.run_dir], []).append(r.run_dir)
    summary = {
        "args": dataclasses.asdict(args),
        "runs": by_label,
        "best_cells": {g: list(c) for g, c in best.items()},
        "splits": splits,
        "primary_metric": PRIMARY,
        "aggregate": aggs,
        "improvement": pois,
        "training": training,
        "quick": training if args.quick else {},
        "wall_s": wall,
        "eval_wall_s": wall - training.get("train_wall_s", 0.0),
    }
    with open(os.path.join(args.out, "summary.json"), "w") as f:
        json.dump(summary, f, indent=1, default=_json_default)
    print(table)
    print(f"best fixed cells (scanned on the training distribution): {best}")
    if training:
        for lab, t in training["runs"].items():
            print(
                f"{lab}: {t['timesteps']} timesteps, wall {t['wall_s']:.0f} s, learn {t['learn_s']:.0f} s, env share "
                f"{100 * t['env_share_of_learn']:.0f}% of learn() ({100 * t['env_share_of_training']:.0f}% "
                f"without evaluation/checkpoints); {t['run_dir']}"
            )
        print(
            f"training: budget {training['budget']} agent-decisions per run, {len(training['runs'])} runs "
            f"({training['train_seeds']} training seeds), wall time {training['train_wall_s']:.0f} s "
            f"({args.workers} processes at a time)"
        )
    print(f"figures: {', '.join(figures)}")
    print(f"tables: {os.path.join(args.out, 'table.md')}, summary.csv, episodes.csv in {args.out}")
    print(f"wall time: {wall:.0f} s (evaluation {summary['eval_wall_s']:.0f} s)")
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
