"""``mas-rukf alignment``: does a reward mode reward good estimation?

Reads top to bottom:

1. for every preset and setting (``fixed``: the preset's own noise, seeds ``0..fixed_seeds-1``;
   ``randomised``: the training distribution of the domain randomisation, seeds
   ``0..random_seeds-1``), hold every grid cell for whole episodes through the PettingZoo env
   (``action_mode="cell"``) and record, per period, the reward every reward mode would have
   paid (:func:`mas_rukf_env.envs.base.period_reward`, the env's own rule) and the true
   position error;
2. per cell: survival, the mean true RMSE over the ranking window (the whole episode; for the
   ``paper/*`` presets, on which every cell loses the plant in the 5-10 s fault, 0 to
   ``--paper-window`` s), and per mode the mean reward per decision (with the env's divergence
   penalty in the period the loop is lost, as an agent trained on it would see it);
3. per mode: the Spearman rank correlation of the cells' mean reward with minus their penalised
   RMSE, and the reward-maximising cell's RMSE relative to the best cell (the best cell by
   :func:`mas_rukf_env.train.study.selection.best_fixed_cell`: survival first, then RMSE);
4. a markdown table (``--out``/table.md, and ``docs/rewards.md`` with ``--docs``) and a CSV.

A reward mode is *aligned* when its argmax cell is the best cell (0 %) and its Spearman is high:
an RL agent that maximises it then learns to estimate well.
"""

from __future__ import annotations

import csv
import dataclasses
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..args import check_each
from .eval_episodes import pmap_with_threads
from .selection import cell_scores

__all__ = ["AlignmentArgs", "run_alignment", "spearman"]

DEFAULT_SCENARIOS = (
    "default/uncertain-dynamics",
    "default/comm-uncertainty",
    "default/comm-delay",
    "paper/uncertain-dynamics",
    "paper/comm-uncertainty",
    "paper/comm-delay",
)
SETTINGS = ("fixed", "randomised")


@dataclass(frozen=True)
class AlignmentArgs:
    scenarios: tuple[str, ...] = field(default=DEFAULT_SCENARIOS, metadata={"help": "presets to measure"})
    fixed_seeds: int = field(default=5, metadata={"help": "seeds per cell with the preset's own noise"})
    random_seeds: int = field(
        default=8, metadata={"help": "seeds per cell on the randomised training distribution"}
    )
    settings: tuple[str, ...] = field(default=SETTINGS, metadata={"help": f"among {SETTINGS}"})
    paper_window: float = field(
        default=7.0,
        metadata={"help": "paper/* presets: rank cells on 0..this many s (before the fault kills them)"},
    )
    penalty_rmse: float = field(default=10.0, metadata={"help": "RMSE (m) a lost episode counts with"})
    out: str = field(default="results/alignment", metadata={"help": "output folder"})
    docs: bool = field(default=False, metadata={"help": "also write docs/rewards.md"})
    workers: int = field(default=2, metadata={"help": "worker processes"})
    progress_bar: bool = field(default=True, metadata={"help": "progress bar"})


def spearman(x: np.ndarray, y: np.ndarray) -> float:
    """Spearman's rank correlation (ties get their average rank); ``nan`` if either is constant."""

    def ranks(v: np.ndarray) -> np.ndarray:
        order = np.argsort(v, kind="mergesort")
        r = np.empty(len(v))
        r[order] = np.arange(len(v), dtype=np.float64)
        for u in np.unique(v):
            m = v == u
            if m.sum() > 1:
                r[m] = r[m].mean()
        return r

    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    rx, ry = ranks(x), ranks(y)
    if rx.std() == 0 or ry.std() == 0:
        return float("nan")
    return float(np.corrcoef(rx, ry)[0, 1])


def window_end(scenario: str, horizon: float, paper_window: float) -> float:
    """End of the ranking window: the horizon, or ``paper_window`` for the ``paper/*`` presets."""
    return min(paper_window, horizon) if scenario.startswith("paper/") else horizon


def _config(scenario: str, setting: str, t_end: float) -> Any:
    from mas_rukf_env.envs.base import make_config

    return make_config(scenario, setting == "randomised", "train", plant__horizon=t_end)


def held_periods(
    cfg: Any, seed: int, cell_at: Callable[[float], tuple[int, int]]
) -> Iterator[tuple[float, Any, np.ndarray, Any]]:
    """One episode of ``cfg`` through the PettingZoo env, every agent holding ``cell_at(t)`` in the
    period that starts at t: yields (t, the period's ``PeriodOutput``, the agents' probe
    advantages ``(1, A)``, the env's core) after each period."""
    from mas_rukf_env.envs.parallel import MasRukfParallelEnv

    env = MasRukfParallelEnv(scenario=cfg, action_mode="cell")
    core = env.core
    D = core.grid_shape[1]
    env.reset(seed=seed)
    while env.agents:
        t = float(core.state.k[0] * cfg.plant.dt)
        i, j = cell_at(t)
        _, _, _, _, infos = env.step({a: i * D + j for a in env.agents})
        adv = np.array([[infos[a]["probe_advantage"] for a in env.possible_agents]])
        yield t, core.last_output, adv, core


def alignment_episode(job: dict[str, Any]) -> dict[str, Any]:
    """One episode of one held cell: mean reward per decision of every mode, true RMSE."""
    from mas_rukf_env.envs.base import REWARD_MODES, period_reward

    cfg = _config(job["scenario"], job["setting"], job["t_end"])
    i, j = job["cell"]
    sums = dict.fromkeys(REWARD_MODES, 0.0)
    se, steps, n_dec = 0.0, 0, 0
    core = None
    for _, out, adv, core in held_periods(cfg, job["seed"], lambda t: (i, j)):
        for m in REWARD_MODES:
            r = period_reward(m, out, cfg, adv)
            sums[m] += float(core.divergence_penalty if out.diverged[0] else r.mean())
        n = int(out.steps[0])
        se += float((out.rmse[0] ** 2).mean()) * n
        steps += n
        n_dec += 1
    assert core is not None
    survived = not bool(core.state.diverged[0])
    rmse = float(np.sqrt(se / max(steps, 1)))
    return {
        "scenario": job["scenario"],
        "setting": job["setting"],
        "cell": (i, j),
        "seed": job["seed"],
        "survived": float(survived),
        "t_div": float(core.state.t_div[0]),
        "rmse_0_50": rmse if survived else float("nan"),
        "rmse_pen": rmse if survived else job["penalty"],
        "decisions": n_dec,
        **{f"reward_{m}": sums[m] / max(n_dec, 1) for m in REWARD_MODES},
    }


def summarise(
    rows: list[dict[str, Any]], scenario: str, setting: str, horizon: float
) -> list[dict[str, Any]]:
    """Per reward mode: Spearman vs -RMSE over the cells, the argmax cell and its RMSE vs the best."""
    from mas_rukf_env.envs.base import PRIVILEGED_REWARD_MODES, REWARD_MODES

    sel = [r for r in rows if r["scenario"] == scenario and r["setting"] == setting]
    cells = sorted({r["cell"] for r in sel})
    C = max(c[0] for c in cells) + 1
    D = max(c[1] for c in cells) + 1
    scores = {s.cell: s for s in cell_scores(sel, (C, D), horizon)}
    best = min(scores.values(), key=lambda s: s.key)
    pen = {c: float(np.mean([r["rmse_pen"] for r in sel if r["cell"] == c])) for c in cells}
    out = []
    for m in REWARD_MODES:
        mean_r = {c: float(np.mean([r[f"reward_{m}"] for r in sel if r["cell"] == c])) for c in cells}
        arg = max(cells, key=lambda c: (mean_r[c], -c[0], -c[1]))
        a = scores[arg]
        if a.survival < best.survival:
            rel = float("inf")
        else:
            rel = a.rmse_0_50 / best.rmse_0_50 - 1.0
        out.append(
            {
                "scenario": scenario,
                "setting": setting,
                "seeds": len({r["seed"] for r in sel}),
                "mode": m,
                "privileged": m in PRIVILEGED_REWARD_MODES,
                "spearman": spearman(
                    np.array([mean_r[c] for c in cells]), -np.array([pen[c] for c in cells])
                ),
                "argmax_cell": f"{arg[0]},{arg[1]}",
                "argmax_survival": a.survival,
                "argmax_rmse": a.rmse_0_50,
                "best_cell": f"{best.cell[0]},{best.cell[1]}",
                "best_survival": best.survival,
                "best_rmse": best.rmse_0_50,
                "rel": rel,
            }
        )
    return out


def _rel(s: dict[str, Any]) -> str:
    if not np.isfinite(s["rel"]):
        return f"loses the plant ({s['argmax_survival']:.0%} survive)"
    return "best" if s["argmax_cell"] == s["best_cell"] else f"{100 * s['rel']:+.0f}%"


def markdown(summary: list[dict[str, Any]], args: AlignmentArgs, windows: dict[str, float]) -> str:
    modes = list(dict.fromkeys(s["mode"] for s in summary))
    lines = [
        "| preset | setting | seeds | window | best cell (RMSE m) | "
        + " | ".join(f"`{m}`{' (privileged)' if m == 'error' else ''}" for m in modes)
        + " |",
        "|---|---|---|---|---|" + "---|" * len(modes),
    ]
    keys = list(dict.fromkeys((s["scenario"], s["setting"]) for s in summary))
    for sc, st in keys:
        rows = {s["mode"]: s for s in summary if (s["scenario"], s["setting"]) == (sc, st)}
        b = next(iter(rows.values()))
        surv = "" if b["best_survival"] == 1 else f", {b['best_survival']:.0%} survive"
        best = f"{b['best_cell']} ({b['best_rmse']:.4f}{surv})"
        cells = [f"{rows[m]['spearman']:+.2f} / {rows[m]['argmax_cell']}: {_rel(rows[m])}" for m in modes]
        lines.append(
            f"| `{sc}` | {st} | {b['seeds']} | 0-{windows[sc]:g} s | {best} | " + " | ".join(cells) + " |"
        )
    return "\n".join(lines)


def run_alignment(args: AlignmentArgs) -> dict[str, Any]:
    import mas_rukf_env as mre

    check_each("settings", args.settings, SETTINGS)
    if args.fixed_seeds < 1 or args.random_seeds < 1:
        raise ValueError("fixed_seeds and random_seeds must be >= 1")
    t0 = time.perf_counter()
    windows = {}
    jobs = []
    for sc in args.scenarios:
        cfg = mre.get_scenario(sc)
        t_end = window_end(sc, cfg.plant.horizon, args.paper_window)
        windows[sc] = t_end
        C, D = cfg.grid.shape
        for st in args.settings:
            n = args.fixed_seeds if st == "fixed" else args.random_seeds
            for i in range(C):
                for j in range(D):
                    for seed in range(n):
                        jobs.append(
                            {
                                "scenario": sc,
                                "setting": st,
                                "cell": (i, j),
                                "seed": seed,
                                "t_end": t_end,
                                "penalty": args.penalty_rmse,
                            }
                        )
    rows = pmap_with_threads(alignment_episode, jobs, args.workers, 1, "held cells", args.progress_bar)
    summary = []
    for sc in args.scenarios:
        for st in args.settings:
            summary += summarise(rows, sc, st, windows[sc])
    wall = time.perf_counter() - t0
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "episodes.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows({**r, "cell": f"{r['cell'][0]},{r['cell'][1]}"} for r in rows)
    with open(os.path.join(args.out, "summary.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(summary[0]))
        w.writeheader()
        w.writerows(summary)
    table = markdown(summary, args, windows)
    with open(os.path.join(args.out, "table.md"), "w") as f:
        f.write(table + "\n")
    print(table)
    print(f"{len(rows)} episodes in {wall:.0f} s; tables in {args.out}")
    if args.docs:
        write_docs(table, args, len(rows), wall)
    return {"summary": summary, "wall_s": wall, "episodes": len(rows), "args": dataclasses.asdict(args)}


def write_docs(table: str, args: AlignmentArgs, n: int, wall: float) -> None:
    path = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "docs", "rewards.md")
    head = open(path).read().split("<!-- alignment table -->")[0] if os.path.exists(path) else "# Rewards\n\n"
    cmd = "mas-rukf alignment --docs"
    with open(path, "w") as f:
        f.write(head + "<!-- alignment table -->\n")
        f.write(
            f"Measured with `{cmd}` ({n} episodes, {wall:.0f} s on 2 cores; fixed noise: seeds "
            f"0-{args.fixed_seeds - 1}, randomised: seeds 0-{args.random_seeds - 1} of the training "
            "distribution). Each entry: Spearman of the cells' mean reward against minus their "
            "penalised RMSE / the reward-maximising cell: its RMSE relative to the best cell's "
            '("best": it is the best cell).\n\n'
        )
        f.write(table + "\n")
