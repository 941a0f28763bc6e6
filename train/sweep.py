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
expanded.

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

import dataclasses
import difflib
import itertools
import json
import math
import os
import re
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

__all__ = ["Job", "SweepArgs", "expand", "load_config", "run_job", "run_sweep"]

_OUTPUT_FLAGS = {
    "train": lambda d: ["--runs-dir", os.path.dirname(d), "--run-name", os.path.basename(d)],
    "simulate": lambda d: ["--json-out", os.path.join(d, "result.json")],
    "reproduce": lambda d: ["--out", d],
    "bench": lambda d: ["--json-out", os.path.join(d, "bench.json")],
}
# options the sweep sets itself (per command)
_SWEEP_SET = {
    "train": {"runs_dir", "run_name", "resume", "restart"},
    "simulate": {"json_out"},
    "reproduce": {"out"},
    "bench": {"json_out"},
}
_TRAIN_SESSION = ("progress_bar", "torch_threads", "verbose", "max_env_memory_gb")
_CONFIG_KEYS = ("name", "groups", "description")
_GROUP_KEYS = ("command", "grid", "args", "description")
_CLI_OPTIONS = ("workers", "retries", "timeout", "backend", "address", "out", "max_jobs", "grace")
_NAME = re.compile(r"^[A-Za-z0-9_=+-][A-Za-z0-9_.=+-]*$")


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


@dataclass(frozen=True)
class Job:
    name: str
    command: str
    args: tuple[str, ...]
    session_args: tuple[str, ...] = ()  # train: the options a resumed run still takes

    def argv(self, folder: str) -> list[str]:
        if self.command == "train" and os.path.exists(os.path.join(folder, "config.json")):
            return ["train", "--resume", folder, *self.session_args]
        return [self.command, *self.args, *_OUTPUT_FLAGS[self.command](folder)]


def load_config(path: str) -> dict[str, Any]:
    """The parsed config, checked against the schema (see the module docstring)."""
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
    check_config(cfg, f"config={path!r}: ")
    return cfg


def _unknown(key: Any, valid: tuple[str, ...], where: str) -> ValueError:
    if isinstance(key, str) and key in _CLI_OPTIONS:
        return ValueError(
            f"{where}{key!r} is a command-line option of mas-rukf sweep (--{key.replace('_', '-')}), "
            "not a config key"
        )
    close = difflib.get_close_matches(str(key), valid, n=2)
    hint = f"; did you mean {close}" if close else ""
    return ValueError(f"{where}unknown key {key!r} (valid: {list(valid)}){hint}")


def _command_fields(cmd: str) -> dict[str, tuple[type, bool]]:
    """Option name -> (element type, is a list) of a sweep command's argument dataclass."""
    import typing

    from .args import base_type

    if cmd == "train":
        from .learn.train_base import TrainArgs as cls
    elif cmd == "simulate":
        from .simulate_cmd import SimulateArgs as cls  # type: ignore[assignment]
    elif cmd == "reproduce":
        from .study.reproduce import ReproduceArgs as cls  # type: ignore[assignment]
    else:
        from .bench import BenchArgs as cls  # type: ignore[assignment]
    hints = typing.get_type_hints(cls)
    return {f.name: base_type(hints[f.name]) for f in dataclasses.fields(cls)}


def _scalar_ok(v: Any, tp: type) -> bool:
    if tp is bool:
        return isinstance(v, bool)
    if tp is int:
        return isinstance(v, int) and not isinstance(v, bool)
    if tp is float:
        return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
    if tp is str:
        return isinstance(v, str)
    return isinstance(v, str | int | float) and not isinstance(v, bool)  # pragma: no cover


def _check_value(cmd: str, key: str, v: Any, fields: dict[str, tuple[type, bool]], where: str) -> None:
    tp, seq = fields[key]
    name = getattr(tp, "__name__", str(tp))
    if seq:
        items = v if isinstance(v, list) else [v]
        if not items or not all(_scalar_ok(x, tp) for x in items):
            raise ValueError(f"{where}{key}={v!r}: {cmd} --{key.replace('_', '-')} takes a list of {name}")
    elif not _scalar_ok(v, tp):
        raise ValueError(f"{where}{key}={v!r}: {cmd} --{key.replace('_', '-')} takes a {name}")


def _option(cmd: str, key: Any, fields: dict[str, tuple[type, bool]], where: str) -> str:
    if not isinstance(key, str):
        raise ValueError(f"{where}option names must be strings, got {key!r}")
    name = key.replace("-", "_")
    if name in _SWEEP_SET[cmd]:
        raise ValueError(f"{where}{key!r} is set by the sweep (each job gets its own folder)")
    if name not in fields:
        valid = sorted(k for k in fields if k not in _SWEEP_SET[cmd])
        close = difflib.get_close_matches(name, valid, n=3)
        hint = f"; did you mean {close}" if close else f"; {cmd} takes {valid}"
        raise ValueError(f"{where}{key!r} is not an option of mas-rukf {cmd}{hint}")
    return name


def check_config(cfg: Any, where: str = "config: ") -> None:
    """The sweep config schema: keys by name, types, option names and values per command."""
    if not isinstance(cfg, dict):
        raise ValueError(f"{where}must be an object with a list 'groups', got {type(cfg).__name__}")
    for k in cfg:
        if k not in _CONFIG_KEYS:
            raise _unknown(k, _CONFIG_KEYS, where)
    if "name" in cfg and (not isinstance(cfg["name"], str) or not _NAME.match(cfg["name"])):
        raise ValueError(
            f"{where}name={cfg['name']!r}: must be a folder name of letters, digits and _.=+- "
            "(not starting with '.'): the sweep writes <out>/<name>/"
        )
    if "description" in cfg and not isinstance(cfg["description"], str):
        raise ValueError(f"{where}description: must be a string")
    groups = cfg.get("groups")
    if not isinstance(groups, list) or not groups:
        raise ValueError(f"{where}needs a non-empty list 'groups'")
    for gi, g in enumerate(groups):
        at = f"{where}groups[{gi}]: "
        if not isinstance(g, dict):
            raise ValueError(
                f"{at}must be an object with 'command' (and 'grid', 'args'), got {type(g).__name__}"
            )
        for k in g:
            if k not in _GROUP_KEYS:
                raise _unknown(k, _GROUP_KEYS, at)
        cmd = g.get("command")
        if cmd not in _OUTPUT_FLAGS:
            raise ValueError(f"{where}groups[{gi}].command={cmd!r}: must be one of {sorted(_OUTPUT_FLAGS)}")
        fields = _command_fields(cmd)
        grid = g.get("grid", {})
        if not isinstance(grid, dict):
            raise ValueError(
                f"{where}groups[{gi}].grid: must map option names to non-empty lists, got "
                f"{type(grid).__name__}"
            )
        for k, vals in grid.items():
            name = _option(cmd, k, fields, f"{where}groups[{gi}].grid: ")
            if not isinstance(vals, list) or not vals:
                raise ValueError(
                    f"{where}groups[{gi}].grid.{k}: must be a non-empty list of values, got {vals!r}"
                )
            for v in vals:
                _check_value(cmd, name, v, fields, f"{where}groups[{gi}].grid.")
        args = g.get("args", {})
        if not isinstance(args, dict):
            raise ValueError(
                f"{where}groups[{gi}].args: must map option names to values (an object/table), got "
                f"{type(args).__name__}"
            )
        for k, v in args.items():
            name = _option(cmd, k, fields, f"{where}groups[{gi}].args: ")
            _check_value(cmd, name, v, fields, f"{where}groups[{gi}].args.")
        names = [str(k).replace("-", "_") for k in itertools.chain(grid, args)]
        dup = [k for k, n in Counter(names).items() if n > 1]
        if dup:
            raise ValueError(f"{where}groups[{gi}]: {dup} given twice (grid and args, or - and _ spellings)")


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


def count_jobs(cfg: dict[str, Any]) -> int:
    """How many jobs a (checked) config expands to, without expanding it."""
    return sum(math.prod(len(v) for v in g.get("grid", {}).values()) for g in cfg["groups"])


def expand(cfg: dict[str, Any], max_jobs: int = 10_000) -> list[Job]:
    """All jobs of a sweep config, in a stable order, with unique names (checked in linear time);
    more than ``max_jobs`` is refused before anything is expanded."""
    check_config(cfg)
    n = count_jobs(cfg)
    if n > max_jobs:
        per = [math.prod(len(v) for v in g.get("grid", {}).values()) for g in cfg["groups"]]
        raise ValueError(
            f"config: {n:,} jobs (per group: {per}), above --max-jobs {max_jobs:,}; "
            "raise --max-jobs to run them all"
        )
    jobs: list[Job] = []
    for g in cfg["groups"]:
        cmd = g["command"]
        grid = g.get("grid", {})
        base = g.get("args", {})
        keys = list(grid)
        for combo in itertools.product(*(grid[k] for k in keys)):
            point = dict(zip(keys, combo))
            name = "__".join([cmd, *(f"{_slug(k)}={_slug(v)}" for k, v in point.items())]) or cmd
            if len(name) > 200:
                raise ValueError(f"config: job name {name[:60]!r}... is longer than 200 characters")
            merged = {**base, **point}
            session: tuple[str, ...] = ()
            if cmd == "train":
                session = tuple(
                    _flags({k: v for k, v in merged.items() if str(k).replace("-", "_") in _TRAIN_SESSION})
                )
            jobs.append(Job(name=name, command=cmd, args=tuple(_flags(merged)), session_args=session))
    counts = Counter(j.name for j in jobs)
    dup = sorted(k for k, c in counts.items() if c > 1)
    if dup:
        raise ValueError(f"config: jobs with the same arguments appear twice: {dup[:3]}")
    return jobs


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
    from mas_rukf_env.train.job import child_main

    sys.exit(child_main(sys.argv[2:]))
