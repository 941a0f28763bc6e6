"""Aggregation, paired comparisons and the markdown table of ``mas-rukf evaluate``.

Per tuner, scenario group and condition, :func:`aggregate` computes IQM and mean RMSE with their
intervals (a stratified bootstrap over the evaluation episodes, hierarchical over training seeds
then episodes where a tuner has several, :mod:`mas_rukf_env.train.study.stats`), survival, peak AEM and
the rest of a table row; :func:`improvement` the paired differences and win rates on the primary
metric (:data:`PRIMARY`) for the pairs :func:`comparisons` picks; :func:`markdown_table` writes them.
"""

from __future__ import annotations

from collections import Counter
from typing import Any

import numpy as np

from ..learn.train_base import SB3_ALGOS, is_deep_rl
from . import selection, stats

PRIMARY = "rmse_0_50_pen"  # the metric of every paired comparison
DEEP_RL = SB3_ALGOS  # the algorithms of the deep-RL learners (labels: train_base.is_deep_rl)


# ---------------------------------------------------------------------------------------------
# 4. aggregation and paired comparisons


def _fin(v: np.ndarray) -> np.ndarray:
    return v[np.isfinite(v)]


def _seed_key(s: Any) -> tuple[int, int]:
    return (0, 0) if s is None or s == "" else (1, int(s))


def _per_seed(
    rows: list[dict[str, Any]], conds: tuple[str, ...]
) -> dict[Any, dict[str, dict[int, dict[str, Any]]]]:
    """``{train seed: {condition: {evaluation seed: row}}}`` (baselines: one seed, ``None``)."""
    out: dict[Any, dict[str, dict[int, dict[str, Any]]]] = {}
    for r in rows:
        if r["condition"] in conds:
            out.setdefault(r.get("train_seed"), {}).setdefault(r["condition"], {})[int(r["seed"])] = r
    return {s: out[s] for s in sorted(out, key=_seed_key)}


def _hier(values_per_seed: list[list[np.ndarray]], statistic: Any, n_boot: int, shared: bool) -> tuple:
    return stats.hierarchical_bootstrap_ci(
        values_per_seed, statistic, n_boot=n_boot, shared_episodes=shared and len(values_per_seed) > 1
    )


def _layout(per: dict[Any, dict[str, dict[int, dict[str, Any]]]], conds: tuple[str, ...]) -> tuple:
    """(seeds that ran every condition, per condition the evaluation seeds to use, shared?): the
    evaluation seeds are shared (crossed design) when every training seed ran the same ones."""
    seeds = [s for s in per if all(per[s].get(c) for c in conds)]
    shared = all(set(per[s][c]) == set(per[seeds[0]][c]) for s in seeds for c in conds) if seeds else False
    return seeds, shared


def _values(per: dict[Any, Any], seeds: list[Any], conds: tuple[str, ...], m: str) -> list[list[np.ndarray]]:
    """Per training seed, per condition: ``m`` over the evaluation seeds (in seed order)."""
    return [
        [np.array([per[s][c][k][m] for k in sorted(per[s][c])], dtype=np.float64) for c in conds]
        for s in seeds
    ]


def aggregate(rows: list[dict[str, Any]], n_boot: int, conditions: tuple[str, ...]) -> list[dict[str, Any]]:
    """Per (scenario, tuner, condition) and per (scenario, tuner) over all conditions (the
    conditions are the strata of the bootstrap; training seeds, where there are several, the
    upper level of a hierarchical bootstrap)."""
    out = []
    groups = sorted({r["scenario"] for r in rows})
    tuners = list(dict.fromkeys(r["tuner"] for r in rows))
    for g in groups:
        for tu in tuners:
            mine = [r for r in rows if r["scenario"] == g and r["tuner"] == tu]
            for cond in (*conditions, "all"):
                conds = conditions if cond == "all" else (cond,)
                per = _per_seed(mine, conds)
                seeds, shared = _layout(per, conds)
                if not seeds:
                    continue
                sel = [per[s][c][k] for s in seeds for c in conds for k in sorted(per[s][c])]
                first = sel[0]
                a: dict[str, Any] = {
                    "scenario": g,
                    "tuner": tu,
                    "family": first.get("family", ""),
                    "reward_mode": first.get("reward_mode", ""),
                    "condition": cond,
                    "n": len(sel),
                    "train_seeds": len([s for s in seeds if s is not None and s != ""]),
                }

                for m in ("rmse_0_50_pen", "rmse_5_15_pen", "rmse_15_50_pen"):
                    vals = _values(per, seeds, conds, m)
                    for sname, fn in (("iqm", stats.iqm), ("mean", stats.mean)):
                        a[f"{m}_{sname}"], a[f"{m}_{sname}_lo"], a[f"{m}_{sname}_hi"] = _hier(
                            vals, fn, n_boot, shared
                        )
                    a[f"{m}_seed_min"], a[f"{m}_seed_max"] = stats.seed_range(vals, stats.mean)  # type: ignore[arg-type]
                a["survival"], a["survival_lo"], a["survival_hi"] = _hier(
                    _values(per, seeds, conds, "survived"), stats.mean, n_boot, shared
                )
                for m in ("aem_true_peak", "aem_true_peak_fault"):
                    v = np.array([r[m] for r in sel], dtype=np.float64)
                    a[m] = float(stats.iqm(v)) if v.size else float("nan")
                for m in ("aem_est_50", "rem_est_50", "return", "wall_s"):
                    v = _fin(np.array([r[m] for r in sel], dtype=np.float64))
                    a[m] = float(v.mean()) if v.size else float("nan")
                    a[m + "_n"] = int(v.size)
                cells = Counter(r["cell_mode"] for r in sel if r["cell_mode"])
                a["cell_mode"] = cells.most_common(1)[0][0] if cells else ""
                a["cells_used"] = len(cells)
                out.append(a)
    return out


def _pair_seeds(sx: list[Any], sy: list[Any]) -> list[tuple[Any, Any]]:
    """Training seeds of X paired with Y's: a baseline (one seed) pairs with every seed; two
    learners pair on equal training seeds (the same training episodes), else in sorted order."""
    if len(sy) == 1:
        return [(s, sy[0]) for s in sx]
    if len(sx) == 1:
        return [(sx[0], s) for s in sy]
    common = [s for s in sx if s in sy]
    return [(s, s) for s in common] if common else list(zip(sx, sy))


def improvement(
    rows: list[dict[str, Any]],
    x: str,
    y: str,
    conditions: tuple[str, ...],
    n_boot: int,
    metric: str = PRIMARY,
) -> list[dict[str, Any]]:
    """Tuner x against tuner y on ``metric`` (the penalised RMSE 0-50 s), per scenario and
    condition and over all conditions (the strata):

    * ``diff``: the mean paired difference ``metric_x - metric_y`` (m) over the (training seed,
      evaluation seed) pairs (see :func:`_pair_seeds`; every tuner runs the same evaluation
      seeds, i.e. the same episode noise), with a hierarchical-bootstrap interval (training
      seeds, then the shared evaluation episodes);
    * ``win``: the paired win rate (a tie counts one half) with its Wilson interval over the
      ``n_pairs`` pairs;
    * ``p``: the probability of improvement P(metric_x < metric_y) (ties one half) over all
      (unpaired) pairs of episodes, as rliable computes it, with a bootstrap over episodes.
    """
    out = []
    for g in sorted({r["scenario"] for r in rows}):
        px = _per_seed([r for r in rows if (r["scenario"], r["tuner"]) == (g, x)], conditions)
        py = _per_seed([r for r in rows if (r["scenario"], r["tuner"]) == (g, y)], conditions)
        per: dict[str, list[np.ndarray]] = {}
        aligned: dict[str, bool] = {}  # the same evaluation seeds for every pair of training seeds
        pooled: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        for c in conditions:
            sx = [s for s in px if px[s].get(c)]
            sy = [s for s in py if py[s].get(c)]
            if not sx or not sy:
                continue
            pooled[c] = (
                np.array([r[metric] for s in sx for r in px[s][c].values()]),
                np.array([r[metric] for s in sy for r in py[s][c].values()]),
            )
            per[c], used = [], set()
            for a, b in _pair_seeds(sx, sy):
                common = sorted(set(px[a][c]) & set(py[b][c]))
                used.add(tuple(common))
                per[c].append(np.array([px[a][c][k][metric] - py[b][c][k][metric] for k in common]))
            aligned[c] = len(used) == 1
        keys = list(per) + (["all"] if len(per) > 1 else [])
        for c in keys:
            conds = list(per) if c == "all" else [c]
            n_pairs = len(per[conds[0]])
            if any(len(per[k]) != n_pairs for k in conds):
                continue
            d_seed = [[per[k][i] for k in conds] for i in range(n_pairs)]
            p, lo, hi = stats.probability_of_improvement(
                [pooled[k][0] for k in conds],
                [pooled[k][1] for k in conds],
                lower_is_better=True,
                n_boot=n_boot,
            )
            row: dict[str, Any] = {
                "scenario": g, "x": x, "y": y, "condition": c, "metric": metric,
                "p": p, "lo": lo, "hi": hi,
            }  # fmt: skip
            d_all = np.concatenate([v for s in d_seed for v in s]) if d_seed else np.zeros(0)
            if d_all.size and all(v.size for s in d_seed for v in s):
                shared = all(aligned[k] for k in conds)
                wins = [[(v < 0) + 0.5 * (v == 0) for v in s] for s in d_seed]
                w = stats.wilson_interval(
                    float(np.sum(d_all < 0) + 0.5 * np.sum(d_all == 0)), int(d_all.size)
                )
                wb = _hier(wins, stats.mean, n_boot, shared)
                d = _hier(d_seed, stats.mean, n_boot, shared)
                row.update(
                    n_pairs=int(d_all.size), train_seeds=n_pairs,
                    win=w[0], win_lo=w[1], win_hi=w[2], win_boot_lo=wb[1], win_boot_hi=wb[2],
                    diff=d[0], diff_lo=d[1], diff_hi=d[2],
                )  # fmt: skip
            out.append(row)
    return out


def comparisons(aggs: list[dict[str, Any]]) -> list[tuple[str, str]]:
    """The (x, y) pairs to compare: every learner against every baseline; two learners only when
    they were trained on the same reward mode (deep RL as x against tabular Q as y)."""
    info = {a["tuner"]: a for a in aggs if a["condition"] == "all"}
    learners = [t for t, a in info.items() if a["family"] == "learner"]
    baselines = [t for t, a in info.items() if a["family"] == "baseline"]
    learners.sort(key=lambda t: 0 if is_deep_rl(t) else 1)
    pairs = [(x, y) for x in learners for y in baselines]
    for i, x in enumerate(learners):
        for y in learners[i + 1 :]:
            if info[x]["reward_mode"] == info[y]["reward_mode"]:
                pairs.append((x, y))
    return pairs


def _ci(a: dict[str, Any], key: str, digits: int = 4) -> str:
    v = a[key]
    if not np.isfinite(v):
        return "—"
    return f"{v:.{digits}f} [{a[key + '_lo']:.{digits}f}, {a[key + '_hi']:.{digits}f}]"


def _num(v: float, digits: int = 3) -> str:
    return "—" if not np.isfinite(v) else f"{v:.{digits}g}"


def _improvement_lines(
    sel: list[dict[str, Any]], reward: dict[str, str], title: str, window: str = "0-50 s"
) -> list[str]:
    lines = [
        "",
        f"{title} (penalised RMSE {window}, lower is better; paired by evaluation seed and training seed)",
        "",
        "| X vs Y | reward X / Y | condition | pairs | mean paired difference X - Y (m) "
        "| paired win rate [Wilson 95%] | P(X better than Y) |",
        "|---|---|---|---|---|---|---|",
    ]
    for p in sel:
        win = f"{p['win']:.2f} [{p['win_lo']:.2f}, {p['win_hi']:.2f}]" if "win" in p else "—"
        diff = f"{p['diff']:+.4f} [{p['diff_lo']:+.4f}, {p['diff_hi']:+.4f}]" if "diff" in p else "—"
        rw = f"{reward.get(p['x']) or '—'} / {reward.get(p['y']) or '—'}"
        lines.append(
            f"| {p['x']} vs {p['y']} | {rw} | {p['condition']} | {p.get('n_pairs', '—')} | {diff} | {win} "
            f"| {p['p']:.2f} [{p['lo']:.2f}, {p['hi']:.2f}] |"
        )
    return lines


def markdown_table(
    aggs: list[dict[str, Any]],
    pois: list[dict[str, Any]],
    penalty: float,
    splits: dict[str, str] | None = None,
    windows: dict[str, dict[str, str]] | None = None,
) -> str:
    """``windows``: per scenario group, :func:`mas_rukf_env.train.study.selection.window_labels` of its horizon
    (default: a 50 s horizon's)."""
    lines = []
    for g in sorted({a["scenario"] for a in aggs}):
        w = (windows or {}).get(g) or selection.window_labels(50.0)
        lines += [
            f"**{g}** (RMSE in m; a diverged episode counts as {penalty:g} m; 95% CIs: bootstrap over "
            "the evaluation episodes, stratified by condition; over training seeds, then episodes, for a "
            "learner with several training seeds; per-seed range: min and max over training seeds of "
            f"the mean RMSE {w['all']}; peak AEM_true: IQM over episodes of its maximum from the fault "
            "window's start on)",
            "",
        ]
        if splits and g in splits:
            lines += [f"Conditions: train = held-out seeds of the training ranges; test: {splits[g]}.", ""]
        lines += [
            f"| condition | tuner | reward | seeds | n | survival | RMSE {w['all']} IQM | RMSE {w['all']} mean "
            f"| per-seed range | RMSE {w['fault']} IQM | RMSE {w['settle']} IQM | peak AEM_true | AEM_est {w['end']} "
            f"| REM_est {w['end']} | return | modal cell | s/episode |",
            "|" + "---|" * 17,
        ]
        for a in (a for a in aggs if a["scenario"] == g):
            spread = (
                f"[{a['rmse_0_50_pen_seed_min']:.4f}, {a['rmse_0_50_pen_seed_max']:.4f}]"
                if a["train_seeds"] > 1
                else "—"
            )
            lines.append(
                f"| {a['condition']} | {a['tuner']} | {a['reward_mode'] or '—'} | {a['train_seeds'] or '—'} "
                f"| {a['n']} | {a['survival']:.2f} | {_ci(a, 'rmse_0_50_pen_iqm')} | {_ci(a, 'rmse_0_50_pen_mean')} "
                f"| {spread} | {_ci(a, 'rmse_5_15_pen_iqm')} | {_ci(a, 'rmse_15_50_pen_iqm')} "
                f"| {_num(a['aem_true_peak_fault'])} | {_num(a['aem_est_50'])} | {_num(a['rem_est_50'])} "
                f"| {_num(a['return'])} | {a['cell_mode'] or '—'} | {a['wall_s']:.2f} |"
            )
        sel = [p for p in pois if p["scenario"] == g]
        fam = {a["tuner"]: a["family"] for a in aggs if a["scenario"] == g}
        reward = {a["tuner"]: a["reward_mode"] for a in aggs if a["scenario"] == g}
        vs_base = [p for p in sel if fam.get(p["y"]) == "baseline"]
        vs_learn = [p for p in sel if fam.get(p["y"]) == "learner"]
        if vs_base:
            lines += _improvement_lines(vs_base, reward, "Learners against the baselines", w["all"])
        if vs_learn:
            lines += _improvement_lines(
                vs_learn, reward, "Learners against each other, on like rewards only", w["all"]
            )
        lines.append("")
    return "\n".join(lines)
