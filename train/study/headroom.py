"""``mas-rukf headroom``: how much an adaptive (Q, R) tuner could gain over the best constant cell.

Per scenario preset, on its randomised *training* distribution:

1. a fixed-cell scan (``--scan-seeds`` episodes of every grid cell, seeds ``30000 + k``) picks
   the **best constant** cell by the one rule of :mod:`mas_rukf_env.train.study.selection`;
2. on ``--seeds`` evaluation episodes (seeds ``20000 + k``, the seeds of ``mas-rukf evaluate``)
   every cell is run, which gives the best constant cell's episodes and, per episode, the
   **hindsight-best constant** cell (the ceiling of any constant tuner);
3. the same episodes run the baselines ``aukf``, ``sage-husa``, ``vb-akf``, the NIS-band ``heuristic``
   (:class:`~mas_rukf_env.agents.NisBandTuner`) and the untrained safe ``rukf``, and every trained
   run given with ``--runs`` / found under ``--runs-dir`` for that scenario (a privileged PPO on
   ``--reward-mode error`` is the ceiling of adaptive tuners).

Metrics per episode: the whole-episode (0 s to the horizon) true position RMSE and the RMSE over
the events (the (step, agent) pairs in which an event of ``cfg.events`` scaled the agent's noise:
:meth:`~mas_rukf_env.results.SimResult.event_rms`; ``nan`` for a preset without events), both counting an episode that lost the plant as
``--penalty`` m, and survival. Per tuner: mean and IQM with stratified-bootstrap 95 % intervals
(:mod:`mas_rukf_env.train.study.stats`), and the paired difference to the best constant cell with its
bootstrap interval; ``gain`` is ``1 - mean(tuner) / mean(best constant)``.

Writes ``headroom.json`` and ``headroom.md`` into ``--out`` and prints the markdown; with
``--docs`` it also replaces the headroom section of ``docs/results.md`` (between the markers
:data:`BEGIN` and :data:`END`; ``mas-rukf reproduce --docs`` keeps that section).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import selection, stats

__all__ = [
    "BEGIN",
    "DEFAULT_SCENARIOS",
    "END",
    "HeadroomArgs",
    "docs_block",
    "episode_row",
    "run_headroom",
    "summarise",
]

BEGIN = "<!-- mas-rukf headroom: begin -->"
END = "<!-- mas-rukf headroom: end -->"

DEFAULT_SCENARIOS = (
    "default/uncertain-dynamics",
    "default/comm-uncertainty",
    "default/comm-delay",
    "default/sensor-degradation",
    "default/measurement-outliers",
    "default/process-bursts",
)
EVAL_SEED0 = 20000
SCAN_SEED0 = 30000


@dataclass(frozen=True)
class HeadroomArgs:
    """Arguments of ``mas-rukf headroom``."""

    scenarios: tuple[str, ...] = field(
        default=DEFAULT_SCENARIOS, metadata={"help": "scenario presets (default: every default/* preset)"}
    )
    seeds: int = field(default=10, metadata={"help": "evaluation episodes per scenario (seeds 20000 + k)"})
    scan_seeds: int = field(
        default=10, metadata={"help": "episodes per cell of the best-cell scan (30000 + k)"}
    )
    runs: tuple[str, ...] = field(
        default=(), metadata={"help": "trained run folders to evaluate (each on its own scenario)"}
    )
    runs_dir: str | None = field(
        default=None, metadata={"help": "also every finished run folder under this folder"}
    )
    overrides: tuple[str, ...] = field(
        default=(), metadata={"help": "scenario overrides key=value of every scenario (plant__horizon=10.0)"}
    )
    penalty: float = field(
        default=10.0, metadata={"help": "RMSE (m) counted for an episode that lost the plant"}
    )
    out: str = field(default="results/headroom", metadata={"help": "output folder"})
    docs: bool = field(default=False, metadata={"help": "also write the headroom section of docs/results.md"})
    docs_path: str = field(default="docs/results.md", metadata={"help": "--docs: the file to write it into"})


def episode_row(res: Any, cfg: Any, penalty: float) -> dict[str, float]:
    """Whole-episode and event-step RMSE (raw and penalised) and survival of one episode."""
    failed = bool(res.diverged)
    r_all = res.window_rms("rmse", 0.0, cfg.plant.horizon)
    flags = res.event_flags()
    r_ev = res.event_rms()
    has_events = bool(cfg.events.enabled)
    return {
        "rmse": r_all,
        "rmse_pen": penalty if failed or not np.isfinite(r_all) else r_all,
        "rmse_event": r_ev,
        "rmse_event_pen": (penalty if failed else r_ev) if has_events else float("nan"),
        "survived": float(not failed),
        "t_div": float(res.t_div),
        "event_frac": float(flags.mean()) if flags.size else 0.0,
    }


def _ci(x: np.ndarray, statistic: Any) -> tuple[float, float, float]:
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return (float("nan"),) * 3
    return stats.stratified_bootstrap_ci([x], statistic=statistic, n_boot=2000, seed=0)


def summarise(per_tuner: dict[str, list[dict[str, float]]], reference: str) -> list[dict[str, Any]]:
    """One summary per tuner; paired differences against ``reference`` (same episodes, in order)."""
    ref = np.array([r["rmse_pen"] for r in per_tuner[reference]])
    ref_ev = np.array([r["rmse_event_pen"] for r in per_tuner[reference]])
    out = []
    for name, rows in per_tuner.items():
        x = np.array([r["rmse_pen"] for r in rows])
        ev = np.array([r["rmse_event_pen"] for r in rows])
        d = x - ref
        out.append(
            {
                "tuner": name,
                "n": len(rows),
                "survived": int(sum(r["survived"] for r in rows)),
                "rmse_mean": _ci(x, stats.mean),
                "rmse_iqm": _ci(x, stats.iqm),
                "rmse_event_mean": _ci(ev, stats.mean),
                "diff_vs_ref": _ci(d, stats.mean),
                "gain_vs_ref": float(1.0 - x.mean() / ref.mean()),
                "event_gain_vs_ref": float(1.0 - np.nanmean(ev) / np.nanmean(ref_ev))
                if np.isfinite(ref_ev).any()
                else float("nan"),
            }
        )
    return out


def _runs_for(args: HeadroomArgs) -> list[str]:
    runs = list(args.runs)
    if args.runs_dir and os.path.isdir(args.runs_dir):
        for name in sorted(os.listdir(args.runs_dir)):
            d = os.path.join(args.runs_dir, name)
            if os.path.exists(os.path.join(d, "final_model.zip")) or os.path.exists(
                os.path.join(d, "final_q_tables.npz")
            ):
                runs.append(d)
    return runs


def _scenario(
    args: HeadroomArgs, scenario: str, runs: list[Any], overrides: dict[str, Any]
) -> dict[str, Any]:
    import mas_rukf_env as mre
    from mas_rukf_env.modes import ADAPTIVE_FILTERS
    from mas_rukf_env.policy_runner import run_policy

    from .eval_episodes import condition_config

    cfg = condition_config(scenario, overrides, "train")
    C, D = cfg.grid.shape
    H = cfg.plant.horizon
    cells = [(i, j) for i in range(C) for j in range(D)]
    scan = []
    for c in cells:
        for k in range(args.scan_seeds):
            res = mre.simulate(cfg, f"fixed:{c[0]},{c[1]}", seed=SCAN_SEED0 + k, record=True)
            scan.append(
                {"cell": c, **episode_row(res, cfg, args.penalty), "rmse_0_50": res.window_rms("rmse", 0, H)}
            )
    best = selection.best_fixed_cell(scan, (C, D), H)
    seeds = [EVAL_SEED0 + k for k in range(args.seeds)]
    grid_rows = {
        c: [
            episode_row(mre.simulate(cfg, f"fixed:{c[0]},{c[1]}", seed=s, record=True), cfg, args.penalty)
            for s in seeds
        ]
        for c in cells
    }
    hind_rows, hind_cells = [], []
    for e in range(len(seeds)):
        ep_rows = [{"cell": c, **grid_rows[c][e], "rmse_0_50": grid_rows[c][e]["rmse"]} for c in cells]
        hc = selection.best_fixed_cell(ep_rows, (C, D), H)
        hind_cells.append(hc)
        hind_rows.append(grid_rows[hc][e])
    best_label = f"best constant {best[0]},{best[1]}"
    per_tuner: dict[str, list[dict[str, float]]] = {
        best_label: grid_rows[best],
        "hindsight-best constant (ceiling of constants)": hind_rows,
    }
    for adaptive in ADAPTIVE_FILTERS.names:  # the classical adaptive UKFs
        per_tuner[adaptive] = [
            episode_row(mre.simulate(cfg, adaptive, seed=s), cfg, args.penalty) for s in seeds
        ]
    per_tuner["heuristic (NIS band)"] = [
        episode_row(mre.simulate(cfg, "heuristic", seed=s), cfg, args.penalty) for s in seeds
    ]
    per_tuner["rukf (untrained, safe)"] = [
        episode_row(mre.simulate(cfg, "rukf", seed=s), cfg, args.penalty) for s in seeds
    ]
    for run in runs:
        tuner = run.make_tuner()
        label = (
            f"{run.label} ({run.args.reward_mode}, {run.args.total_timesteps:,} steps, seed {run.args.seed})"
        )
        if run.args.reward_mode == "error":
            label += " [privileged]"
        # the env of the run's reward mode: a policy's observations include its last reward
        per_tuner[label] = [
            episode_row(run_policy(cfg, tuner, s, reward_mode=run.args.reward_mode), cfg, args.penalty)
            for s in seeds
        ]
    return {
        "scenario": scenario,
        "best_cell": list(best),
        "hindsight_cells": [list(c) for c in hind_cells],
        "event_frac": float(np.mean([r["event_frac"] for r in grid_rows[best]])),
        "summary": summarise(per_tuner, best_label),
        "episodes": per_tuner,
    }


def _fmt(ci: tuple[float, float, float], digits: int = 4) -> str:
    if not np.isfinite(ci[0]):
        return "—"
    z = [round(v, digits) + 0.0 for v in ci]  # no "-0.0000"
    return f"{z[0]:.{digits}f} [{z[1]:.{digits}f}, {z[2]:.{digits}f}]"


def markdown(results: list[dict[str, Any]], args: HeadroomArgs) -> str:
    lines = []
    for r in results:
        lines.append(
            f"### `{r['scenario']}` (best constant cell {r['best_cell'][0]},{r['best_cell'][1]}; "
            f"an agent is under an event {100 * r['event_frac']:.0f} % of the time)\n"
        )
        lines.append(
            "| tuner | survival | RMSE 0-50 s mean [95 % CI] | IQM | RMSE under events mean | "
            "paired diff. vs best constant [95 % CI] | gain vs best constant (0-50 s / events) |"
        )
        lines.append("|---|---|---|---|---|---|---|")
        for s in r["summary"]:
            eg = s["event_gain_vs_ref"]
            lines.append(
                f"| {s['tuner']} | {s['survived']}/{s['n']} | {_fmt(s['rmse_mean'])} | {s['rmse_iqm'][0]:.4f} | "
                f"{_fmt(s['rmse_event_mean'])} | {_fmt(s['diff_vs_ref'])} | "
                f"{round(100 * s['gain_vs_ref'], 1) + 0.0:+.1f} % / "
                f"{'—' if not np.isfinite(eg) else f'{round(100 * eg, 1) + 0.0:+.1f} %'} |"
            )
        lines.append("")
    return "\n".join(lines)


def docs_block(path: str) -> str:
    """The headroom section of ``path`` (markers included), or ``""``."""
    if not os.path.exists(path):
        return ""
    with open(path) as f:
        text = f.read()
    a, b = text.find(BEGIN), text.find(END)
    return text[a : b + len(END)] if 0 <= a < b else ""


def _write_docs(path: str, results: list[dict[str, Any]], args: HeadroomArgs, wall_s: float) -> None:
    cmd = (
        f"mas-rukf headroom --scenarios {' '.join(args.scenarios)} --seeds {args.seeds} "
        f"--scan-seeds {args.scan_seeds}"
        + (f" --runs-dir {args.runs_dir}" if args.runs_dir else "")
        + (f" --runs {' '.join(args.runs)}" if args.runs else "")
        + (f" --overrides {' '.join(args.overrides)}" if args.overrides else "")
        + " --docs"
    )
    block = "\n".join(
        [
            BEGIN,
            "## Headroom: what adapting (Q, R) within an episode can gain",
            "",
            f"Generated by `{cmd}` in {wall_s:.0f} s (the section between the markers is rewritten by it; "
            "see `train/study/headroom.py` for the protocol). Randomised training distribution of each preset; "
            f"{args.seeds} evaluation episodes (seeds {EVAL_SEED0}..{EVAL_SEED0 + args.seeds - 1}), the best "
            f"constant cell from a {args.scan_seeds}-episode scan per cell (seeds {SCAN_SEED0}+). An episode "
            f"that loses the plant counts {args.penalty:g} m. Intervals: 95 % bootstrap over episodes "
            "(`train/study/stats.py`); the paired difference is tuner minus best constant on the same episodes. "
            "'RMSE under events' is over the (step, agent) pairs in which an event scaled that agent's noise.",
            "",
            markdown(results, args),
            END,
        ]
    )
    old = docs_block(path)
    text = open(path).read() if os.path.exists(path) else ""
    text = text.replace(old, block) if old else text.rstrip("\n") + "\n\n" + block + "\n"
    with open(path, "w") as f:
        f.write(text)


def run_headroom(args: HeadroomArgs) -> list[dict[str, Any]]:
    """Measure every scenario of ``args``; write ``headroom.json`` / ``headroom.md``; return the results."""
    from mas_rukf_env.scenarios import list_scenarios

    if args.seeds < 1 or args.scan_seeds < 1:
        raise ValueError(f"seeds={args.seeds!r}, scan_seeds={args.scan_seeds!r}: must be >= 1")
    known = set(list_scenarios())
    for s in args.scenarios:
        if s not in known:
            raise ValueError(f"scenarios: unknown scenario {s!r}")
    from ..learn.train_base import parse_overrides

    overrides = parse_overrides(args.overrides)
    loaded = []
    if args.runs or args.runs_dir:
        from ..learn.train import load_run

        loaded = [load_run(d) for d in _runs_for(args)]
    import time

    t0 = time.perf_counter()
    results = []
    for scenario in args.scenarios:
        mine = [r for r in loaded if r.args.scenario == scenario and r.overrides == overrides]
        results.append(_scenario(args, scenario, mine, overrides))
        print(markdown(results[-1:], args), flush=True)
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "headroom.json"), "w") as f:
        json.dump(
            {"args": {k: getattr(args, k) for k in args.__dataclass_fields__}, "results": results},
            f,
            indent=1,
        )
    with open(os.path.join(args.out, "headroom.md"), "w") as f:
        f.write(markdown(results, args))
    if args.docs:
        _write_docs(args.docs_path, results, args, time.perf_counter() - t0)
    return results
