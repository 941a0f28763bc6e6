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

The same seeds reproduce the same numbers (all randomness comes from per-run seeds).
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

from mas_rukf_env.modes import ADAPTIVE_FILTERS, SENSORS
from mas_rukf_env.simulate import runs_as_tuner
from mas_rukf_env.tuners import tuner_names

from ..args import Choices
from ..parallel import pmap
from . import stats
from .figures import (
    DEFAULT_DPI,
    FIG_FORMATS,
    GRID_Q_LABEL,
    GRID_R_LABEL,
    MAX_LINES,
    check_figure_args,
    empty_panel,
    figure_path,
    save_figure,
    split_lines,
    text_color,
)
from .selection import best_fixed_cell, fault_window, scan_jobs, scan_table

__all__ = ["ESTIMATORS", "ReproduceArgs", "bootstrap_ci", "run_reproduce"]

FAMILIES = ("paper", "default")
FAULTS = ("uncertain-dynamics", "comm-uncertainty", "comm-delay")
ESTIMATORS = (
    "nominal",
    "oracle",
    "best-fixed",
    *ADAPTIVE_FILTERS.names,
    "rukf-literal",
    "rukf",
    "heuristic",
    "tabular-q",
)
# old names still accepted (``mas-rukf reproduce --estimators rukf-safe``): rukf is simulate's name
ESTIMATOR_ALIASES = {"rukf-safe": "rukf"}
# --estimators: the table's rows, the registry's other tuners (listed) and any plugin's (accepted)
ESTIMATOR_CHOICES = Choices(
    (*ESTIMATORS, *(n for n in tuner_names(plugins=False) if n not in ESTIMATORS and runs_as_tuner(n))),
    ESTIMATOR_ALIASES,
    accept=runs_as_tuner,
)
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
# estimators as (config override, simulate estimator)


def estimator_setup(name: str, cfg: Any, best_cell: tuple[int, int] | None) -> tuple[Any, Any]:
    """Config variant and ``simulate`` estimator for a table row name."""
    import mas_rukf_env as mre

    if name in ("nominal", "oracle") or name in ADAPTIVE_FILTERS:
        return cfg, name
    if name == "best-fixed":
        if best_cell is None:
            raise ValueError("best-fixed needs the scan")
        return cfg, f"fixed:{best_cell[0]},{best_cell[1]}"
    if name == "rukf-literal":
        return mre.get_scenario(
            cfg, tuning__mode="literal", tuning__reward="paper", tuning__epsilon=0.1
        ), "rukf"
    name = ESTIMATOR_ALIASES.get(name, name)
    if name in ("rukf", "tabular-q"):
        return mre.get_scenario(
            cfg, tuning__mode="safe", tuning__reward="log-ratio", tuning__probe="random-move"
        ), "rukf"
    if runs_as_tuner(name):  # heuristic, ...: simulate runs the registry's tuner in its mode
        return cfg, name
    raise ValueError(f"estimator {name!r}: must be one of {ESTIMATORS} or a registered tuner")


def summarise(res: Any, horizon: float) -> dict[str, float]:
    f0, f1 = fault_window(horizon)
    late = res.aem_true[res.t >= f0 - 1e-9]
    late = late[np.isfinite(late)]
    return {
        "rmse_0_50": res.window_rms("rmse", 0.0, horizon),
        "rmse_5_15": res.window_rms("rmse", f0, f1),
        "rmse_15_50": res.window_rms("rmse", 15.0, horizon),
        # the peak true AEM from the fault on (before it: the initial transient, equal for all)
        "aem_true_peak": float(late.max()) if late.size else float("nan"),
        "aem_5": res.at("aem", 5.0),
        "aem_15": res.at("aem", 15.0),
        "aem_30": res.at("aem", 30.0),
        "aem_50": res.at("aem", horizon),
        "rem_15": res.at("rem", 15.0),
        "rem_50": res.at("rem", horizon),
        "aem_true_50": res.at("aem_true", horizon),
        "tracking_15_50": res.window_rms("tracking", 15.0, horizon),
        "survived": float(not res.diverged),
        "t_div": res.t_div,
        "wall_s": res.wall_time,
        # compute per simulated second: comparable between runs that lost the plant early and not
        "ms_per_sim_s": 1e3
        * res.wall_time
        / max(len(res.t) * (res.t[1] - res.t[0] if len(res.t) > 1 else 1.0), 1e-9),
    }


def reproduce_episode(job: dict) -> dict:
    """One episode (runs in a worker)."""
    import mas_rukf_env as mre

    cfg = mre.get_scenario(job["scenario"])
    cfg_e, est = estimator_setup(job["estimator"], cfg, job.get("best_cell"))
    q_table = np.array(job["q_table"]) if job.get("q_table") is not None else None
    res = mre.simulate(cfg_e, est, seed=job["seed"], record=True, q_table=q_table)
    row = {
        "scenario": job["scenario"],
        "estimator": job["estimator"],
        "seed": job["seed"],
        **summarise(res, cfg.plant.horizon),
    }
    if job.get("series"):
        k = 5  # keep every 5th step for the figures
        row["series"] = {
            "t": res.t[::k].tolist(),
            "aem": res.aem[::k].tolist(),
            "rem": res.rem[::k].tolist(),
            "aem_true": res.aem_true[::k].tolist(),
            "rem_true": res.rem_true[::k].tolist(),
            "rmse": res.rmse[::k].tolist(),
            "tracking": res.tracking[::k].tolist(),
            "e_est": (res.x_hat[::k, :, :2] - res.x0[::k, None, :]).tolist(),
            "e_true": (res.x_hat[::k, :, :2] - res.x[::k, :, :2]).tolist(),
            "e_track": (res.x[::k, :, :2] - res.x0[::k, None, :]).tolist(),
        }
    if job.get("return_table") and res.q_table is not None:
        row["q_table"] = res.q_table.tolist()
    return row


def _scan_job(job: dict) -> dict:
    import mas_rukf_env as mre

    cfg = mre.get_scenario(job["scenario"])
    i, j = job["cell"]
    res = mre.simulate(cfg, f"fixed:{i},{j}", seed=job["seed"], record=True)
    return {
        "scenario": job["scenario"],
        "cell": [i, j],
        "seed": job["seed"],
        **summarise(res, cfg.plant.horizon),
    }


def _train_job(job: dict) -> dict:
    """Tabular-Q warm start: the safe learner over ``episodes`` training episodes."""
    import mas_rukf_env as mre

    cfg = mre.get_scenario(job["scenario"])
    cfg_e, _ = estimator_setup("tabular-q", cfg, None)
    table = None
    for ep in range(job["episodes"]):
        res = mre.simulate(cfg_e, "rukf", seed=job["seed0"] + ep, record=False, q_table=table)
        table = res.q_table
    return {"scenario": job["scenario"], "q_table": None if table is None else table.tolist()}


# ---------------------------------------------------------------------------------------------
# statistics


def bootstrap_ci(
    values: np.ndarray, n_boot: int = 2000, level: float = 0.95, seed: int = 0
) -> tuple[float, float, float]:
    """Mean and percentile-bootstrap CI of the mean of the finite ``values`` (nan if none):
    :func:`mas_rukf_env.train.study.stats.stratified_bootstrap_ci` of one stratum (the same draws)."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return float("nan"), float("nan"), float("nan")
    return stats.stratified_bootstrap_ci(v, stats.mean, n_boot=n_boot, level=level, seed=seed)


METRICS = (
    "rmse_0_50",
    "rmse_5_15",
    "rmse_15_50",
    "aem_true_peak",
    "aem_5",
    "aem_15",
    "aem_30",
    "aem_50",
    "rem_15",
    "rem_50",
    "tracking_15_50",
    "survived",
    "t_div",
    "wall_s",
    "ms_per_sim_s",
)


def aggregate(rows: list[dict]) -> list[dict]:
    out = []
    keys = sorted(
        {(r["scenario"], r["estimator"]) for r in rows},
        key=lambda k: (k[0], ESTIMATORS.index(k[1]) if k[1] in ESTIMATORS else 99),
    )
    for sc, est in keys:
        sel = [r for r in rows if r["scenario"] == sc and r["estimator"] == est]
        agg: dict[str, Any] = {"scenario": sc, "estimator": est, "n": len(sel)}
        for m in METRICS:
            vals = np.array([r[m] for r in sel], dtype=np.float64)
            mean, lo, hi = bootstrap_ci(vals)
            agg[m] = mean
            agg[m + "_lo"] = lo
            agg[m + "_hi"] = hi
            agg[m + "_n"] = int(np.isfinite(vals).sum())
        out.append(agg)
    return out


def _fmt(agg: dict, m: str, digits: int = 3) -> str:
    mean = agg[m]
    if not np.isfinite(mean):
        return "—"
    if m == "survived":
        return f"{mean:.2f}"
    s = f"{mean:.{digits}f} [{agg[m + '_lo']:.{digits}f}, {agg[m + '_hi']:.{digits}f}]"
    if agg[m + "_n"] < agg["n"]:
        s += f" (n={agg[m + '_n']})"
    return s


def markdown_table(aggs: list[dict]) -> str:
    head = (
        "| scenario | estimator | survival | t_div (s) | RMSE 0-50 | RMSE 5-15 | RMSE 15-50 "
        "| peak AEM_true | AEM_est 15 s | AEM_est 50 s "
        "| REM_est 15 s | REM_est 50 s | time/episode (s) |"
    )
    lines = [head, "|" + "---|" * 13]
    for a in aggs:
        lines.append(
            f"| {a['scenario']} | {a['estimator']} | {_fmt(a, 'survived')} | {_fmt(a, 't_div', 2)} "
            f"| {_fmt(a, 'rmse_0_50')} | {_fmt(a, 'rmse_5_15')} | {_fmt(a, 'rmse_15_50')} "
            f"| {_fmt(a, 'aem_true_peak', 2)} | {_fmt(a, 'aem_15')} | {_fmt(a, 'aem_50')} "
            f"| {_fmt(a, 'rem_15')} | {_fmt(a, 'rem_50')} | {_fmt(a, 'wall_s')} |"
        )
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------
# figures


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


# the state's first two entries are the position in the plane, x and y (m)
POSITION_AXES = ("x", "y")


def _band(ax: Any, t: np.ndarray, v: np.ndarray, label: str) -> None:
    """One grey min-max band for the rows of ``v`` that are not drawn as lines."""
    with np.errstate(invalid="ignore"):
        ax.fill_between(t, np.nanmin(v, axis=0), np.nanmax(v, axis=0), color="0.75", lw=0, label=label)


def fig_errors(series: dict, title: str, path: str, dpi: int = DEFAULT_DPI) -> None:
    """Figures 3/4: e_x_hat = x_hat - x0 per agent (the paper's panels) plus the true errors, for
    the x and y position (m); at most ``MAX_LINES`` agents as lines, the others as one band; the
    legend below the panels."""
    plt = _plt()
    t = np.array(series["t"])
    fig, axes = plt.subplots(3, 2, figsize=(11, 9.5), sharex=True, layout="constrained")
    for row, (key, label, short) in enumerate(
        (
            ("e_est", r"$\hat x_i - x_0$ (paper, on estimates)", r"$\hat x_i - x_0$"),
            ("e_true", r"$\hat x_i - x_i$ (true estimation error)", r"$\hat x_i - x_i$"),
            ("e_track", r"$x_i - x_0$ (true tracking error)", r"$x_i - x_0$"),
        )
    ):
        e = np.array(series[key])
        for comp, axis in enumerate(POSITION_AXES):
            ax = axes[row, comp]
            if e.size:
                n_agents = e.shape[1]
                for a in range(min(n_agents, MAX_LINES)):
                    ax.plot(t, e[:, a, comp], lw=0.8, color=f"C{a}", label=f"agent {a + 1}")
                if n_agents > MAX_LINES:
                    rest = f"agents {MAX_LINES + 1}-{n_agents} (min-max)"
                    _band(ax, t, e[:, MAX_LINES:, comp].T, rest)
            else:
                empty_panel(ax, "no samples recorded")
            ax.set_title(f"{label}, {axis} position", fontsize=9)
            ax.set_ylabel(f"{short}, {axis} (m)")
            ax.grid(alpha=0.3)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="outside lower center", ncol=min(len(labels), 7), fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    fig.suptitle(title)
    save_figure(fig, path, dpi)


# the y-axes of Figures 5-7: (series key, panel title, axis label)
METRIC_PANELS = (
    ("aem", "AEM_est (Eq. 28, on estimates)", "AEM_est (m)"),
    ("rem", "REM_est (Eq. 29, on estimates)", "REM_est (m)"),
    ("aem_true", "AEM on true states", "AEM_true (m)"),
    ("rmse", "true position estimation RMSE", "RMSE (m)"),
)


def fig_metrics(
    series_by_est: dict[str, dict],
    title: str,
    path: str,
    dpi: int = DEFAULT_DPI,
    highlight: tuple[str, ...] = ("aukf", "rukf-literal", "rukf", "best-fixed"),
) -> None:
    """Figures 5-7: AEM_est and REM_est, plus true AEM, REM and RMSE, for seed 0.

    Ten raw lines on top of each other show nothing, so each panel draws at most ``MAX_LINES``
    lines: the ``highlight`` estimators (the paper's comparison, AUKF against RUKF, and the best
    fixed cell), then those that kept the plant to the end; the others that kept it form one
    grey min-max band, and of each other estimator that lost the plant only a cross marks where
    it lost it. Colours follow the drawing order, so a highlighted estimator has the same colour
    in Figures 5-7; the legend sits below the panels."""
    plt = _plt()
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5), sharex=True, layout="constrained")
    runs = {est: s for est, s in series_by_est.items() if len(s["t"])}
    n_end = max((len(s["t"]) for s in runs.values()), default=0)
    kept = [est for est, s in runs.items() if len(s["t"]) == n_end]
    marked = [est for est in highlight if est in runs]
    candidates = marked + [est for est in kept if est not in marked]
    lines, band = split_lines(candidates, lambda est: 0 if est in marked else 1)
    lost = [est for est in runs if est not in kept and est not in lines]
    for ax, (key, label, ylabel) in zip(axes.flat, METRIC_PANELS):
        ax.set_title(label, fontsize=9)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        if not runs:
            empty_panel(ax, "no estimator recorded a series")
            continue
        if band:
            t = np.array(runs[band[0]]["t"])
            v = np.array([runs[e][key] for e in band], dtype=np.float64)
            _band(ax, t, v, "min-max of " + ", ".join(band) + " (kept the plant)")
        for k, est in enumerate(lines):
            t, v = np.array(runs[est]["t"]), np.array(runs[est][key], dtype=np.float64)
            ax.plot(t, v, lw=0.9, alpha=0.9, color=f"C{k}", label=est)
            if est not in kept:
                ax.plot(t[-1:], v[-1:], "x", color=f"C{k}", ms=7, mew=1.8)
        for est in lost:
            t, v = np.array(runs[est]["t"]), np.array(runs[est][key], dtype=np.float64)
            ax.plot(t[-1:], v[-1:], "x", color="0.35", ms=6, mew=1.2)
        if lost:  # one legend entry for the crosses
            ax.plot([], [], "x", color="0.35", ls="none", label="lost the plant here: " + ", ".join(lost))
        ax.set_yscale("log")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="outside lower center", ncol=min(len(labels), 4), fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    fig.suptitle(title + " (seed 0; a line that ends in x lost the plant)")
    save_figure(fig, path, dpi)


def fig_scan(scan: dict[str, np.ndarray], cfg: Any, title: str, path: str, dpi: int = DEFAULT_DPI) -> None:
    """The fixed-cell scan: log10 RMSE of the survivors and the survival fraction per (q, r)
    cell, each number in black or white as its cell's colour calls for ("—": no survivor)."""
    plt = _plt()
    rmse, surv = scan["rmse"], scan["survival"]
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    q = cfg.grid.q_values
    r = cfg.grid.r_values
    for ax, data, label, unit in (
        (
            axes[0],
            np.log10(rmse),
            "log10 RMSE 0-50 s of the survivors (the selection metric; —: none survived)",
            "log10(RMSE / 1 m)",
        ),
        (axes[1], surv, "survival fraction", "fraction of the scan's seeds (0-1)"),
    ):
        im = ax.imshow(data, origin="lower", cmap="viridis")
        ax.set_xticks(range(len(r)), [f"{v:.2g}" for v in r])
        ax.set_yticks(range(len(q)), [f"{v:.2g}" for v in q])
        ax.set_xlabel(GRID_R_LABEL)
        ax.set_ylabel(GRID_Q_LABEL)
        ax.set_title(label, fontsize=9)
        for i in range(data.shape[0]):
            for j in range(data.shape[1]):
                val = data[i, j]
                finite = bool(np.isfinite(val))
                ax.text(
                    j,
                    i,
                    f"{val:.2f}" if finite else "—",
                    ha="center",
                    va="center",
                    color=text_color(im.cmap(im.norm(val))) if finite else "0.3",
                    fontsize=8,
                )
        fig.colorbar(im, ax=ax, label=unit)
    fig.suptitle(title)
    fig.tight_layout()
    save_figure(fig, path, dpi)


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


def _agg(aggs: list[dict], sc: str, est: str) -> dict | None:
    return next((a for a in aggs if a["scenario"] == sc and a["estimator"] == est), None)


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


# the adaptive output filters of the results' adaptive section, and what they are compared with
ADAPTIVE = ADAPTIVE_FILTERS.names
ADAPTIVE_REFERENCES = ("rukf", "best-fixed")


def adaptive_timing(
    scenario: str, names: list[str], horizon: float = 5.0, repeats: int = 7
) -> dict[str, float]:
    """CPU time (s) of ``horizon``-second episodes of each adaptive filter (all keep the plant for
    the first 5 s) and of the nominal UKF (one filter, no adaptation), :func:`episode_cpu_time`."""
    import mas_rukf_env as mre

    base = mre.get_scenario(scenario, plant__horizon=horizon)
    return {name: episode_cpu_time(base, name, repeats) for name in [*names, "nominal"]}


def _num(v: float, digits: int = 3) -> str:
    return f"{v:.{digits}f}" if np.isfinite(v) else "—"


def claims(aggs: list[dict], scenarios: list[str], timing: dict[str, dict]) -> list[str]:
    """The paper's three claims, checked against the measured aggregates (plain sentences)."""
    out = []
    # 1. RUKF beats AUKF
    for sc in scenarios:
        rukf_name = "rukf-literal" if sc.startswith("paper/") else "rukf"
        r, a = _agg(aggs, sc, rukf_name), _agg(aggs, sc, "aukf")
        if r is None or a is None:
            continue
        if r["survived"] > a["survived"]:
            verdict = "holds (RUKF keeps the plant more often)"
        elif r["survived"] == a["survived"] == 0:
            verdict = "does not hold: both lose the plant on every seed"
        elif r["survived"] == a["survived"]:
            better = np.isfinite(r["rmse_0_50"]) and r["rmse_0_50"] < a["rmse_0_50"]
            verdict = "holds on RMSE" if better else "does not hold on RMSE"
        else:
            verdict = "does not hold (AUKF survives more often)"
        out.append(
            f"RUKF beats AUKF on `{sc}` ({rukf_name} vs aukf): {verdict}; survival {r['survived']:.2f} vs "
            f"{a['survived']:.2f}, divergence time {_num(r['t_div'], 2)} vs {_num(a['t_div'], 2)} s (mean over "
            f"diverged runs), true RMSE 0-50 s {_num(r['rmse_0_50'])} vs {_num(a['rmse_0_50'])} m "
            f"(5-15 s, the fault: {_num(r['rmse_5_15'])} vs {_num(a['rmse_5_15'])} m)."
        )
    # 2. AEM/REM converge after ~15 s
    for sc in scenarios:
        rukf_name = "rukf-literal" if sc.startswith("paper/") else "rukf"
        r = _agg(aggs, sc, rukf_name)
        if r is None:
            continue
        if r["survived"] == 0:
            out.append(
                f"AEM_est/REM_est converge after ~15 s on `{sc}` ({rukf_name}): does not hold, the loop is "
                f"lost at {r['t_div']:.2f} s on every seed."
            )
        else:
            out.append(
                f"AEM_est/REM_est converge after ~15 s on `{sc}` ({rukf_name}): AEM_est {r['aem_15']:.3f} at 15 s, "
                f"{r['aem_30']:.3f} at 30 s, {r['aem_50']:.3f} at 50 s; REM_est {r['rem_15']:.3f} / {r['rem_50']:.3f}; "
                f"true tracking error 15-50 s {r['tracking_15_50']:.3f} m (survivors, survival "
                f"{r['survived']:.2f}). They settle to a noise floor, not to zero."
            )
    # 3. RUKF needs 5% less computation than AUKF (timed on equal-length episodes, see compute_ratio)
    for sc, t in sorted(timing.items()):
        q = t["rukf_s"] / t["aukf_s"]
        out.append(
            f"RUKF needs 5% less computation than AUKF on `{sc}`: {'holds' if q <= 0.95 else 'does not hold'}. "
            f"The RUKF runs three UKFs per agent, the AUKF one; over the first {t['horizon']:g} s (before either "
            f"loses the plant), CPU time, fastest of {t['repeats']} runs, whole closed loop: RUKF {1e3 * t['rukf_s']:.1f} ms, "
            f"AUKF {1e3 * t['aukf_s']:.1f} ms, ratio {q:.2f}."
        )
    return out


def adaptive_table(aggs: list[dict], scenarios: list[str]) -> str:
    """Survival, RMSE over the whole episode and the fault window, peak true AEM and compute
    (ms per simulated second) of the adaptive filters beside the RUKF and the best fixed cell."""
    head = (
        "| scenario | estimator | survival | RMSE 0-50 | RMSE 5-15 | peak AEM_true | t_div (s) "
        "| ms per simulated s |"
    )
    lines = [head, "|" + "---|" * 8]
    for sc in scenarios:
        for est in (*ADAPTIVE, *ADAPTIVE_REFERENCES):
            a = _agg(aggs, sc, est)
            if a is None:
                continue
            lines.append(
                f"| {sc} | {est} | {_fmt(a, 'survived')} | {_fmt(a, 'rmse_0_50')} | {_fmt(a, 'rmse_5_15')} "
                f"| {_fmt(a, 'aem_true_peak', 2)} | {_fmt(a, 't_div', 2)} | {_fmt(a, 'ms_per_sim_s', 2)} |"
            )
    return "\n".join(lines)


def adaptive_findings(aggs: list[dict], scenarios: list[str]) -> list[str]:
    """Per new adaptive filter, where it beats the untrained RUKF and the best fixed cell: more
    survivors, or the same survival (all seeds) and a lower whole-episode RMSE whose CIs do not
    overlap (plain sentences)."""
    out = []
    for est in ADAPTIVE[1:]:
        wins: dict[str, list[str]] = {ref: [] for ref in ADAPTIVE_REFERENCES}
        n_sc = 0
        survived = 0.0
        for sc in scenarios:
            a = _agg(aggs, sc, est)
            if a is None:
                continue
            n_sc += 1
            survived += a["survived"]
            for ref in ADAPTIVE_REFERENCES:
                r = _agg(aggs, sc, ref)
                if r is None:
                    continue
                if a["survived"] > r["survived"]:
                    wins[ref].append(f"`{sc}` (survival {a['survived']:.2f} vs {r['survived']:.2f})")
                elif a["survived"] == r["survived"] == 1.0 and a["rmse_0_50_hi"] < r["rmse_0_50_lo"]:
                    wins[ref].append(
                        f"`{sc}` (RMSE 0-50 s {a['rmse_0_50']:.3f} vs {r['rmse_0_50']:.3f} m, CIs apart)"
                    )
        if n_sc == 0:
            continue
        parts = [f"`{est}` keeps the plant in {survived / n_sc:.2f} of its episodes over {n_sc} presets"]
        for ref in ADAPTIVE_REFERENCES:
            w = wins[ref]
            parts.append(f"it plainly beats `{ref}` on {len(w)} of them" + (": " + ", ".join(w) if w else ""))
        out.append("; ".join(parts) + ".")
    return out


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
