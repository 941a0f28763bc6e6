"""``mas-rukf sweep CONFIG``: a grid of independent ``mas-rukf`` jobs, locally or on Ray.

A sweep config (JSON, or TOML on Python >= 3.11) lists job groups; each group expands the
Cartesian product of its ``grid`` into jobs of one ``mas-rukf`` sub-command::

    {"name": "ppo-vs-q",
     "groups": [
       {"command": "train",
        "grid": {"scenario": ["default/uncertain-dynamics", "default/comm-delay"],
                 "algo": ["ppo", "tabular-q"], "seed": [0, 1, 2]},
        "args": {"total-timesteps": 20000, "overrides": ["plant__horizon=10.0"]}},
       {"command": "simulate", "grid": {"estimator": ["rukf", "aukf"], "seed": [0, 1]}}
     ]}

Every job runs as its own process (``python -m mas_rukf_env.train.cli COMMAND ...``) and writes into its own
folder ``<out>/<job name>/`` (``train`` gets ``--runs-dir``/``--run-name``, ``simulate``
``--json-out``, ``reproduce`` ``--out``), with its log. A job that succeeds gets a ``DONE.json``
marker (written atomically); re-running a sweep skips jobs that have one. A failed job is retried
``--retries`` times and reported. ``--backend ray`` runs the same job function as Ray tasks
(``ray.init(address=--address or $RAY_ADDRESS)``; every node must see ``--out``).
"""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

from mas_rukf_env.atomic import atomic_json

__all__ = ["Job", "SweepArgs", "expand", "load_config", "run_job", "run_sweep"]

_OUTPUT_FLAGS = {
    "train": lambda d: ["--runs-dir", os.path.dirname(d), "--run-name", os.path.basename(d)],
    "simulate": lambda d: ["--json-out", os.path.join(d, "result.json")],
    "reproduce": lambda d: ["--out", d],
    "bench": lambda d: ["--json-out", os.path.join(d, "bench.json")],
}


@dataclass(frozen=True)
class SweepArgs:
    config: str = field(default="", metadata={"help": "sweep config file (JSON or TOML)", "positional": True})
    out: str = field(
        default="runs/sweeps", metadata={"help": "parent folder; the sweep writes <out>/<name>/"}
    )
    backend: str = field(default="local", metadata={"help": "local (process pool) | ray"})
    workers: int = field(default=2, metadata={"help": "concurrent jobs (local backend)"})
    retries: int = field(default=1, metadata={"help": "retries of a failed job"})
    address: str | None = field(
        default=None, metadata={"help": "Ray cluster address (default $RAY_ADDRESS, else a local Ray)"}
    )
    timeout: float = field(default=0.0, metadata={"help": "per-job timeout in seconds (0: none)"})
    dry_run: bool = field(
        default=False, metadata={"help": "list the jobs and whether they are done, run nothing"}
    )


@dataclass(frozen=True)
class Job:
    name: str
    command: str
    args: tuple[str, ...]

    def argv(self, folder: str) -> list[str]:
        return [self.command, *self.args, *_OUTPUT_FLAGS[self.command](folder)]


def load_config(path: str) -> dict[str, Any]:
    if not os.path.exists(path):
        raise ValueError(f"config={path!r}: no such file")
    with open(path, "rb") as f:
        raw = f.read()
    try:
        if path.endswith(".toml"):
            import tomllib

            cfg = tomllib.loads(raw.decode())
        else:
            cfg = json.loads(raw)
    except Exception as e:
        raise ValueError(f"config={path!r}: cannot be parsed ({type(e).__name__}: {e})") from None
    if not isinstance(cfg, dict) or not isinstance(cfg.get("groups"), list) or not cfg["groups"]:
        raise ValueError(f"config={path!r}: needs a non-empty list 'groups'")
    return cfg


def _flags(args: dict[str, Any]) -> list[str]:
    out: list[str] = []
    for k, v in args.items():
        flag = "--" + str(k).replace("_", "-")
        if isinstance(v, bool):
            out.append(flag if v else "--no-" + flag[2:])
        elif isinstance(v, list | tuple):
            out += [flag, *(str(x) for x in v)]
        else:
            out += [flag, str(v)]
    return out


def _slug(v: Any) -> str:
    s = str(v).replace("/", "_").replace("+", "_").replace(",", "-").replace(" ", "")
    return "".join(c for c in s if c.isalnum() or c in "_-.=")


def expand(cfg: dict[str, Any]) -> list[Job]:
    """All jobs of a sweep config, in a stable order, with unique names."""
    jobs: list[Job] = []
    for gi, g in enumerate(cfg["groups"]):
        cmd = g.get("command")
        if cmd not in _OUTPUT_FLAGS:
            raise ValueError(f"groups[{gi}].command={cmd!r}: must be one of {sorted(_OUTPUT_FLAGS)}")
        grid = g.get("grid", {})
        if not isinstance(grid, dict) or any(not isinstance(v, list) or not v for v in grid.values()):
            raise ValueError(f"groups[{gi}].grid: must map argument names to non-empty lists")
        base = g.get("args", {})
        keys = list(grid)
        for combo in itertools.product(*(grid[k] for k in keys)):
            point = dict(zip(keys, combo))
            name = "__".join([cmd, *(f"{_slug(k)}={_slug(v)}" for k, v in point.items())]) or cmd
            jobs.append(Job(name=name, command=cmd, args=tuple(_flags({**base, **point}))))
    names = [j.name for j in jobs]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise ValueError(f"config: jobs with the same arguments appear twice: {sorted(dup)[:3]}")
    return jobs


def run_job(job: Job, folder: str, retries: int = 1, timeout: float = 0.0) -> dict[str, Any]:
    """Run one job (with retries) in its own process; returns its record. Used by both backends."""
    os.makedirs(folder, exist_ok=True)
    done = os.path.join(folder, "DONE.json")
    if os.path.exists(done):
        with open(done) as f:
            return {**json.load(f), "skipped": True}
    attempts = []
    for attempt in range(1 + max(0, retries)):
        t0 = time.time()
        log = os.path.join(folder, f"log.{attempt}.txt")
        with open(log, "w") as lf:
            try:
                rc = subprocess.run(
                    [sys.executable, "-m", "mas_rukf_env.train.cli", *job.argv(folder)],
                    stdout=lf,
                    stderr=subprocess.STDOUT,
                    timeout=timeout or None,
                    check=False,
                ).returncode
            except subprocess.TimeoutExpired:
                rc = -9
        attempts.append({"attempt": attempt, "returncode": rc, "seconds": time.time() - t0, "log": log})
        if rc == 0:
            rec = {
                "name": job.name,
                "command": job.command,
                "args": list(job.args),
                "status": "done",
                "attempts": attempts,
            }
            atomic_json(done, rec)
            return {**rec, "skipped": False}
    return {
        "name": job.name,
        "command": job.command,
        "args": list(job.args),
        "status": "failed",
        "attempts": attempts,
        "skipped": False,
    }


def run_sweep(args: SweepArgs) -> dict[str, Any]:
    cfg = load_config(args.config)
    if args.backend not in ("local", "ray"):
        raise ValueError(f"backend={args.backend!r}: must be 'local' or 'ray'")
    if args.workers < 1:
        raise ValueError(f"workers={args.workers!r}: must be >= 1")
    name = str(cfg.get("name") or os.path.splitext(os.path.basename(args.config))[0])
    root = os.path.join(args.out, _slug(name))
    jobs = expand(cfg)
    os.makedirs(root, exist_ok=True)
    folders = [os.path.join(root, j.name) for j in jobs]
    if args.dry_run:
        for j, d in zip(jobs, folders):
            state = "done" if os.path.exists(os.path.join(d, "DONE.json")) else "todo"
            print(f"{state:5s} {j.name}: mas-rukf {' '.join(j.argv(d))}")
        return {"jobs": len(jobs)}
    t0 = time.time()
    if args.backend == "local":
        from tqdm import tqdm

        with ThreadPoolExecutor(max_workers=args.workers) as ex:
            futs = [ex.submit(run_job, j, d, args.retries, args.timeout) for j, d in zip(jobs, folders)]
            records = [f.result() for f in tqdm(futs, desc=f"sweep {name}", unit="job")]
    else:
        try:
            import ray
        except ImportError:
            raise ValueError("backend='ray' needs Ray: pip install 'mas-rukf-env[ray]'") from None
        address = args.address or os.environ.get("RAY_ADDRESS")
        ray.init(
            address=address,
            ignore_reinit_error=True,
            log_to_driver=False,
            runtime_env={"env_vars": {"PYTHONPATH": os.getcwd()}} if address is None else None,
        )
        remote = ray.remote(num_cpus=1)(run_job)
        refs = [
            remote.remote(j, os.path.abspath(d), args.retries, args.timeout) for j, d in zip(jobs, folders)
        ]
        records = ray.get(refs)
    summary = {"name": name, "backend": args.backend, "seconds": time.time() - t0, "jobs": records}
    atomic_json(os.path.join(root, "sweep.json"), summary)
    n_done = sum(r["status"] == "done" for r in records)
    n_skip = sum(r.get("skipped", False) for r in records)
    failed = [r for r in records if r["status"] == "failed"]
    print(
        f"sweep {name}: {n_done}/{len(records)} done ({n_skip} skipped as already done), {len(failed)} failed, "
        f"{summary['seconds']:.1f} s; results in {root}"
    )
    for r in failed:
        print(f"  FAILED {r['name']} after {len(r['attempts'])} attempt(s); see {r['attempts'][-1]['log']}")
    if failed:
        raise ValueError(f"{len(failed)} job(s) failed")
    return summary
