"""The numbers and sentences of ``mas-rukf reproduce``'s results: aggregates, tables, claims.

Per (scenario, estimator) the mean and 95 % bootstrap CI of every metric (:func:`aggregate`),
the results table (:func:`markdown_table`), the paper's claims checked against the aggregates
(:func:`claims`) and the adaptive filters' table and findings (:func:`adaptive_table`,
:func:`adaptive_findings`): pure functions of the rows, which
:mod:`mas_rukf_env.train.study.reproduce` writes into its files and ``docs/results.md``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mas_rukf_env.modes import ADAPTIVE_FILTERS

from . import stats
from .reproduce_episodes import ESTIMATORS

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
# the results' sentences and the adaptive section


def _agg(aggs: list[dict], sc: str, est: str) -> dict | None:
    return next((a for a in aggs if a["scenario"] == sc and a["estimator"] == est), None)


# the adaptive output filters of the results' adaptive section, and what they are compared with
ADAPTIVE = ADAPTIVE_FILTERS.names
ADAPTIVE_REFERENCES = ("rukf", "best-fixed")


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
