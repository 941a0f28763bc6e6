"""The figures of ``mas-rukf reproduce``: the paper's Figures 3-7 and the fixed-cell scan.

:func:`fig_errors` (Figures 3/4: estimation and tracking errors per agent), :func:`fig_metrics`
(Figures 5-7: AEM, REM and RMSE of every estimator, seed 0) and :func:`fig_scan` (the scan's
RMSE and survival per cell), over the shared helpers of :mod:`mas_rukf_env.train.study.figures`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .figures import (
    DEFAULT_DPI,
    GRID_Q_LABEL,
    GRID_R_LABEL,
    MAX_LINES,
    empty_panel,
    save_figure,
    split_lines,
    text_color,
)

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
