"""``mas-rukf benchmark``: evaluate tuners on the suite and rank them against the reference."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mas_rukf_env.atomic import check_writable_folder

from ..args import check_each
from ..study import selection
from . import board as BD
from . import episodes as EP
from .entries import CLOCK, EVENT_ORACLE, RUKF, V1, resolve_tuners, tuned_entries
from .reference import (
    REFERENCE,
    is_installed_reference,
    load_reference,
    merge_rows,
    seed_user_reference,
    user_reference,
    write_reference,
)
from .schedules import fit_clock
from .score import scores
from .tasks import CONDITIONS, EVAL_SEED0, ROW_FIELDS, SCAN_SEED0, TASKS, WINDOW, task_config

__all__ = ["REFERENCE_BASELINES", "BenchmarkArgs", "best_cell", "run_benchmark", "stability"]

REFERENCE_BASELINES = (RUKF, "heuristic", EVENT_ORACLE, V1, CLOCK, "aukf", "sage-husa", "vb-akf")
"""What ``--build-reference`` runs besides every fixed cell (the best constant, the hindsight-best
cell and the ceiling are computed from those)."""
COMPARE = (RUKF, CLOCK, "huber (tuned)")


@dataclass(frozen=True)
class BenchmarkArgs:
    """Arguments of ``mas-rukf benchmark``."""

    tuners: tuple[str, ...] = field(
        default=(),
        metadata={
            "help": "tuners to rank: built-in names (rukf, fixed:i,j, heuristic, event-oracle, v1-schedule, "
            "clock-schedule, ...), trained run folders, or module:callable factories",
            "positional": True,
        },
    )
    runs_dir: str | None = field(
        default=None, metadata={"help": "also every finished run folder under this folder"}
    )
    tuned: str | None = field(
        default=None,
        metadata={
            "help": "JSON file {label: {task: estimator}}: baselines whose setting was chosen per task on the scan"
        },
    )
    shipped_agents: bool = field(
        default=False, metadata={"help": "also every learner shipped with the reference (rescores its rows)"}
    )
    tasks: tuple[str, ...] = field(default=TASKS, metadata={"help": "tasks of the suite to run"})
    conditions: tuple[str, ...] = field(default=CONDITIONS, metadata={"help": "evaluation conditions"})
    seeds: int = field(
        default=100, metadata={"help": f"evaluation episodes per task and condition (seeds {EVAL_SEED0} + k)"}
    )
    scan_seeds: int = field(
        default=100,
        metadata={
            "help": f"--build-reference: training episodes of the best-cell scan (seeds {SCAN_SEED0} + k)"
        },
    )
    reference: str | None = field(
        default=None,
        metadata={
            "help": "reference folder to read (default: the shipped one) and, with --update-reference, to write"
        },
    )
    build_reference: bool = field(
        default=False,
        metadata={"help": "run the scan and the baselines too, and write them with the given tuners"},
    )
    update_reference: bool = field(
        default=False,
        metadata={
            "help": "write the evaluated tuners' rows into the reference (--reference, else a user folder)"
        },
    )
    decision_limit: float = field(
        default=10.0, metadata={"help": "seconds one decision of a tuner may take (0: no limit)"}
    )
    workers: int = field(default=2, metadata={"help": "worker processes"})
    n_boot: int = field(default=2000, metadata={"help": "bootstrap resamples"})
    out: str = field(default="results/benchmark", metadata={"help": "output folder (JSON, CSV, figures)"})
    fig_format: str = field(default="png", metadata={"help": "figure format: png | pdf | svg"})
    progress_bar: bool = field(default=True, metadata={"help": "progress bars"})
    docs: str | None = field(
        default=None,
        metadata={
            "help": "also write the leaderboard into this markdown file (between its benchmark markers)"
        },
    )

    def __post_init__(self) -> None:
        if isinstance(self.tuners, str):
            object.__setattr__(self, "tuners", (self.tuners,))
        check_each("tasks", self.tasks, TASKS, f"is not a task of the suite; must be among {list(TASKS)}")
        check_each("conditions", self.conditions, CONDITIONS, f"must be one of {list(CONDITIONS)}")
        for name in ("seeds", "scan_seeds"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 2:
                raise ValueError(f"{name}={v!r}: must be an integer >= 2")
        if not isinstance(self.workers, int) or self.workers < 1:
            raise ValueError(f"workers={self.workers!r}: must be an integer >= 1")
        if not (isinstance(self.decision_limit, (int, float)) and self.decision_limit >= 0):
            raise ValueError(f"decision_limit={self.decision_limit!r}: must be a number of seconds >= 0")
        if self.fig_format not in ("png", "pdf", "svg"):
            raise ValueError(f"fig_format={self.fig_format!r}: must be png, pdf or svg")


# ---------------------------------------------------------------------------------------------
# the zero point


def best_cell(scan: list[dict[str, Any]], shape: tuple[int, int], horizon: float) -> tuple[int, int]:
    """The best constant cell of scan rows: highest survival, then the lowest geometric-mean RMSE
    over the surviving episodes (the accuracy score's own criterion), then the time lost."""
    rows = [
        {**r, "rmse_0_50": math.log(r["rmse"]) if r["survived"] > 0.5 and r["rmse"] > 0 else float("nan")}
        for r in scan
    ]
    return selection.best_fixed_cell(rows, shape, horizon)


def stability(
    scan: list[dict[str, Any]], shape: tuple[int, int], horizon: float, n: int = 200, seed: int = 0
) -> dict[str, Any]:
    """How often a resample of the scan's episodes (with replacement, ``n`` times) picks each
    cell: ``{"cell", "share", "others": {cell: share}}``."""
    rng = np.random.default_rng(seed)
    by_seed: dict[int, list[dict[str, Any]]] = {}
    for r in scan:
        by_seed.setdefault(r["seed"], []).append(r)
    seeds = sorted(by_seed)
    pick = best_cell(scan, shape, horizon)
    got: Counter[tuple[int, int]] = Counter()
    for _ in range(n):
        draw = rng.choice(seeds, len(seeds), replace=True)
        got[best_cell([r for s in draw for r in by_seed[s]], shape, horizon)] += 1
    return {
        "cell": list(pick),
        "episodes": len(seeds),
        "resamples": n,
        "share": got[pick] / n,
        "others": {f"{c[0]},{c[1]}": k / n for c, k in got.most_common() if c != pick},
    }


# ---------------------------------------------------------------------------------------------
# the command


def _pmap(fn: Any, jobs: list[Any], args: BenchmarkArgs, desc: str) -> list[Any]:
    from ..parallel import pmap

    return pmap(
        fn, jobs, args.workers, desc, unit="job", bar=args.progress_bar, initializer=_init, initargs=(1,)
    )


def _init(threads: int) -> None:
    try:
        import torch

        torch.set_num_threads(threads)
    except ImportError:  # pragma: no cover - the rl extra is optional for built-in tuners
        pass


def _chunks(seeds: list[int], k: int) -> list[list[int]]:
    return [seeds[i : i + k] for i in range(0, len(seeds), k)]


def _scan(args: BenchmarkArgs, meta: dict[str, Any]) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """The scan, the best cells, their stability and the clock schedules of ``args.tasks``."""
    seeds = [SCAN_SEED0 + k for k in range(args.scan_seeds)]
    jobs = [{"task": t, "seeds": c} for t in args.tasks for c in _chunks(seeds, 10)]
    scan = [r for rs in _pmap(EP.scan_job, jobs, args, "best-cell scan") for r in rs]
    info: dict[str, Any] = {"best_cells": {}, "stability": {}, "clock": {}}
    for t in args.tasks:
        cfg = task_config(t, "train")
        rows = [r for r in scan if r["task"] == t]
        st = stability(rows, cfg.grid.shape, cfg.plant.horizon)
        info["best_cells"][t] = st["cell"]
        info["stability"][t] = st
        info["clock"][t] = [[s, list(c)] for s, c in fit_clock(rows, cfg.plant.horizon, WINDOW)]
    return scan, info


def _kept_by_rebuild(folder: str | None, args: BenchmarkArgs) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """What ``--build-reference`` keeps of the reference already in ``folder``: every row, scan row
    and per-task setting of the tasks it does not rebuild (``--tasks``), nothing of those it does
    (their learners' rows too: evaluate the learners again after the rebuild); nothing at all when
    the folder has none or was built with other scan or evaluation seed counts."""
    rows, meta = load_reference(folder) if folder else ([], {})
    if not rows:
        return [], {}
    if (meta.get("scan_seeds"), meta.get("seeds")) != (args.scan_seeds, args.seeds):
        print(
            f"benchmark: --reference {folder}: built with {meta.get('scan_seeds')} scan and "
            f"{meta.get('seeds')} evaluation episodes, not {args.scan_seeds} and {args.seeds}; "
            "rebuilding every task",
            file=sys.stderr,
        )
        return [], {}
    redo = set(args.tasks)
    kept = [r for r in rows if r["task"] not in redo]
    dropped = sorted({r["tuner"] for r in rows if r["task"] in redo and r["family"].startswith("learner")})
    if dropped:
        print(
            f"benchmark: the rebuilt tasks' learner rows are dropped ({', '.join(dropped)}); evaluate them again",
            file=sys.stderr,
        )
    out: dict[str, Any] = {
        k: {t: v for t, v in meta.get(k, {}).items() if t not in redo}
        for k in ("best_cells", "stability", "clock")
    }
    out["scan"] = [r for r in meta.get("scan", []) if r["task"] not in redo]
    return kept, out


def _check_outputs(args: BenchmarkArgs, ref_out: str | None) -> None:
    """Every folder and file this run writes, checked before the first episode."""
    check_writable_folder(args.out, "--out")
    if ref_out is not None:
        check_writable_folder(ref_out, "--reference")
    if args.docs:
        check_writable_folder(args.docs, "--docs", file=True)


def _write_outputs(
    args: BenchmarkArgs,
    board: dict[str, Any],
    rows: list[dict[str, Any]],
    new: list[dict[str, Any]],
    md: str,
    highlight: tuple[str, ...],
) -> list[str]:
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "leaderboard.md"), "w") as f:
        f.write(md + "\n")
    with open(os.path.join(args.out, "benchmark.json"), "w") as f:
        json.dump({"args": dataclasses.asdict(args), **board}, f, indent=1, default=str)
    with open(os.path.join(args.out, "rows.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=ROW_FIELDS, lineterminator="\n", extrasaction="ignore")
        w.writeheader()
        w.writerows(new)
    figs = [
        BD.figure(board, os.path.join(args.out, f"scores.{args.fig_format}"), highlight),
        BD.profiles_figure(rows, board, os.path.join(args.out, f"profiles.{args.fig_format}"), highlight),
    ]
    return [os.path.basename(p) for p in figs]


def _summary(board: dict[str, Any], names: list[str]) -> str:
    """A few lines for stdout: per condition each named tuner's survival and gain."""
    lines = []
    for n in names:
        r = board["tuners"].get(n)
        if r is None:
            continue
        parts = []
        for c, cc in r["conditions"].items():
            ag = cc["aggregate"]
            k, m = ag["survival"][:2]
            g = ag["gain"]
            parts.append(f"{c}: kept {k}/{m}, gain {g[0]:+.1f} % [{g[1]:+.1f}, {g[2]:+.1f}]")
        lines.append(f"  {n:<28} " + "; ".join(parts))
    return "\n".join(lines)


BEGIN = "<!-- mas-rukf benchmark: begin -->"
END = "<!-- mas-rukf benchmark: end -->"


def write_docs(path: str, md: str, args: BenchmarkArgs) -> None:
    """Replace the block between :data:`BEGIN` and :data:`END` of ``path`` (appended if absent)."""
    cmd = f"mas-rukf benchmark {' '.join(args.tuners)}".rstrip() + f" --seeds {args.seeds} --docs {path}"
    block = f"{BEGIN}\n_Generated by `{cmd}` from the reference results; do not edit by hand._\n\n{md}\n{END}"
    text = open(path).read() if os.path.exists(path) else ""
    a, b = text.find(BEGIN), text.find(END)
    text = (
        text[:a] + block + text[b + len(END) :] if 0 <= a < b else text.rstrip("\n") + "\n\n" + block + "\n"
    )
    with open(path, "w") as f:
        f.write(text)


def run_benchmark(args: BenchmarkArgs) -> dict[str, Any]:
    """Evaluate ``args.tuners`` (with ``build_reference``, the scan and the baselines too) on the
    suite, score them with the reference's rows, write ``leaderboard.md``, ``benchmark.json``,
    ``rows.csv`` and the figures into ``args.out``; print a short summary. Returns the board."""
    t0 = time.perf_counter()
    notes: list[str] = []
    from .agents import shipped_agents

    specs = tuple(args.tuners) + (tuple(shipped_agents()) if args.shipped_agents else ())
    entries = resolve_tuners(specs, args.runs_dir, notes)
    if args.tuned:
        with open(args.tuned) as f:
            data = json.load(f)
        entries += tuned_entries(data.get("picks", data))
    read_from = args.reference or REFERENCE
    write_to = None
    if args.build_reference or args.update_reference:
        write_to = args.reference or user_reference()
        if is_installed_reference(write_to) and not os.environ.get("MAS_RUKF_WRITE_SHIPPED_REFERENCE"):
            raise ValueError(
                f"--reference {write_to}: the reference shipped inside the package is never written; "
                "name another folder"
            )
    _check_outputs(args, write_to)
    for n in notes:
        print(f"benchmark: {n}", file=sys.stderr)
    if write_to is not None and args.reference is None and not args.build_reference:
        seed_user_reference(write_to)
        read_from = write_to
    if args.build_reference:
        ref_rows, meta = _kept_by_rebuild(write_to, args)
    else:
        ref_rows, meta = load_reference(read_from)
    if not args.build_reference and not ref_rows:
        raise ValueError(
            f"reference {read_from}: no reference results there (build them with --build-reference)"
        )
    if args.build_reference:
        entries = resolve_tuners(REFERENCE_BASELINES) + entries
        scan, info = _scan(args, meta)
        for k in ("best_cells", "stability", "clock"):
            info[k] = {**meta.get(k, {}), **info[k]}
        meta = {**info, "scan": meta.get("scan", []) + scan, "scan_seeds": args.scan_seeds,
                "scan_seed0": SCAN_SEED0}  # fmt: skip
    missing = [t for t in args.tasks if t not in meta.get("best_cells", {})]
    if missing:
        raise ValueError(
            f"reference {read_from}: no best cell for {missing} (rebuild it with --build-reference)"
        )
    seeds = [EVAL_SEED0 + k for k in range(args.seeds)]
    if ref_rows and meta.get("seeds") and meta["seeds"] != args.seeds:
        print(
            f"benchmark: the reference has {meta['seeds']} episodes per condition; scoring on those both have",
            file=sys.stderr,
        )
    limit = args.decision_limit or None
    jobs: list[tuple[Any, dict[str, Any]]] = []
    if args.build_reference:
        jobs += [
            (EP.cells_job, {"task": t, "condition": c, "seeds": s})
            for t in args.tasks
            for c in args.conditions
            for s in _chunks(seeds, 10)
        ]
    for e in entries:
        for t in args.tasks:
            if e.task not in (None, t):
                continue
            for c in args.conditions:
                spec = {"entry": e, "task": t, "condition": c, "best": list(meta["best_cells"][t]),
                        "clock": meta.get("clock", {}).get(t), "decision_limit": limit}  # fmt: skip
                jobs += [(EP.job, {**spec, "seeds": s}) for s in _chunks(seeds, 25)]
    new = [r for rs in _pmap(_dispatch, jobs, args, "benchmark episodes") for r in rs]
    new_labels = {r["tuner"] for r in new if r["family"] != "constant"}
    if write_to is not None:
        merged = merge_rows(ref_rows, new)
        scan_rows = meta.get("scan", [])
        out_meta = {
            **{k: v for k, v in meta.items() if k != "scan"},
            "version": 2,
            "tasks": list(TASKS),
            "conditions": list(CONDITIONS),
            "seeds": args.seeds,
            "eval_seed0": EVAL_SEED0,
        }
        write_reference(write_to, merged, scan_rows, out_meta)
        print(f"benchmark: wrote the reference {write_to}", file=sys.stderr)
        rows = merged
    else:
        rows = [r for r in ref_rows if r["tuner"] not in new_labels] + new
    board = scores(rows, meta["best_cells"], args.tasks, args.conditions, args.n_boot, compare=COMPARE)
    board["stability"] = meta.get("stability", {})
    board["clock"] = meta.get("clock", {})
    highlight = tuple(sorted(new_labels))
    md = BD.markdown(board, rows, args.tasks, highlight)
    figs = _write_outputs(args, board, rows, new, md, highlight)
    if args.docs:
        write_docs(args.docs, md, args)
    print(_summary(board, sorted(new_labels) or ["best-constant", RUKF]))
    for w in BD.warnings_of(board):
        if any(w.startswith(n + " ") for n in new_labels):
            print(f"benchmark: warning: {w}", file=sys.stderr)
    print(
        f"wrote {args.out}/leaderboard.md, benchmark.json, rows.csv, {', '.join(figs)} "
        f"({len(new)} episodes in {time.perf_counter() - t0:.0f} s)"
    )
    return board


def _dispatch(item: tuple[Any, dict[str, Any]]) -> list[dict[str, Any]]:
    fn, job = item
    return fn(job)
