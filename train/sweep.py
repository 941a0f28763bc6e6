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

The config is checked against a schema before anything runs: top-level keys ``name``,
``groups``, ``description``; group keys ``command``, ``grid``, ``args``, ``description``; every
``grid``/``args`` key must be an option of the command with a value of its type. Unknown keys
are rejected by name (with the closest valid ones). The sweep's ``name`` and every job's folder
stay inside ``--out``. More than ``--max-jobs`` jobs (default 10,000) is refused before they are
expanded. The check and the expansion are :mod:`~mas_rukf_env.train.sweep_config`'s.

Every job runs as its own process group (``python -m mas_rukf_env.train.job ...`` running
``mas-rukf COMMAND ...``) and writes into its own folder ``<out>/<name>/<job name>/`` with its
logs (``train`` gets ``--runs-dir``/``--run-name`` for exactly that folder, and ``--resume`` it
once it holds a run: a retry or a re-run continues from the last checkpoint; ``simulate``
``--json-out``, ``reproduce`` ``--out``). A job that succeeds gets a ``DONE.json`` marker
(written atomically); re-running a sweep skips jobs that have one. A failed job is retried
``--retries`` times and reported.

Locks: the sweep holds ``<out>/<name>/.sweep.lock`` (a second sweep on the same folder is refused
with the holder's pid and host), and each job ``<job>/.job.lock``, which its process inherits,
so a job whose sweep was killed still holds it until it ends. When the sweep exits or gets
SIGINT/SIGTERM/SIGHUP it sends SIGTERM to its jobs' process groups (``train`` writes a checkpoint
and stops) and SIGKILL after ``--grace`` seconds; a job whose sweep died (``kill -9``) notices
within a second and stops the same way. ``--backend ray`` runs the same job function as Ray tasks
(``ray.init(address=--address or $RAY_ADDRESS)``; every node must see ``--out``).
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

from mas_rukf_env.atomic import FolderLock, LockedError, atomic_json

from .sweep_config import _NAME, Job, _slug, expand, load_config

__all__ = ["Job", "SweepArgs", "expand", "load_config", "run_job", "run_sweep"]

BACKENDS = ("local", "ray")


@dataclass(frozen=True)
class SweepArgs:
    config: str = field(default="", metadata={"help": "sweep config file (JSON or TOML)", "positional": True})
    out: str = field(
        default="runs/sweeps", metadata={"help": "parent folder; the sweep writes <out>/<name>/"}
    )
    backend: str = field(
        default="local", metadata={"help": "local (a process pool) or ray", "choices": BACKENDS}
    )
    workers: int = field(default=2, metadata={"help": "concurrent jobs (local backend)"})
    retries: int = field(default=1, metadata={"help": "retries of a failed job (train jobs resume)"})
    address: str | None = field(
        default=None, metadata={"help": "Ray cluster address (default $RAY_ADDRESS, else a local Ray)"}
    )
    timeout: float = field(default=0.0, metadata={"help": "per-job timeout in seconds (0: none)"})
    max_jobs: int = field(
        default=10_000,
        metadata={"help": "refuse configs with more jobs than this (checked before expanding)"},
    )
    grace: float = field(
        default=60.0,
        metadata={"help": "seconds a stopped job gets to write its checkpoint before SIGKILL"},
    )
    lock_wait: float = field(
        default=30.0,
        metadata={"help": "seconds to wait for a job folder another process holds (a job still stopping)"},
    )
    dry_run: bool = field(
        default=False, metadata={"help": "list the jobs and whether they are done, run nothing"}
    )


# ---------------------------------------------------------------------------------------------
# running jobs: process groups, locks, stopping

_CHILDREN: dict[int, subprocess.Popen] = {}  # pid -> job process (its own process group)
_CHILDREN_LOCK = threading.Lock()
_STOPPING = threading.Event()


def _signal_children(sig: int) -> None:
    with _CHILDREN_LOCK:
        procs = list(_CHILDREN.values())
    for p in procs:
        if p.poll() is None:
            try:
                os.killpg(p.pid, sig)
            except (ProcessLookupError, PermissionError):
                pass


def _read_done(path: str) -> dict[str, Any] | None:
    """A job's ``DONE.json`` marker, or ``None`` (also, with a warning, when it is damaged)."""
    if not os.path.exists(path):
        return None
    try:
        with open(path, encoding="utf-8") as f:
            rec = json.load(f)
        if not isinstance(rec, dict) or rec.get("status") != "done":
            raise ValueError("not a DONE record")
    except (OSError, ValueError) as e:
        print(f"warning: {path} is damaged ({type(e).__name__}: {e}); the job runs again", file=sys.stderr)
        return None
    return rec


def _record(job: Job, status: str, attempts: list[dict[str, Any]], **extra: Any) -> dict[str, Any]:
    return {
        "name": job.name,
        "command": job.command,
        "args": list(job.args),
        "status": status,
        "attempts": attempts,
        "skipped": False,
        **extra,
    }


def _wait(proc: subprocess.Popen, timeout: float, grace: float) -> int:
    """The job's return code; on timeout its process group gets SIGTERM, then SIGKILL."""
    try:
        return proc.wait(timeout=timeout or None)
    except subprocess.TimeoutExpired:
        pass
    try:
        os.killpg(proc.pid, signal.SIGTERM)
        return proc.wait(timeout=grace)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        return -9
    except ProcessLookupError:  # pragma: no cover - ended meanwhile
        return proc.wait()


def run_job(
    job: Job,
    folder: str,
    retries: int = 1,
    timeout: float = 0.0,
    grace: float = 60.0,
    lock_wait: float = 30.0,
) -> dict[str, Any]:
    """Run one job (with retries) in its own process group under its folder's lock; returns its
    record. Used by both backends."""
    os.makedirs(folder, exist_ok=True)
    lock = FolderLock(folder, ".job.lock", "sweep job folder")
    try:
        lock.acquire(wait=lock_wait)
    except LockedError as e:
        return _record(job, "locked", [], error=str(e))
    try:
        done = os.path.join(folder, "DONE.json")
        rec = _read_done(done)
        if rec is not None:
            return {**rec, "skipped": True}
        attempts: list[dict[str, Any]] = []
        first = 0
        while os.path.exists(os.path.join(folder, f"log.{first}.txt")):
            first += 1  # keep the logs of earlier sweeps
        for k in range(1 + max(0, retries)):
            if _STOPPING.is_set():
                return _record(job, "interrupted", attempts)
            attempt = first + k
            t0 = time.time()
            log = os.path.join(folder, f"log.{attempt}.txt")
            argv = job.argv(folder)
            with open(log, "w") as lf:
                proc = subprocess.Popen(
                    [sys.executable, "-m", "mas_rukf_env.train.job", str(os.getpid()), *argv],
                    stdout=lf,
                    stderr=subprocess.STDOUT,
                    start_new_session=True,  # its own process group: the sweep can stop all of it
                    pass_fds=(lock.fd,) if lock.fd is not None else (),  # the job holds the lock too
                )
                with _CHILDREN_LOCK:
                    _CHILDREN[proc.pid] = proc
                try:
                    lock.update(child_pid=proc.pid, job=job.name)
                    rc = _wait(proc, timeout, grace)
                finally:
                    with _CHILDREN_LOCK:
                        _CHILDREN.pop(proc.pid, None)
            attempts.append(
                {"attempt": attempt, "returncode": rc, "seconds": time.time() - t0, "log": log, "argv": argv}
            )
            if rc == 0:
                rec = _record(job, "done", attempts)
                rec.pop("skipped")
                atomic_json(done, rec)
                return {**rec, "skipped": False}
            if _STOPPING.is_set():
                return _record(job, "interrupted", attempts)
        return _record(job, "failed", attempts)
    finally:
        lock.release()


def _job_state(job: Job, folder: str) -> str:
    if os.path.exists(os.path.join(folder, "DONE.json")):
        return "done"
    lock = os.path.join(folder, ".job.lock")
    if os.path.exists(lock):
        import fcntl

        fd = os.open(lock, os.O_RDONLY)
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
            fcntl.flock(fd, fcntl.LOCK_UN)
        except BlockingIOError:
            return "busy"
        except OSError:  # pragma: no cover - no flock here
            pass
        finally:
            os.close(fd)
    if job.command == "train" and os.path.exists(os.path.join(folder, "config.json")):
        return "resume"
    return "todo"


def _inside(root: str, path: str, what: str) -> None:
    r, p = os.path.realpath(root), os.path.realpath(path)
    if os.path.commonpath([r, p]) != r or p == r:
        raise ValueError(f"{what} {path!r} would lie outside {root!r}")


def run_sweep(args: SweepArgs) -> dict[str, Any]:
    if args.backend not in BACKENDS:
        raise ValueError(f"backend={args.backend!r}: must be one of {list(BACKENDS)}")
    for name in ("workers", "max_jobs"):
        if getattr(args, name) < 1:
            raise ValueError(f"{name}={getattr(args, name)!r}: must be >= 1")
    for name in ("retries",):
        if getattr(args, name) < 0:
            raise ValueError(f"{name}={getattr(args, name)!r}: must be >= 0")
    for name in ("timeout", "grace", "lock_wait"):
        v = getattr(args, name)
        if not (math.isfinite(v) and v >= 0):
            raise ValueError(f"{name}={v!r}: must be a finite number >= 0")
    cfg = load_config(args.config)
    name = str(cfg.get("name") or _slug(os.path.splitext(os.path.basename(args.config))[0]) or "sweep")
    if not _NAME.match(name):
        raise ValueError(f"config={args.config!r}: the sweep name {name!r} is not a folder name; set 'name'")
    root = os.path.join(args.out, name)
    _inside(args.out, root, "sweep folder")
    jobs = expand(cfg, args.max_jobs)
    folders = [os.path.join(root, j.name) for j in jobs]
    for f in folders:
        _inside(root, f, "job folder")
    if args.dry_run:
        for j, d in zip(jobs, folders):
            print(f"{_job_state(j, d):6s} {j.name}: mas-rukf {' '.join(j.argv(d))}")
        return {"jobs": len(jobs)}
    os.makedirs(root, exist_ok=True)
    sweep_lock = FolderLock(root, ".sweep.lock", "sweep folder").acquire()
    _STOPPING.clear()
    got: list[int] = []
    old: dict[int, Any] = {}

    def on_signal(signum: int, frame: Any) -> None:
        got.append(signum)
        if len(got) > 1 and signum == signal.SIGINT:
            _signal_children(signal.SIGKILL)
            return
        _STOPPING.set()
        print(
            f"\n{signal.Signals(signum).name}: stopping the sweep's jobs (train jobs write a checkpoint; "
            f"SIGKILL after {args.grace:g} s)",
            file=sys.stderr,
            flush=True,
        )
        _signal_children(signal.SIGTERM)
        t = threading.Timer(args.grace, _signal_children, (signal.SIGKILL,))
        t.daemon = True
        t.start()

    try:
        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
                old[s] = signal.signal(s, on_signal)
        t0 = time.time()
        if args.backend == "local":
            from tqdm import tqdm

            with ThreadPoolExecutor(max_workers=args.workers) as ex:
                futs = [
                    ex.submit(run_job, j, d, args.retries, args.timeout, args.grace, args.lock_wait)
                    for j, d in zip(jobs, folders)
                ]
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
                remote.remote(j, os.path.abspath(d), args.retries, args.timeout, args.grace, args.lock_wait)
                for j, d in zip(jobs, folders)
            ]
            records = ray.get(refs)
        summary = {"name": name, "backend": args.backend, "seconds": time.time() - t0, "jobs": records}
        atomic_json(os.path.join(root, "sweep.json"), summary)
    finally:
        _signal_children(signal.SIGTERM)  # nothing of this sweep outlives it
        for sig, h in old.items():
            signal.signal(sig, h)
        sweep_lock.release()
    by = Counter(r["status"] for r in records)
    n_skip = sum(r.get("skipped", False) for r in records)
    print(
        f"sweep {name}: {by['done']}/{len(records)} done ({n_skip} skipped as already done), {by['failed']} failed, "
        f"{by['locked']} locked, {by['interrupted']} interrupted, {summary['seconds']:.1f} s; results in {root}"
    )
    for r in records:
        if r["status"] == "failed":
            print(
                f"  FAILED {r['name']} after {len(r['attempts'])} attempt(s); see {r['attempts'][-1]['log']}"
            )
        elif r["status"] == "locked":
            print(f"  LOCKED {r['name']}: {r['error']}")
    if got:
        print(f"sweep {name} was stopped; run the same command again to continue it", file=sys.stderr)
        raise SystemExit(143 if got[0] == signal.SIGTERM else 130)
    if by["failed"] or by["locked"]:
        raise ValueError(f"{by['failed']} job(s) failed, {by['locked']} locked by another process")
    return summary


if __name__ == "__main__":  # the job entry point of earlier versions (a sweep started before an upgrade)
    if len(sys.argv) < 3 or sys.argv[1] != "--child":
        sys.exit("usage: python -m mas_rukf_env.train.job SWEEP_PID COMMAND [ARGS ...]")
    # become that job's process (the same pid, parent and process group): the sweep runs its jobs as
    # processes and imports neither the job module nor the command line it runs
    os.execv(sys.executable, [sys.executable, "-m", "mas_rukf_env.train.job", *sys.argv[2:]])
