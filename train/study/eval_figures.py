"""The figures of ``mas-rukf evaluate``.

IQM bars with their intervals (:func:`fig_bars`), performance profiles (:func:`fig_profiles`), return
against RMSE (:func:`fig_return_vs_rmse`), the fixed-cell scan (:func:`fig_scan`), learning curves from
the runs' monitor CSVs (:func:`read_monitor`, :func:`fig_learning_curves`) and chosen-cell trajectories
(:func:`fig_cells`); matplotlib is imported lazily (Agg backend) and files are written through
:func:`mas_rukf_env.train.study.figures.save_figure`.
"""

from __future__ import annotations

import csv
import glob
import os
from typing import Any

import numpy as np

from ..learn.train_base import is_deep_rl
from . import selection
from .figures import (
    DEFAULT_DPI,
    GRID_Q_LABEL,
    GRID_R_LABEL,
    MAX_LINES,
    empty_panel,
    legend_if_any,
    legend_outside,
    save_figure,
    split_lines,
    text_color,
    wrap,
)

# ---------------------------------------------------------------------------------------------
# 5. figures


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def filename_slug(s: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in s).strip("_")


def _line_rank(tuner: str) -> int:
    """Which tuners a crowded panel draws first (:func:`split_lines`): the learners, then the
    references a reader compares them with, then the other baselines."""
    if is_deep_rl(tuner) or tuner.startswith("tabular"):
        return 0
    for k, prefix in enumerate(("best-fixed", "hindsight-best", "nominal", "oracle"), start=1):
        if tuner.startswith(prefix):
            return k
    return 5


def _color(tuner: str) -> str:
    if is_deep_rl(tuner):
        return "tab:red"
    return "tab:blue" if tuner.startswith("tabular") else "0.6"


def _finish_panel(
    fig: Any, ax: Any, xlabel: str, ylabel: str, title: str, path: str, dpi: int, legend_size: int
) -> None:
    """A one-panel figure's end: axis labels, the title (wrapped at 80, size 10), a light grid,
    the legend outside (font size ``legend_size``), then saved to ``path``."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(wrap(title, 80), fontsize=10)
    ax.grid(alpha=0.3)
    legend_outside(ax, fontsize=legend_size)
    fig.tight_layout()
    save_figure(fig, path, dpi)


def fig_bars(
    aggs: list[dict[str, Any]],
    group: str,
    conditions: tuple[str, ...],
    penalty: float,
    path: str,
    window: str = "0-50 s",
    dpi: int = DEFAULT_DPI,
) -> None:
    """IQM (bar) and mean (dot) of the penalised RMSE 0-50 s with 95% CIs, per condition.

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
        iq = np.array([a["rmse_0_50_pen_iqm"] for a in sel])
        lo = np.array([a["rmse_0_50_pen_iqm_lo"] for a in sel])
        hi = np.array([a["rmse_0_50_pen_iqm_hi"] for a in sel])
        ok = iq < 0.5 * penalty
        xmax = 1.25 * float(hi[ok].max()) if ok.any() else penalty * 1.1
        ax.barh(y[ok], iq[ok], xerr=np.vstack([iq - lo, np.minimum(hi, xmax) - iq])[:, ok],
                color=[_color(a["tuner"]) for a, k in zip(sel, ok) if k], alpha=0.85, capsize=3)  # fmt: skip
        ax.plot([a["rmse_0_50_pen_mean"] for a, k in zip(sel, ok) if k], y[ok], "k.", label="mean")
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
            if a["survival"] < 1:  # (the title says: 1.00 where nothing is written)
                ax.text(
                    0.99 * xmax, k - 0.3, f"survival {a['survival']:.2f}", ha="right", va="center", fontsize=7
                )
        if not sel:
            empty_panel(ax, f"no episodes in condition {c!r}")
        ax.set_yticks(y, [a["tuner"] for a in sel], fontsize=8)
        ax.set_xlim(0, xmax)
        ax.set_ylim(len(sel) - 0.4, -0.7)
        ax.set_title(f"condition: {c}", fontsize=10)
        ax.set_xlabel(f"true position RMSE {window} (m)")
        ax.grid(alpha=0.3, axis="x")
    axes[0].set_ylabel("tuner")
    legend_if_any(axes[0], fontsize=7, loc="lower right")
    fig.suptitle(
        wrap(
            f"{group}: IQM (bar) with 95% bootstrap CI (over training seeds, then episodes), mean (dot); "
            f"diverged episodes count {penalty:g} m; survival 1.00 where none is written",
            60 * len(conds),
        ),
        fontsize=10,
    )
    fig.tight_layout()
    save_figure(fig, path, dpi)


def fig_profiles(
    rows: list[dict[str, Any]],
    group: str,
    penalty: float,
    path: str,
    window: str = "0-50 s",
    dpi: int = DEFAULT_DPI,
) -> None:
    """Performance profiles: fraction of episodes (all conditions) with RMSE 0-50 s <= tau."""
    plt = _plt()
    sel = [r for r in rows if r["scenario"] == group]
    vals = np.array([r["rmse_0_50_pen"] for r in sel])
    if not vals.size:
        fig, ax = plt.subplots(figsize=(7, 4.5))
        empty_panel(ax, f"{group}: no episodes to profile")
        ax.set_xlabel(rf"$\tau$: true position RMSE {window} (m)")
        ax.set_ylabel(r"fraction of episodes with RMSE $\leq \tau$ (0-1)")
        save_figure(fig, path, dpi)
        return
    alive = vals[vals < penalty]
    lo = max(float(vals.min()) * 0.8, 1e-4)
    top = float(alive.max()) * 1.3 if alive.size else penalty * 1.2
    taus = np.logspace(np.log10(lo), np.log10(max(top, lo * 2)), 300)
    fig, ax = plt.subplots(figsize=(9.5, 4.5))

    def profile(tu: str) -> np.ndarray:
        v = np.array([r["rmse_0_50_pen"] for r in sel if r["tuner"] == tu])
        return (v[None, :] <= taus[:, None]).mean(axis=1)

    drawn, banded = split_lines(list(dict.fromkeys(r["tuner"] for r in sel)), _line_rank)
    for tu in drawn:
        learner = is_deep_rl(tu) or tu.startswith("tabular")
        ax.plot(taus, profile(tu), "-" if learner else "--", label=tu, lw=1.6 if learner else 1.1)
    if banded:
        curves = np.array([profile(tu) for tu in banded])
        ax.fill_between(taus, curves.min(axis=0), curves.max(axis=0), color="0.6", alpha=0.3, lw=0,
                        label=wrap(f"{len(banded)} other baselines (range): {', '.join(banded)}", 34))  # fmt: skip
    ax.set_xscale("log")
    ticks = [
        v for v in (0.01, 0.02, 0.03, 0.05, 0.1, 0.2, 0.3, 0.5, 1, 2, 3, 5, 10) if taus[0] <= v <= taus[-1]
    ]
    ax.set_xticks(ticks, [f"{v:g}" for v in ticks])
    ax.minorticks_off()
    _finish_panel(
        fig,
        ax,
        rf"$\tau$: true position RMSE {window} (m); a diverged episode never counts",
        r"fraction of episodes with RMSE $\leq \tau$ (0-1)",
        f"{group}: performance profiles (train and test conditions pooled)",
        path,
        dpi,
        legend_size=8,
    )


def fig_return_vs_rmse(
    rows: list[dict[str, Any]], group: str, path: str, window: str = "0-50 s", dpi: int = DEFAULT_DPI
) -> None:
    """Per episode: the env return against the true RMSE 0-50 s (survivors), for the tuners that
    run through the env: is a higher return a lower error?"""
    plt = _plt()
    sel = [r for r in rows if r["scenario"] == group and np.isfinite(r["return"]) and r["survived"] > 0]
    fig, ax = plt.subplots(figsize=(9.5, 4.5))
    markers = {"train": "o", "test": "^"}
    drawn, banded = split_lines(list(dict.fromkeys(r["tuner"] for r in sel)), _line_rank)
    for k, tu in enumerate(drawn):
        for c, mk in markers.items():
            pts = [(r["return"], r["rmse_0_50"]) for r in sel if r["tuner"] == tu and r["condition"] == c]
            if pts:
                a = np.array(pts)
                ax.scatter(a[:, 0], a[:, 1], marker=mk, s=22, alpha=0.75, color=f"C{k}", label=f"{tu} ({c})")
    pts = [(r["return"], r["rmse_0_50"]) for r in sel if r["tuner"] in banded]
    if pts:
        a = np.array(pts)
        ax.scatter(a[:, 0], a[:, 1], marker=".", s=12, color="0.6", label=f"{len(banded)} other tuners")
    if sel:
        ax.set_yscale("log")
    else:
        empty_panel(ax, "no surviving episode with an env return (only tuners run through the env have one)")
    _finish_panel(
        fig,
        ax,
        "return: sum over decisions of the env reward, mean over agents (no unit)",
        f"true position RMSE {window} (m)",
        f"{group}: return against true error, one point per episode",
        path,
        dpi,
        legend_size=7,
    )


def fig_scan(
    scan: dict[str, np.ndarray],
    cfg: Any,
    best: tuple[int, int],
    marks: dict[str, str],
    title: str,
    path: str,
    dpi: int = DEFAULT_DPI,
) -> None:
    """Heatmaps over the grid: the env's mean reward per decision with the cell held fixed (what
    a policy trained on that reward climbs) and the true RMSE 0-50 s, the selection metric (what
    we want low), with
    the best fixed cell and the learners' modal cells marked."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.8))
    q, r = cfg.grid.q_values, cfg.grid.r_values
    panels = (
        (
            axes[0],
            scan["reward"],
            "mean env reward per decision (higher: more reward)",
            "viridis",
            "reward per decision (no unit)",
        ),
        (
            axes[1],
            scan["rmse_0_50"],
            f"true position RMSE {selection.window_labels(cfg.plant.horizon)['all']}, survivors (lower: better)",
            "viridis_r",
            "RMSE (m)",
        ),
    )
    for ax, data, label, cmap, unit in panels:
        im = ax.imshow(data, origin="lower", cmap=cmap)
        for i in range(data.shape[0]):
            for j in range(data.shape[1]):
                v = data[i, j]
                txt = "—" if not np.isfinite(v) else f"{v:.3f}"
                if scan["survival"][i, j] < 1:
                    txt += f"\nsurv {scan['survival'][i, j]:.2f}"
                # black on light cells, white on dark ones
                ink = text_color(im.cmap(im.norm(v))) if np.isfinite(v) else "k"
                ax.text(j, i, txt, ha="center", va="center", color=ink, fontsize=8)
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
        ax.set_xlabel(GRID_R_LABEL)
        ax.set_ylabel(GRID_Q_LABEL)
        ax.set_title(label, fontsize=9)
        fig.colorbar(im, ax=ax, label=unit)
    if marks:
        fig.legend(*axes[0].get_legend_handles_labels(), loc="lower center", ncol=len(marks) + 1, fontsize=8,
                   title="markers: the learners' modal cells", title_fontsize=8)  # fmt: skip
    fig.suptitle(wrap(title + "; red square: best fixed cell", 120), fontsize=10)
    fig.tight_layout(rect=(0, 0.13 if marks else 0, 1, 1))
    save_figure(fig, path, dpi)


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


def fig_learning_curves(run_dirs: list[str], labels: list[str], path: str, dpi: int = DEFAULT_DPI) -> None:
    """Per tuner (runs whose labels differ only in ``@seed``): the mean over training seeds of the
    binned training reward and of the held-out evaluations, with a min-max band over seeds."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(13.5, 4.4))
    groups: dict[str, list[str]] = {}
    for d, lab in zip(run_dirs, labels):
        groups.setdefault(lab.split("@")[0], []).append(d)
    drawn_curves = drawn_evals = False
    for gi, (name, dirs) in enumerate(groups.items()):
        color = f"C{gi % 10}"
        curves, evals = [], []
        for d in dirs:
            t, r = read_monitor(d)
            if t.size:
                k = max(1, t.size // 60)
                n = (t.size // k) * k
                curves.append((t[:n].reshape(-1, k)[:, -1], r[:n].reshape(-1, k).mean(axis=1)))
            p = os.path.join(d, "evaluations.npz")
            if os.path.exists(p):
                with np.load(p) as z:
                    if z["timesteps"].size:
                        evals.append((np.asarray(z["timesteps"]), np.asarray(z["rmse"]).mean(axis=1)))
        lab = f"{name} ({len(dirs)} seed{'s' if len(dirs) > 1 else ''})"
        if curves:
            grid = np.linspace(max(c[0][0] for c in curves), min(c[0][-1] for c in curves), 60)
            ys = np.array([np.interp(grid, c[0], c[1]) for c in curves])
            axes[0].plot(grid, ys.mean(axis=0), color=color, label=lab)
            axes[0].fill_between(grid, ys.min(axis=0), ys.max(axis=0), color=color, alpha=0.2)
            drawn_curves = True
        if evals:
            n = min(e[0].size for e in evals)
            ts = evals[0][0][:n]
            ys = np.array([e[1][:n] for e in evals])
            axes[1].plot(ts, ys.mean(axis=0), "o-", color=color, label=lab)
            axes[1].fill_between(ts, ys.min(axis=0), ys.max(axis=0), color=color, alpha=0.2)
            drawn_evals = True
    axes[0].set_title(
        wrap("training episodes: mean reward per decision (binned; band: min-max over seeds)", 60),
        fontsize=10,
    )
    axes[0].set_xlabel("timesteps (agent-decisions)")
    axes[0].set_ylabel("training reward per decision (no unit)")
    axes[1].set_title("held-out test-split episodes during training: true RMSE 0-end", fontsize=10)
    axes[1].set_xlabel("timesteps (agent-decisions)")
    axes[1].set_ylabel("true position RMSE (m), diverged = penalty")
    if not drawn_curves:
        empty_panel(axes[0], "no training episodes finished (no monitor rows)")
    if drawn_evals:
        axes[1].set_yscale("log")
    else:
        empty_panel(
            axes[1],
            "no evaluations during training\n(a run shorter than its evaluation interval, or eval_episodes=0)",
        )
    for ax in axes:
        ax.grid(alpha=0.3)
    # one legend for both panels (the same tuners, the same colours), off the data
    legend_outside(axes[1] if drawn_evals else axes[0], fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi)


def fig_cells(
    trajs: dict[str, dict[str, Any]],
    best: tuple[int, int],
    true_cell: str,
    title: str,
    path: str,
    dpi: int = DEFAULT_DPI,
) -> None:
    """Chosen cells over time (mean over agents, band: min-max over agents) of the tuners in
    ``trajs``, against the best fixed cell and the cell nearest the episode's true noise."""
    plt = _plt()
    tc = tuple(int(v) for v in true_cell.split(","))
    fig, axes = plt.subplots(2, 1, figsize=(11.5, 5.8), sharex=True)
    shown = sorted(trajs, key=_line_rank)[: MAX_LINES - 2]  # beside the two reference lines
    for name in shown:
        tr = trajs[name]
        t = np.array(tr["t"])
        cells = np.array(tr["cells"], dtype=np.float64)  # (P, A, 2)
        rl = is_deep_rl(name)
        for k, ax in enumerate(axes):
            (line,) = ax.plot(
                t, cells[:, :, k].mean(axis=1), lw=1.8 if rl else 1.1, zorder=3 if rl else 2, label=name
            )
            ax.fill_between(
                t, cells[:, :, k].min(axis=1), cells[:, :, k].max(axis=1), color=line.get_color(), alpha=0.12
            )
    for k, (ax, lab) in enumerate(
        zip(axes, ("Q index i (grid row, no unit)", "R index j (grid column, no unit)"))
    ):
        ax.axhline(best[k], color="k", lw=1.5, ls="-", alpha=0.6, label=f"best fixed cell {best}")
        ax.axhline(tc[k], color="k", lw=1.0, ls=":", label=f"nearest true noise {tc}")
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    if not trajs:
        for ax in axes:
            ax.text(
                0.5,
                0.5,
                "no tuner recorded its chosen cells",
                transform=ax.transAxes,
                ha="center",
                color="0.35",
            )
    legend_outside(axes[0], fontsize=7)
    axes[1].set_xlabel("t (s)")
    left_out = [n for n in trajs if n not in shown]
    if left_out:
        title += f"; not drawn: {', '.join(left_out)}"
    fig.suptitle(wrap(title, 110), fontsize=10)
    fig.tight_layout()
    save_figure(fig, path, dpi)
