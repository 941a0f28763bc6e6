"""Benchmark v2's score: survival beside an accuracy that no lost episode and no small task can
dominate.

Per task and condition, on the same evaluation episodes for every tuner:

* **survival**: episodes that kept the plant, pooled over training seeds, with a 95 % Wilson
  interval;
* **accuracy**: per episode the log ratio ``L = log(rmse_tuner / rmse_best)`` against the best
  constant cell, on the episodes both kept the plant; per training seed its mean; the tuner's
  mean over seeds. Reported as the geometric-mean **gain** ``100 (1 - exp(mean L))`` %: +10 %
  is an RMSE 10 % below the best constant's on the typical episode. A log ratio is scale-free,
  so a task whose errors are a few mm weighs as much as one of 30 cm, and a lost episode is
  counted once, in survival, not as an arbitrary penalty inside the mean;
* **aggregate**: the mean over tasks of the per-task mean log ratio (as a gain), and the IQM of
  the per-(task, seed) values; intervals from a bootstrap stratified by task, crossed over
  training seeds and episodes;
* **run-level probability of improvement** (rliable, Agarwal et al. 2021): ``P(X > Y)``, the
  chance that a run of X has a lower mean log ratio than a run of Y, per task, averaged over
  tasks, with a bootstrap interval; the **paired win share** (episodes where X's RMSE is below
  Y's, both kept the plant) is reported under its own name;
* **share of the ceiling's gain**: ``mean L_tuner / mean L_ceiling`` on the episodes the tuner, the
  best constant and the ceiling all kept, only where the ceiling's gain is at least
  :data:`MIN_HEADROOM` (a smaller denominator makes the ratio noise).

:func:`penalised` is v1's score (a lost episode counted as ``penalty`` m, normalised between the
best constant and the ceiling), kept to show how the ordering depends on the penalty.
"""

from __future__ import annotations

import math
import zlib
from collections import defaultdict
from typing import Any

import numpy as np

from ..study import stats
from .entries import BEST, CEILING, EVENT_ORACLE, HINDSIGHT, RUKF
from .tasks import CONDITIONS, TASKS

__all__ = [
    "MIN_EPISODES",
    "MIN_HEADROOM",
    "derived_rows",
    "gain",
    "penalised",
    "performance_profile",
    "scores",
    "wilson",
]

MIN_HEADROOM = 0.05
"""The ceiling's geometric gain below which the share of it is not reported."""


def gain(log_ratio: float) -> float:
    """A mean log ratio as a gain in per cent: ``100 (1 - exp(L))``."""
    return 100.0 * (1.0 - math.exp(log_ratio)) if np.isfinite(log_ratio) else float("nan")


def wilson(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """The Wilson score interval of ``k`` successes in ``n`` trials."""
    if n == 0:
        return (float("nan"), float("nan"))
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))


# ---------------------------------------------------------------------------------------------
# the derived tuners


def _better(a: dict[str, Any], b: dict[str, Any]) -> bool:
    """Whether episode row ``a`` is better than ``b``: kept the plant, then lower RMSE, then
    held on longer."""
    sa, sb = a["survived"] > 0.5, b["survived"] > 0.5
    if sa != sb:
        return sa
    if sa:
        return a["rmse"] < b["rmse"]
    return a["t_div"] > b["t_div"]


def derived_rows(rows: list[dict[str, Any]], best_cells: dict[str, Any]) -> list[dict[str, Any]]:
    """The rows of the computed tuners: ``best-constant`` (the task's best cell's ``fixed:i,j``
    rows), ``hindsight-best`` (per episode the best fixed cell) and ``ceiling`` (per episode the
    better of hindsight-best and the event oracle)."""
    fixed: dict[tuple[str, str, int], list[dict[str, Any]]] = defaultdict(list)
    event = {}
    for r in rows:
        key = (r["task"], r["condition"], r["seed"])
        if r["family"] == "constant":
            fixed[key].append(r)
        elif r["tuner"] == EVENT_ORACLE:
            event[key] = r
    out = []
    for key, cells in fixed.items():
        task = key[0]
        if task not in best_cells:
            continue
        i, j = best_cells[task]
        bc = [r for r in cells if r["tuner"] == f"fixed:{i},{j}"]
        if bc:
            out.append({**bc[0], "tuner": BEST, "family": "baseline"})
        h = cells[0]
        for r in cells[1:]:
            if _better(r, h):
                h = r
        out.append({**h, "tuner": HINDSIGHT, "family": "ceiling (privileged)"})
        c = event[key] if key in event and _better(event[key], h) else h
        out.append({**c, "tuner": CEILING, "family": "ceiling (privileged)"})
    return out


# ---------------------------------------------------------------------------------------------
# tables


def _index(rows: list[dict[str, Any]]) -> dict[tuple[str, str, str], dict[int, dict[int, dict[str, Any]]]]:
    """``(tuner, task, condition) -> {train_seed: {seed: row}}``."""
    idx: dict[tuple[str, str, str], dict[int, dict[int, dict[str, Any]]]] = defaultdict(
        lambda: defaultdict(dict)
    )
    for r in rows:
        idx[(r["tuner"], r["task"], r["condition"])][r["train_seed"]][r["seed"]] = r
    return idx


def _matrix(
    by_seed: dict[int, dict[int, dict[str, Any]]], eps: list[int]
) -> tuple[np.ndarray, np.ndarray] | None:
    """``(rmse, survived)``, each ``(S, E)``: a row per training seed over the episodes ``eps``;
    None when a seed lacks any of them."""
    R, V = [], []
    for s in sorted(by_seed):
        d = by_seed[s]
        if not all(e in d for e in eps):
            return None
        R.append([d[e]["rmse"] for e in eps])
        V.append([d[e]["survived"] > 0.5 for e in eps])
    return (np.array(R, dtype=float), np.array(V, dtype=bool)) if R else None


def _log_ratio(R: np.ndarray, V: np.ndarray, b: np.ndarray, bv: np.ndarray) -> np.ndarray:
    """``log(R / b)`` where both kept the plant, nan elsewhere; ``(S, E)``."""
    ok = V & bv[None, :] & np.isfinite(R) & (R > 0) & (b[None, :] > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(ok, np.log(np.where(ok, R, 1.0) / np.where(ok, b[None, :], 1.0)), np.nan)


def _seed_means(L: np.ndarray, axis: int = -1) -> np.ndarray:
    with np.errstate(invalid="ignore"), _quiet():
        return np.nanmean(L, axis=axis)


class _quiet:
    def __enter__(self) -> None:
        import warnings

        self._w = warnings.catch_warnings()
        self._w.__enter__()
        warnings.simplefilter("ignore", RuntimeWarning)

    def __exit__(self, *a: Any) -> None:
        self._w.__exit__(*a)


def _ci(point: float, boot: np.ndarray) -> tuple[float, float, float]:
    b = boot[np.isfinite(boot)]
    if b.size == 0:
        return (point, float("nan"), float("nan"))
    lo, hi = np.quantile(b, [0.025, 0.975])
    return (float(point), float(lo), float(hi))


def _gain_ci(t: tuple[float, float, float]) -> tuple[float, float, float]:
    """A (point, lo, hi) of log ratios as gains (the order flips: a lower L is a higher gain)."""
    return (gain(t[0]), gain(t[2]), gain(t[1]))


def _p_improve(x: np.ndarray, y: np.ndarray) -> float:
    """rliable's P(X > Y) of run scores where lower is better: ``mean [x_s < y_r] + 0.5 ties``."""
    x, y = x[np.isfinite(x)], y[np.isfinite(y)]
    if x.size == 0 or y.size == 0:
        return float("nan")
    d = x[:, None] - y[None, :]
    return float((d < 0).mean() + 0.5 * (d == 0).mean())


# ---------------------------------------------------------------------------------------------
# the score table


def scores(*args: Any, **kwargs: Any) -> dict[str, Any]:
    """The v2 score table (see :func:`_scores` for the arguments); the empty-slice warnings of
    tuners that kept no episode are silenced (their entries are nan, and the board says so)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return _scores(*args, **kwargs)


def _scores(
    rows: list[dict[str, Any]],
    best_cells: dict[str, Any],
    tasks: tuple[str, ...] = TASKS,
    conditions: tuple[str, ...] = CONDITIONS,
    n_boot: int = 2000,
    seed: int = 0,
    compare: tuple[str, ...] = (RUKF,),
) -> dict[str, Any]:
    """The v2 score table (module docstring) of every tuner in ``rows`` (which must hold the
    ``fixed:i,j`` rows of every cell; ``derived_rows`` is applied here). ``compare``: the
    tuners besides the best constant each tuner is compared with, run by run and paired."""
    rng = np.random.default_rng(seed)
    rows = [r for r in rows if r["tuner"] not in (BEST, HINDSIGHT, CEILING)]
    rows = rows + derived_rows(rows, best_cells)
    idx = _index(rows)
    family = {r["tuner"]: r["family"] for r in rows}
    names = sorted({r["tuner"] for r in rows if r["family"] != "constant"} | {BEST})
    against = (BEST, *[c for c in compare if c in family and c != BEST])
    board: dict[str, Any] = {
        "tasks": {},
        "tuners": {},
        "compare": list(against),
        "best_cells": dict(best_cells),
    }
    ref: dict[tuple[str, str], dict[str, Any]] = {}
    for task in tasks:
        for cond in conditions:
            bs = idx.get((BEST, task, cond))
            if not bs:
                continue
            eps = sorted(next(iter(bs.values())))
            bm = _matrix(bs, eps)
            assert bm is not None  # (the best constant's own episodes)
            b, bv = bm[0][0], bm[1][0]
            E = len(eps)
            ei = rng.integers(0, E, (n_boot, E))
            cm = _matrix(idx[(CEILING, task, cond)], eps) if (CEILING, task, cond) in idx else None
            cL = _log_ratio(cm[0], cm[1], b, bv)[0] if cm else np.full(E, np.nan)
            runs = {}
            for y in against:
                m = _matrix(idx[(y, task, cond)], eps) if (y, task, cond) in idx else None
                if m is not None:
                    runs[y] = (m, _log_ratio(m[0], m[1], b, bv))
            ref[(task, cond)] = {"eps": eps, "b": b, "bv": bv, "ei": ei, "cL": cL, "runs": runs}
            board["tasks"].setdefault(task, {})[cond] = {
                "episodes": E,
                "best_cell": list(best_cells.get(task, ())),
                "best_constant_gm": float(np.exp(np.mean(np.log(b[bv])))) if bv.any() else float("nan"),
                "best_survival": (int(bv.sum()), E),
                "ceiling_gain": gain(float(np.nanmean(cL))) if np.isfinite(cL).any() else float("nan"),
            }
    for t in names:
        # each tuner's own draws (keyed by its name): adding a tuner moves no other's interval
        rng = np.random.default_rng([seed, zlib.crc32(t.encode())])
        res: dict[str, Any] = {"family": family.get(t, "baseline"), "conditions": {}}
        for cond in conditions:
            per: dict[str, Any] = {}
            boots: dict[str, np.ndarray] = {}
            seed_L: dict[str, np.ndarray] = {}
            seed_boot: dict[str, np.ndarray] = {}
            p_boot: dict[str, dict[str, np.ndarray]] = defaultdict(dict)
            for task in tasks:
                rf = ref.get((task, cond))
                if rf is None or (t, task, cond) not in idx:
                    continue
                rf = _subset(rf, idx[(t, task, cond)], n_boot, rng)
                if rf is None:
                    continue
                m = _matrix(idx[(t, task, cond)], rf["eps"])
                if m is None:
                    continue
                R, V = m
                L = _log_ratio(R, V, rf["b"], rf["bv"])
                S, E = L.shape
                si = rng.integers(0, S, (n_boot, S))
                Lb = L[si[:, :, None], rf["ei"][:, None, :]]
                sm = _seed_means(L)
                smb = _seed_means(Lb)  # (n_boot, S)
                mean_b = np.nanmean(smb, axis=1)
                boots[task] = mean_b
                seed_L[task] = sm
                seed_boot[task] = smb
                k, n = int(V.sum()), V.size
                e: dict[str, Any] = {
                    "train_seeds": S,
                    "survival": (k, n, *wilson(k, n)),
                    "joint_episodes": int(np.isfinite(L).sum()),
                    "log_ratio": _ci(float(np.nanmean(sm)), mean_b),
                    "per_seed_gain": [gain(float(v)) for v in sm],
                }
                e["gain"] = _gain_ci(e["log_ratio"])
                cL = rf["cL"]
                ok = np.isfinite(L) & np.isfinite(cL)[None, :]
                if np.isfinite(cL).any() and gain(float(np.nanmean(cL))) >= 100 * MIN_HEADROOM and ok.any():
                    e["share_of_ceiling"] = float(L[ok].mean() / np.broadcast_to(cL, L.shape)[ok].mean())
                vs: dict[str, Any] = {}
                for y, (_, Ly) in rf["runs"].items():
                    if y == t:
                        continue
                    ys = _seed_means(Ly)
                    ri = rng.integers(0, Ly.shape[0], (n_boot, Ly.shape[0]))
                    ysb = _seed_means(Ly[ri[:, :, None], rf["ei"][:, None, :]])
                    pb = np.array([_p_improve(smb[q], ysb[q]) for q in range(n_boot)])
                    p_boot[y][task] = pb
                    both = np.isfinite(L) & np.isfinite(Ly.mean(axis=0))[None, :]
                    d = np.where(both, L - Ly.mean(axis=0)[None, :], np.nan)
                    db = (
                        _seed_means(d[si[:, :, None], rf["ei"][:, None, :]]).mean(axis=1)
                        if both.any()
                        else np.full(n_boot, np.nan)
                    )
                    win = (d[both] < 0).mean() + 0.5 * (d[both] == 0).mean() if both.any() else float("nan")
                    vs[y] = {
                        "p_improve": _ci(_p_improve(sm, ys), pb),
                        "paired_gain": _gain_ci(_ci(float(np.nanmean(_seed_means(d))), db))
                        if both.any()
                        else (np.nan,) * 3,
                        "win_share": float(win),
                    }
                e["vs"] = vs
                per[task] = e
            if not per:
                continue
            ag: dict[str, Any] = {"tasks": len(per)}
            mean_L = float(np.mean([np.nanmean(v) for v in seed_L.values()]))
            ag["log_ratio"] = _ci(mean_L, np.mean([boots[k] for k in per], axis=0))
            ag["gain"] = _gain_ci(ag["log_ratio"])
            allsc = np.concatenate([v for v in seed_L.values()])
            if np.isfinite(allsc).all():
                # the IQM's bootstrap: per task, the seeds' means resampled with that task's draws
                ag["iqm_gain"] = _gain_ci(_ci(float(stats.iqm(allsc)), _iqm_boot(seed_boot, n_boot)))
            k = sum(v["survival"][0] for v in per.values())
            n = sum(v["survival"][1] for v in per.values())
            ag["survival"] = (k, n, *wilson(k, n))
            ag["vs"] = {}
            for y in against:
                if y == t or not p_boot.get(y):
                    continue
                pt = [per[task]["vs"][y]["p_improve"][0] for task in per if y in per[task]["vs"]]
                pb = np.mean([p_boot[y][task] for task in p_boot[y]], axis=0)
                ws = [per[task]["vs"][y]["win_share"] for task in per if y in per[task]["vs"]]
                ag["vs"][y] = {
                    "p_improve": _ci(float(np.mean(pt)), pb),
                    "win_share": float(np.nanmean(ws)),
                    "tasks": len(pt),
                }
            res["conditions"][cond] = {"tasks": per, "aggregate": ag}
        board["tuners"][t] = res
    return board


MIN_EPISODES = 50
"""A tuner with fewer of a task's evaluation episodes (on every training seed) is not scored there."""


def _subset(
    rf: dict[str, Any], by_seed: dict[int, dict[int, dict[str, Any]]], n_boot: int, rng: np.random.Generator
) -> dict[str, Any] | None:
    """The references ``rf`` restricted to the episodes every training seed of the tuner has
    (a learner evaluated on the first 50 of the 100 episodes is scored on those 50, paired);
    None when fewer than :data:`MIN_EPISODES` (or all of them, if fewer exist)."""
    have = set(rf["eps"])
    for d in by_seed.values():
        have &= set(d)
    if len(have) == len(rf["eps"]):
        return rf
    if len(have) < min(MIN_EPISODES, len(rf["eps"])):
        return None
    keep = np.array([e in have for e in rf["eps"]])
    E = int(keep.sum())
    runs = {y: ((m[0][:, keep], m[1][:, keep]), L[:, keep]) for y, (m, L) in rf["runs"].items()}
    return {
        "eps": [e for e in rf["eps"] if e in have],
        "b": rf["b"][keep],
        "bv": rf["bv"][keep],
        "cL": rf["cL"][keep],
        "ei": rng.integers(0, E, (n_boot, E)),
        "runs": runs,
    }


def _iqm_boot(seed_boot: dict[str, np.ndarray], n_boot: int) -> np.ndarray:
    """The IQM of the per-(task, seed) mean log ratios in each bootstrap draw (each task's seeds
    and episodes resampled by that task's own draws: stratified by task)."""
    out = np.empty(n_boot)
    for q in range(n_boot):
        v = np.concatenate([b[q] for b in seed_boot.values()])
        out[q] = stats.iqm(v[np.isfinite(v)]) if np.isfinite(v).any() else np.nan
    return out


# ---------------------------------------------------------------------------------------------
# v1's penalised score and the performance profile


def penalised(
    rows: list[dict[str, Any]],
    best_cells: dict[str, Any],
    penalty: float,
    tasks: tuple[str, ...] = TASKS,
    conditions: tuple[str, ...] = CONDITIONS,
) -> dict[str, dict[str, float]]:
    """v1's score with a lost episode counted as ``penalty`` m: per tuner and condition the mean
    over tasks of ``(best - tuner) / (best - ceiling)``, each term a mean penalised RMSE."""
    rows = [r for r in rows if r["tuner"] not in (BEST, HINDSIGHT, CEILING)]
    rows = rows + derived_rows(rows, best_cells)
    idx = _index(rows)

    def pen(m: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        return np.where(m[1], m[0], penalty)

    out: dict[str, dict[str, float]] = defaultdict(dict)
    names = {r["tuner"] for r in rows if r["family"] != "constant"}
    for cond in conditions:
        per: dict[str, list[float]] = defaultdict(list)
        for task in tasks:
            if (BEST, task, cond) not in idx or (CEILING, task, cond) not in idx:
                continue
            eps = sorted(next(iter(idx[(BEST, task, cond)].values())))
            b = pen(_matrix(idx[(BEST, task, cond)], eps)).mean()  # type: ignore[arg-type]
            c = pen(_matrix(idx[(CEILING, task, cond)], eps)).mean()  # type: ignore[arg-type]
            for t in names:
                m = _matrix(idx[(t, task, cond)], eps) if (t, task, cond) in idx else None
                if m is not None and b != c:
                    per[t].append(float((b - pen(m).mean()) / (b - c)))
        for t, v in per.items():
            if len(v) == len(tasks):
                out[t][cond] = float(np.mean(v))
    return dict(out)


def performance_profile(
    rows: list[dict[str, Any]], best_cells: dict[str, Any], tuner: str, condition: str, taus: np.ndarray
) -> np.ndarray:
    """The fraction of ``tuner``'s (task, seed, episode) triples, over the episodes the best
    constant kept, whose gain over the best constant is at least ``tau`` % (a lost episode
    counts as below every ``tau``), for each of ``taus``."""
    rows = [r for r in rows if r["tuner"] not in (BEST, HINDSIGHT, CEILING)]
    rows = rows + derived_rows(rows, best_cells)
    b = {(r["task"], r["seed"]): r for r in rows if r["tuner"] == BEST and r["condition"] == condition}
    g = []
    for r in rows:
        if r["tuner"] != tuner or r["condition"] != condition:
            continue
        br = b.get((r["task"], r["seed"]))
        if br is None or br["survived"] < 0.5:
            continue
        g.append(gain(math.log(r["rmse"] / br["rmse"])) if r["survived"] > 0.5 else -np.inf)
    if not g:
        return np.full(len(taus), np.nan)
    ga = np.array(g)
    return np.array([(ga >= t).mean() for t in taus])
