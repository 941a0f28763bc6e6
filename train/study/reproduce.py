"""``mas-rukf reproduce``: regenerate the paper's evidence, with honest numbers.

Reads top to bottom:
1. a fixed-cell scan of the grid per scenario (RMSE and survival per cell, heatmaps; laid out
   and tabulated by :mod:`mas_rukf_env.train.study.selection`, as ``mas-rukf evaluate``'s) that also
   picks the best fixed cell by the rule of :mod:`mas_rukf_env.train.study.selection` (survival, then whole-episode
   true RMSE, then time lost to divergence, then the cell index; the rule of
   ``mas-rukf evaluate`` too);
2. a tabular-Q warm start per scenario: the safe learner trained over a few episodes;
3. every estimator on every scenario over the seeds (a progress bar over runs);
4. the paper's Figures 3-7 (on estimates, as in the paper) with companion panels of the *true*
   errors, the results table (mean and 95% bootstrap CI; true RMSE over the whole episode first,
   then the 5-15 s fault window and 15-50 s, and the peak true AEM), CSV and JSON beside the
   figures.

The same seeds reproduce the same numbers (all randomness comes from per-run seeds). This module
runs the steps and writes the files; the estimators and their episodes are in
:mod:`~mas_rukf_env.train.study.reproduce_episodes`, the aggregates, tables and claims in
:mod:`~mas_rukf_env.train.study.reproduce_tables`, the figures in
:mod:`~mas_rukf_env.train.study.reproduce_figures`.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mas_rukf_env.modes import SENSORS

from ..parallel import pmap
from .figures import DEFAULT_DPI, FIG_FORMATS, check_figure_args, figure_path
from .reproduce_episodes import (
    ESTIMATOR_ALIASES,
    ESTIMATOR_CHOICES,
    ESTIMATORS,
    _scan_job,
    _train_job,
    estimator_setup,
    reproduce_episode,
)
from .reproduce_episodes import summarise as summarise
from .reproduce_figures import fig_errors, fig_metrics, fig_scan
from .reproduce_tables import (
    ADAPTIVE,
    _agg,
    adaptive_findings,
    adaptive_table,
    aggregate,
    bootstrap_ci,
    claims,
    markdown_table,
)
from .selection import best_fixed_cell, scan_jobs, scan_table

__all__ = ["ESTIMATORS", "ReproduceArgs", "bootstrap_ci", "run_reproduce"]

FAMILIES = ("paper", "default")
FAULTS = ("uncertain-dynamics", "comm-uncertainty", "comm-delay")
MEASUREMENTS = tuple(m for m in SENSORS.names if m != "linear")  # linear needs an H: not a preset
FIG_TITLES = {
    "uncertain-dynamics": "uncertain dynamics",
    "comm-uncertainty": "communication uncertainty",
    "comm-delay": "communication delay",
}


@dataclass(frozen=True)
class ReproduceArgs:
    seeds: int = field(default=10, metadata={"help": "evaluation seeds per (scenario, estimator)"})
    scan_seeds: int = field(default=3, metadata={"help": "seeds per cell of the fixed-cell scan"})
    train_episodes: int = field(default=5, metadata={"help": "training episodes of the tabular-Q warm start"})
    families: tuple[str, ...] = field(
        default=FAMILIES, metadata={"help": "preset families", "choices": FAMILIES}
    )
    faults: tuple[str, ...] = field(
        default=FAULTS, metadata={"help": "scenarios within each family", "choices": FAULTS}
    )
    measurements: tuple[str, ...] = field(
        default=("position",), metadata={"help": "measurement models", "choices": MEASUREMENTS}
    )
    estimators: tuple[str, ...] = field(
        default=ESTIMATORS,
        metadata={
            "help": "estimators to compare (rukf: the safe wiring, simulate's rukf on default/*; "
            "rukf-safe is an alias)",
            "choices": ESTIMATOR_CHOICES,
        },
    )
    out: str = field(default="results/reproduce", metadata={"help": "output folder for figures, CSV, JSON"})
    workers: int = field(default=2, metadata={"help": "worker processes"})
    docs: bool = field(default=False, metadata={"help": "also write docs/results.md and docs/figures/"})
    fig_format: str = field(default="png", metadata={"help": "figure file format", "choices": FIG_FORMATS})
    dpi: int = field(
        default=DEFAULT_DPI, metadata={"help": "figure resolution (raster parts of pdf/svg too)"}
    )
    seed_offset: int = field(
        default=1000,
        metadata={"help": "evaluation seeds are offset+0..offset+n-1 (training and scan seeds come before)"},
    )

    def __post_init__(self) -> None:
        names = tuple(ESTIMATOR_ALIASES.get(e, e) for e in self.estimators)
        object.__setattr__(self, "estimators", tuple(dict.fromkeys(names)))


# ---------------------------------------------------------------------------------------------
# main


def run_reproduce(args: ReproduceArgs) -> dict:
    import mas_rukf_env as mre

    t_start = time.perf_counter()
    check_figure_args(args.fig_format, args.dpi)
    for e in args.estimators:
        if e not in ESTIMATOR_CHOICES:
            raise ValueError(f"estimators: {e!r} is not one of {ESTIMATOR_CHOICES} nor a registered tuner")
    os.makedirs(args.out, exist_ok=True)
    for m in args.measurements:
        if m not in MEASUREMENTS:
            raise ValueError(f"measurements: {m!r} is not 'position' or 'range-bearing'")
    suffix = {"position": "", "range-bearing": "+range-bearing"}
    scenarios = [
        f"{fam}/{f}{suffix[m]}" for m in args.measurements for fam in args.families for f in args.faults
    ]
    for sc in scenarios:
        mre.get_scenario(sc)  # fail early on a bad name
    mre.simulate("paper/uncertain-dynamics", "nominal", seed=0)  # compile once before forking

    # 1. fixed-cell scan -> best fixed cell per scenario
    scan_seeds = [100 + s for s in range(args.scan_seeds)]
    cell_jobs = [
        j for sc in scenarios for j in scan_jobs(mre.get_scenario(sc).grid.shape, scan_seeds, scenario=sc)
    ]
    scan_rows = pmap(_scan_job, cell_jobs, args.workers, "fixed-cell scan")
    best: dict[str, tuple[int, int]] = {}
    scans: dict[str, dict[str, np.ndarray]] = {}
    for sc in scenarios:
        cfg_sc = mre.get_scenario(sc)
        mine = [r for r in scan_rows if r["scenario"] == sc]
        best[sc] = best_fixed_cell(mine, cfg_sc.grid.shape, cfg_sc.plant.horizon)
        table = scan_table(mine, cfg_sc.grid.shape)
        # "rmse": the key of summary.json's scan and of fig_scan
        scans[sc] = {
            "rmse": table["rmse_0_50"],
            "rmse_15_50": table["rmse_15_50"],
            "survival": table["survival"],
        }
        fig_scan(
            scans[sc],
            mre.get_scenario(sc),
            f"{sc}: fixed-cell scan ({args.scan_seeds} seed{'s' if args.scan_seeds != 1 else ''})",
            figure_path(args.out, f"scan_{sc.replace('/', '_').replace('+', '_')}", args.fig_format),
            args.dpi,
        )

    # 2. tabular-Q warm start (training seeds 200..)
    tables: dict[str, Any] = {}
    if "tabular-q" in args.estimators and args.train_episodes > 0:
        train_rows = pmap(
            _train_job,
            [{"scenario": sc, "episodes": args.train_episodes, "seed0": 200} for sc in scenarios],
            args.workers,
            "tabular-Q training",
        )
        tables = {r["scenario"]: r["q_table"] for r in train_rows}

    # 3. evaluation
    jobs = []
    for sc in scenarios:
        for est in args.estimators:
            for s in range(args.seeds):
                jobs.append(
                    {
                        "scenario": sc,
                        "estimator": est,
                        "seed": args.seed_offset + s,
                        "best_cell": best[sc],
                        "series": s == 0,
                        "q_table": tables.get(sc) if est == "tabular-q" else None,
                    }
                )
    rows = pmap(reproduce_episode, jobs, args.workers, "evaluation")
    aggs = aggregate(rows)
    timing = {}
    if "aukf" in args.estimators:
        for sc in scenarios:
            if sc.split("/")[1].startswith("uncertain-dynamics"):
                timing[sc] = compute_ratio(sc, "rukf-literal" if sc.startswith("paper/") else "rukf")
    adaptive_names = [e for e in ADAPTIVE if e in args.estimators]
    timing_adaptive = {
        sc: adaptive_timing(sc, adaptive_names)
        for sc in scenarios
        if adaptive_names and sc.split("/")[1].startswith("uncertain-dynamics")
    }

    # 4. figures, tables, files
    figures = []
    for sc in scenarios:
        fam, rest = sc.split("/")
        fault, _, meas = rest.partition("+")
        fam = fam if not meas else f"{fam}+{meas}"
        series = {r["estimator"]: r["series"] for r in rows if r["scenario"] == sc and "series" in r}
        n = {"uncertain-dynamics": 5, "comm-uncertainty": 6, "comm-delay": 7}[fault]
        p = figure_path(args.out, f"fig{n}_{fam.replace('+', '_')}_{fault}", args.fig_format)
        rukf_name = "rukf-literal" if fam.startswith("paper") else "rukf"
        fig_metrics(
            series,
            f"Fig. {n} ({fam}/*): {FIG_TITLES[fault]}",
            p,
            args.dpi,
            highlight=("aukf", rukf_name, "best-fixed"),
        )
        figures.append(p)
        if fault == "uncertain-dynamics":
            for num, est in ((3, "aukf"), (4, "rukf-literal" if fam.startswith("paper") else "rukf")):
                if est in series:
                    p = figure_path(args.out, f"fig{num}_{fam.replace('+', '_')}_{est}", args.fig_format)
                    fig_errors(
                        series[est],
                        f"Fig. {num} ({fam}/*): estimation errors, {est}, uncertain dynamics",
                        p,
                        args.dpi,
                    )
                    figures.append(p)
    flat = [{k: v for k, v in r.items() if k not in ("series", "q_table")} for r in rows]
    with open(os.path.join(args.out, "runs.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(flat[0]))
        w.writeheader()
        w.writerows(flat)
    with open(os.path.join(args.out, "summary.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(aggs[0]))
        w.writeheader()
        w.writerows(aggs)
    table_md = markdown_table(aggs)
    with open(os.path.join(args.out, "table.md"), "w") as f:
        f.write(table_md + "\n")
    wall = time.perf_counter() - t_start
    summary = {
        "args": dataclasses.asdict(args),
        "best_cells": {k: list(v) for k, v in best.items()},
        "scan": {k: {m: np.where(np.isfinite(v[m]), v[m], -1).tolist() for m in v} for k, v in scans.items()},
        "aggregate": aggs,
        "timing": timing,
        "timing_adaptive": timing_adaptive,
        "registry": mre.list_scenarios(),
        "wall_s": wall,
    }
    with open(os.path.join(args.out, "summary.json"), "w") as f:
        json.dump(summary, f, indent=1, default=float)
    print(table_md)
    print(f"\nbest fixed cells: {best}")
    print(f"figures: {', '.join(figures)}")
    print(f"tables:  {os.path.join(args.out, 'table.md')}, summary.csv, runs.csv, summary.json in {args.out}")
    print(f"wall time: {wall:.1f} s")
    if args.docs:
        path = write_results_md(summary, figures, args)
        print(f"wrote {path}")
    return summary


# ---------------------------------------------------------------------------------------------
# docs/results.md


def episode_cpu_time(cfg: Any, estimator: Any, repeats: int) -> float:
    """CPU time (s) of one whole ``simulate`` episode of ``cfg.plant.horizon`` (setup included):
    the fastest of ``repeats`` runs, seeds 0..repeats-1, after a warm-up run, per simulated second
    times the horizon (a run that lost the plant early counts at its rate, not its shorter
    length). Process CPU time and the minimum, because on a shared machine the wall time, and
    even its median, moves with the other processes' load (under a load of 8 on 2 cores the
    median wall time flipped the compute claim)."""
    import mas_rukf_env as mre

    mre.simulate(cfg, estimator, seed=0, record=False)
    rates = []
    for k in range(repeats):
        t0 = time.process_time()
        res = mre.simulate(cfg, estimator, seed=k, record=False)
        cpu = time.process_time() - t0
        sim_s = res.t_div if res.diverged else cfg.plant.horizon
        rates.append(cpu / max(sim_s, cfg.plant.dt))
    return float(min(rates) * cfg.plant.horizon)


def compute_ratio(
    scenario: str, rukf_cfg_name: str, horizon: float = 5.0, repeats: int = 7
) -> dict[str, float]:
    """CPU time of RUKF and AUKF episodes of equal length (both keep the plant for 5 s),
    :func:`episode_cpu_time`."""
    import mas_rukf_env as mre

    base = mre.get_scenario(scenario, plant__horizon=horizon)
    cfg_r, est_r = estimator_setup(rukf_cfg_name, base, None)
    return {
        "rukf_s": episode_cpu_time(cfg_r, est_r, repeats),
        "aukf_s": episode_cpu_time(base, "aukf", repeats),
        "horizon": horizon,
        "repeats": repeats,
    }


def adaptive_timing(
    scenario: str, names: list[str], horizon: float = 5.0, repeats: int = 7
) -> dict[str, float]:
    """CPU time (s) of ``horizon``-second episodes of each adaptive filter (all keep the plant for
    the first 5 s) and of the nominal UKF (one filter, no adaptation), :func:`episode_cpu_time`."""
    import mas_rukf_env as mre

    base = mre.get_scenario(scenario, plant__horizon=horizon)
    return {name: episode_cpu_time(base, name, repeats) for name in [*names, "nominal"]}


def write_results_md(
    summary: dict, figures: list[str], args: ReproduceArgs, path: str = "docs/results.md"
) -> str:
    import shutil

    fig_dir = os.path.join(os.path.dirname(path), "figures", "reproduce")
    os.makedirs(fig_dir, exist_ok=True)
    copied = {}
    for f in sorted(
        set(figures) | {os.path.join(args.out, n) for n in os.listdir(args.out) if n.startswith("scan_")}
    ):
        dst = os.path.join(fig_dir, os.path.basename(f))
        shutil.copyfile(f, dst)
        copied[os.path.basename(f)] = os.path.relpath(dst, os.path.dirname(path))
    aggs = summary["aggregate"]
    scenarios = sorted({a["scenario"] for a in aggs})
    lines = [
        "# Results: reproducing the paper",
        "",
        "Generated by `mas-rukf reproduce "
        + f"--seeds {args.seeds} --scan-seeds {args.scan_seeds} --train-episodes {args.train_episodes} "
        + f"--measurements {' '.join(args.measurements)} --docs` "
        + f"in {summary['wall_s']:.0f} s on this machine (2 vCPU). Mean and 95% percentile-bootstrap CI over "
        + f"{args.seeds} seeds ({args.seed_offset}..{args.seed_offset + args.seeds - 1}); RMSE, AEM and REM are "
        + "over the seeds that kept the plant (n given when fewer), divergence time over those that lost it.",
        "",
        "Estimators: `nominal` (mis-specified Q, R), `oracle` (the episode's true Q, R), `best-fixed` (the best "
        "cell of the fixed-cell scan), `aukf` (windowed covariance matching + fading), `sage-husa` and `vb-akf` "
        "(the adaptive UKFs of `docs/adaptive.md`), `rukf-literal` "
        "(Algorithm 1 as written), `rukf-safe` (safe wiring: exploration never reaches the controller), "
        "`heuristic` (NIS band + covariance-matched R), `tabular-q` (the safe learner warm-started with tables "
        f"trained over {args.train_episodes} training episodes). See `docs/modelling.md` for every choice.",
        "",
        "## Which claims of the paper hold",
        "",
    ]
    lines += [f"- {c}" for c in claims(aggs, scenarios, summary.get("timing", {}))]
    lines += [
        "",
        "## Results table",
        "",
        markdown_table(aggs),
        "",
        f"Best fixed cells (scan): {summary['best_cells']}",
        "",
    ]
    if any(_agg(aggs, sc, e) for sc in scenarios for e in ADAPTIVE[1:]):
        registry = summary.get("registry", [])
        covered = sum(sc in scenarios for sc in registry)
        lines += [
            "## Adaptive UKFs: Sage-Husa and variational Bayes",
            "",
            "The classical adaptive filters of `docs/adaptive.md` (`sage-husa`: Sage-Husa with fading "
            "factor b, adapting Q and R; `vb-akf`: Sarkka-Nummenmaa VB for R with a Sage-Husa-form Q), "
            f"on {covered} of the registry's {len(registry)} presets, beside the AUKF, the untrained "
            "safe RUKF and the best fixed cell. RMSE in m (true position error; survivors), peak true "
            "AEM from 5 s on, ms of wall time per simulated second (whole closed loop; it moves with the "
            "load of the shared machine, and a run that lost the plant early is short: the CPU-time lines "
            "below compare the cost).",
            "",
            adaptive_table(aggs, scenarios),
            "",
        ]
        lines += [f"- {c}" for c in adaptive_findings(aggs, scenarios)]
        for sc, t in sorted(summary.get("timing_adaptive", {}).items()):
            cells = ", ".join(f"{k} {1e3 * v:.1f} ms" for k, v in t.items())
            lines.append(
                f"- Compute on `{sc}`, 5-s episodes (all keep the plant), CPU time of the whole episode, fastest of 7 runs: {cells}."
            )
        lines.append("")
    lines += [
        "## Figures",
        "",
    ]
    for name, rel in sorted(copied.items()):
        lines += [f"### {name}", "", f"![{name}]({rel})", ""]
    from .headroom import docs_block

    kept = docs_block(path)  # the section `mas-rukf headroom --docs` wrote stays
    with open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n" + (f"\n{kept}\n" if kept else ""))
    return path
