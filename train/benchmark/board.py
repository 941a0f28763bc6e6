"""The leaderboard as markdown and figures, from :func:`~.score.scores`' table."""

from __future__ import annotations

from typing import Any

import numpy as np

from .entries import BEST, RUKF
from .score import penalised, performance_profile
from .tasks import TASKS

__all__ = ["figure", "markdown", "ordering", "profiles_figure", "warnings_of"]

_PRIVILEGED = ("ceiling (privileged)", "user (privileged)")


def _f(v: float, d: int = 1) -> str:
    return "—" if v is None or not np.isfinite(v) else f"{round(v, d) + 0.0:.{d}f}"


def _ci(t: Any, d: int = 1) -> str:
    if t is None:
        return "—"
    return f"{_f(t[0], d)} [{_f(t[1], d)}, {_f(t[2], d)}]"


def _surv(s: Any) -> str:
    k, n, lo, hi = s
    return f"{100 * k / n:.0f} % [{100 * lo:.0f}, {100 * hi:.0f}]" if n else "—"


def _short(task: str) -> str:
    return task.split("/")[-1]


def _order(board: dict[str, Any], cond: str) -> list[str]:
    """Tuners with an aggregate under ``cond``: deployable first, then privileged; each by gain."""
    have = [n for n, r in board["tuners"].items() if cond in r["conditions"]]

    def key(n: str) -> tuple[bool, float]:
        r = board["tuners"][n]
        g = r["conditions"][cond]["aggregate"]["gain"][0]
        return (r["family"] in _PRIVILEGED, -(g if np.isfinite(g) else -1e9))

    return sorted(have, key=key)


def warnings_of(board: dict[str, Any], threshold: float = 0.5) -> list[str]:
    """A line per tuner that lost more than ``threshold`` of the episodes of some (task,
    condition): its accuracy there rests on the few it kept."""
    out = []
    for n, r in board["tuners"].items():
        bad = []
        for cond, c in r["conditions"].items():
            for task, e in c["tasks"].items():
                k, m = e["survival"][:2]
                if m and (m - k) / m > threshold:
                    bad.append(f"{_short(task)} {cond} ({m - k}/{m})")
        if bad:
            out.append(f"{n} lost most episodes on {', '.join(bad)}: its gain there rests on the few it kept")
    return out


def ordering(
    rows: list[dict[str, Any]], board: dict[str, Any], tasks: tuple[str, ...], conditions: tuple[str, ...]
) -> str:
    """The order of the deployable tuners under v1's score (10 m and 1 m penalty) and v2's gain."""
    bc = board["best_cells"]
    v1 = penalised(rows, bc, 10.0, tasks, conditions)
    one = penalised(rows, bc, 1.0, tasks, conditions)
    lines = [
        "| tuner | "
        + " | ".join(f"{c}: v1 score, 10 m | {c}: v1 score, 1 m | {c}: v2 gain (%)" for c in conditions)
        + " |",
        "|---|" + "---|---|---|" * len(conditions),
    ]
    names = [n for n in _order(board, conditions[0]) if board["tuners"][n]["family"] not in _PRIVILEGED]
    for n in names:
        cells = []
        for c in conditions:
            ag = board["tuners"][n]["conditions"].get(c, {}).get("aggregate")
            cells += [
                _f(v1.get(n, {}).get(c, np.nan), 2),
                _f(one.get(n, {}).get(c, np.nan), 2),
                _f(ag["gain"][0]) if ag else "—",
            ]
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def markdown(
    board: dict[str, Any],
    rows: list[dict[str, Any]] | None = None,
    tasks: tuple[str, ...] = TASKS,
    highlight: tuple[str, ...] = (),
) -> str:
    """The leaderboard (module docstring); with ``rows``, also the ordering under v1's score."""
    conds = [c for c in ("train", "test") if any(c in v for v in board["tasks"].values())]
    present = [t for t in tasks if t in board["tasks"]]
    lines = [
        "| task | condition | episodes | best cell | its survival | its RMSE (geometric mean, m) | ceiling's gain |",
        "|---|---|---|---|---|---|---|",
    ]
    for t in present:
        for c in conds:
            p = board["tasks"][t].get(c)
            if p is None:
                continue
            k, n = p["best_survival"]
            lines.append(
                f"| {_short(t)} | {c} | {p['episodes']} | {tuple(p['best_cell'])} | {k}/{n} | "
                f"{p['best_constant_gm']:.4f} | {_f(p['ceiling_gain'])} % |"
            )
    if board.get("stability"):
        lines += [
            "",
            "The zero point: the best constant cell of the 100 scan episodes per task, how often 200 "
            "bootstrap resamples of those episodes pick it (and what else they pick), and the clock "
            "schedule fitted on the same episodes (start s: cell):",
            "",
            "| task | best cell | picked by resamples | other picks | clock schedule |",
            "|---|---|---|---|---|",
        ]
        for t in present:
            st = board["stability"].get(t)
            if not st:
                continue
            others = ", ".join(f"({c}) {100 * v:.0f} %" for c, v in st["others"].items()) or "none"
            clock = ", ".join(f"{s:g}: ({c[0]},{c[1]})" for s, c in board.get("clock", {}).get(t, []))
            lines.append(
                f"| {_short(t)} | {tuple(st['cell'])} | {100 * st['share']:.0f} % of {st['resamples']} | "
                f"{others} | {clock} |"
            )
    vs = [y for y in board["compare"]]
    for c in conds:
        lines += [
            "",
            f"**{c} condition** ({'held-out episodes of the training distribution' if c == 'train' else 'the test split: shifted noise, faults and dynamics'}). "
            "Gain: geometric-mean RMSE reduction against the best constant on the episodes both kept, "
            "mean over the tasks it was run on (`tasks`: compare rows with the same tasks) [95 % CI]; P(X > Y): rliable's run-level probability of improvement [95 % CI]; "
            "win share: paired episodes won.",
            "",
            "| tuner | family | seeds | tasks | survival [95 % CI] | gain % [95 % CI] | IQM gain % | "
            + " | ".join(f"P(X > {y}) | win share vs {y}" for y in vs)
            + " |",
            "|---|---|---|---|---|---|---|" + "---|---|" * len(vs),
        ]
        for n in _order(board, c):
            r = board["tuners"][n]
            ag = r["conditions"][c]["aggregate"]
            seeds = "/".join(
                str(s) for s in sorted({e["train_seeds"] for e in r["conditions"][c]["tasks"].values()})
            )
            cells = []
            for y in vs:
                v = ag["vs"].get(y)
                cells += ["—", "—"] if v is None else [_ci(v["p_improve"], 2), _f(v["win_share"], 2)]
            name = f"**{n}**" if n in highlight else n
            lines.append(
                f"| {name} | {r['family']} | {seeds} | {ag['tasks']} | {_surv(ag['survival'])} | {_ci(ag['gain'])} | "
                f"{_ci(ag.get('iqm_gain'))} | " + " | ".join(cells) + " |"
            )
        lines += [
            "",
            f"Per task, {c} condition: gain % [95 % CI] (episodes kept / run)",
            "",
            "| tuner | " + " | ".join(_short(t) for t in present) + " |",
            "|---|" + "---|" * len(present),
        ]
        for n in _order(board, c):
            row = []
            for t in present:
                e = board["tuners"][n]["conditions"][c]["tasks"].get(t)
                row.append("—" if e is None else f"{_ci(e['gain'])} ({e['survival'][0]}/{e['survival'][1]})")
            lines.append(f"| {n} | " + " | ".join(row) + " |")
    per_seed = [
        "| tuner | task | condition | per-seed gain % | paired gain vs best constant % [95 % CI] | vs rukf % [95 % CI] |",
        "|---|---|---|---|---|---|",
    ]
    for n, r in board["tuners"].items():
        for c, cc in r["conditions"].items():
            for t, e in cc["tasks"].items():
                if e["train_seeds"] < 2:
                    continue
                rk = e["vs"].get(RUKF, {}).get("paired_gain")
                per_seed.append(
                    f"| {n} | {_short(t)} | {c} | {', '.join(_f(g) for g in e['per_seed_gain'])} | "
                    f"{_ci(e['gain'])} | {_ci(rk)} |"
                )
    if len(per_seed) > 2:
        lines += ["", "Learners per training seed:", "", *per_seed]
    if rows is not None and conds:
        lines += [
            "",
            "The deployable tuners' order under v1's score (a lost episode counted as 10 m or 1 m, "
            "normalised between the best constant and the ceiling, mean over tasks) and under v2's gain:",
            "",
            ordering(rows, board, tuple(present), tuple(conds)),
        ]
    warn = warnings_of(board)
    if warn:
        lines += ["", "Warnings:", "", *[f"- {w}" for w in warn]]
    return "\n".join(lines)


def figure(board: dict[str, Any], path: str, highlight: tuple[str, ...] = ()) -> str:
    """Per condition a panel: per tuner the aggregate gain with its interval (bar), each task's
    gain (marker); gains below -60 % are drawn at -60 % and labelled."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    conds = [c for c in ("train", "test") if any(c in r["conditions"] for r in board["tuners"].values())]
    names = list(reversed(_order(board, conds[0]))) if conds else []
    lo_x, hi_x = -60.0, 60.0
    fig, axes = plt.subplots(
        1, max(len(conds), 1), figsize=(5.0 * max(len(conds), 1) + 1.5, 0.32 * max(len(names), 3) + 1.8),
        sharey=True, squeeze=False,
    )  # fmt: skip
    markers = dict(zip(TASKS, "os^D", strict=True))
    for ax, c in zip(axes[0], conds, strict=False):
        for y, n in enumerate(names):
            r = board["tuners"][n]["conditions"].get(c)
            if r is None:
                continue
            m, lo, hi = r["aggregate"]["gain"]
            if not np.isfinite(m):
                k, tot = r["aggregate"]["survival"][:2]
                ax.text(lo_x + 1, y, f"kept {k} of {tot} episodes: no gain", va="center", fontsize=6)
                continue
            priv = board["tuners"][n]["family"] in _PRIVILEGED
            color = "#c44e52" if n in highlight else ("#bbbbbb" if priv else "#4c72b0")
            ax.barh(y, float(np.clip(m, lo_x, hi_x)), color=color, alpha=0.85)
            ax.plot([np.clip(lo, lo_x, hi_x), np.clip(hi, lo_x, hi_x)], [y, y], color="k", lw=1.4)
            if m < lo_x:
                ax.text(lo_x + 1, y, f"{m:.0f} %", va="center", fontsize=6)
            for t, e in r["tasks"].items():
                ax.plot(
                    np.clip(e["gain"][0], lo_x, hi_x), y, markers.get(t, "o"), color="k", ms=4, mfc="none"
                )
        for t, mk in markers.items():
            ax.plot([], [], mk, color="k", mfc="none", ms=4, label=_short(t))
        ax.axvline(0, color="grey", lw=0.8)
        ax.set_xlim(lo_x, hi_x)
        ax.set_title(f"{c} condition", fontsize=9)
        ax.set_xlabel("gain over the best constant (%, geometric-mean RMSE)\nbar: mean over tasks, 95 % CI")
    if conds:
        fig.legend(*axes[0][0].get_legend_handles_labels(), loc="upper center", ncol=4, fontsize=7,
                   title="per-task gain", title_fontsize=7, bbox_to_anchor=(0.5, 1.0))  # fmt: skip
    axes[0][0].set_yticks(range(len(names)), names, fontsize=7)
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def profiles_figure(
    rows: list[dict[str, Any]], board: dict[str, Any], path: str, show: tuple[str, ...] = ()
) -> str:
    """Performance profiles (Agarwal et al. 2021, over episodes): per condition the fraction of
    a tuner's episodes whose gain over the best constant is at least tau. Up to six tuners are
    drawn (``show``, else the best deployable ones and the untrained RUKF); the others as a band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    conds = [c for c in ("train", "test") if any(c in r["conditions"] for r in board["tuners"].values())]
    taus = np.linspace(-60, 60, 121)
    fig, axes = plt.subplots(1, max(len(conds), 1), figsize=(5.2 * max(len(conds), 1), 3.8), squeeze=False)
    bc = board["best_cells"]
    palette = [plt.get_cmap("tab10")(k) for k in range(10)]
    colours: dict[str, Any] = {}
    for ax, c in zip(axes[0], conds, strict=False):
        order = [n for n in _order(board, c) if board["tuners"][n]["family"] not in _PRIVILEGED and n != BEST]
        pick = [n for n in show if n in order] or [n for n in order if n != RUKF][:5] + (
            [RUKF] if RUKF in order else []
        )
        rest = [n for n in order if n not in pick]
        if rest:
            P = np.array([performance_profile(rows, bc, n, c, taus) for n in rest])
            ax.fill_between(
                taus, np.nanmin(P, 0), np.nanmax(P, 0), color="#dddddd", label=f"{len(rest)} others"
            )
        for n in pick[:6]:
            colour = colours.setdefault(n, palette[len(colours) % len(palette)])  # one colour per tuner
            ax.plot(taus, performance_profile(rows, bc, n, c, taus), lw=1.5, label=n, color=colour)
        ax.axvline(0, color="grey", lw=0.8)
        ax.set_xlabel("gain over the best constant, tau (%)")
        ax.set_ylabel("fraction of episodes with gain >= tau")
        ax.set_title(f"{c} condition", fontsize=9)
        ax.set_ylim(0, 1)
        ax.legend(fontsize=6, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path
