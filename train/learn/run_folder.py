"""The run folder of ``mas-rukf train`` while a run writes it.

Creating and locking ``runs/{scenario}__{algo}__{seed}__{YYYYmmdd-HHMMSS}`` (:func:`new_run_dir`),
:class:`Run` (``config.json``, the evaluation history, checkpoints through the manifests of
:mod:`mas_rukf_env.train.learn.checkpoints`, ``final.json`` and ``timing.json``), the monitor CSV writers, the
progress bar and the Ctrl-C / SIGTERM stop flag shared by the SB3 and the tabular training loops.
"""

from __future__ import annotations

import copy
import dataclasses
import os
import re
import signal
import sys
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, BinaryIO

import numpy as np

from mas_rukf_env.atomic import (
    FolderLock,
    atomic_save,
    atomic_write,
    refuse_links,
    remove_temp_files,
    sha256_file,
)

from .train_base import (
    CHECKPOINT_FORMAT,
    EVAL_SEED_OFFSET,
    PENALTY_RMSE,
    effective_overrides,
    is_number,
    read_json,
    run_label,
    safe_name,
    write_json,
)

if TYPE_CHECKING:
    from .train_base import TrainArgs


# evaluations.csv: one row per held-out evaluation, means over its episodes (RMSE in m; a
# diverged episode counts PENALTY_RMSE; survival: the share of episodes that did not diverge)
EVAL_CSV_HEADER = "timesteps,episodes,rmse_m,survival,return"

# checkpoint files and their manifests (checkpoints.py verifies and loads them)
CKPT_FILE_RE = re.compile(r"^[a-z_]+_(\d+)\.(zip|pkl|npz)$")
MANIFEST_FILE_RE = re.compile(r"^manifest_(\d+)\.json$")


def make_manifest(
    timesteps: int, folder: str, files: dict[str, str], config_sha256: str | None = None
) -> dict[str, Any]:
    """The manifest of ``files`` (names in ``folder``): sha256 and size of each, and the sha256
    of the run's ``config.json`` (``config_sha256``) that the files were trained under."""
    sha, size = {}, {}
    for fname in files.values():
        p = os.path.join(folder, fname)
        sha[fname] = sha256_file(p)
        size[fname] = os.path.getsize(p)
    return {
        "format": CHECKPOINT_FORMAT,
        "timesteps": int(timesteps),
        "files": dict(files),
        "sha256": sha,
        "bytes": size,
        "time": time.time(),
        **({} if config_sha256 is None else {"config_sha256": config_sha256}),
    }


def new_run_dir(args: TrainArgs) -> tuple[str, FolderLock]:
    """Create and lock the run folder. ``--run-name``: exactly that folder (an empty one, or one
    that holds only a sweep's logs, is used; one that holds a run is refused). Otherwise
    ``scenario__algo__seed__time`` with ``-2``, ``-3``, ... when taken."""
    os.makedirs(args.runs_dir, exist_ok=True)
    if args.run_name:
        path = os.path.join(args.runs_dir, safe_name(args.run_name, "run_name"))
        if os.path.islink(path):
            raise ValueError(
                f"run_name={args.run_name!r}: {path} is a symbolic link (to {os.readlink(path)}); a run "
                f"is written only inside --runs-dir {args.runs_dir}: choose another --run-name"
            )
        if os.path.isdir(path):
            refuse_links(path, "run folder")
        elif os.path.lexists(path):
            raise ValueError(f"run_name={args.run_name!r}: {path} is a file, not a run folder")
        lock = FolderLock(path, ".lock", "run folder").acquire()
        if os.path.exists(os.path.join(path, "config.json")) or os.path.isdir(
            os.path.join(path, "checkpoints")
        ):
            lock.release()
            raise ValueError(
                f"run_name={args.run_name!r}: {path} already holds a run; continue it with "
                f"--resume {path}, or choose another --run-name"
            )
        return path, lock
    stamp = time.strftime("%Y%m%d-%H%M%S")
    name = safe_name(f"{args.scenario.replace('/', '_')}__{args.algo}__{args.seed}__{stamp}", "run name")
    k = 1
    while True:
        path = os.path.join(args.runs_dir, name if k == 1 else f"{name}-{k}")
        try:
            os.makedirs(path)
        except FileExistsError:
            k += 1
            continue
        return path, FolderLock(path, ".lock", "run folder").acquire()


def config_digest(run_dir: str) -> str | None:
    """The sha256 of the run's ``config.json`` (None while there is none): every checkpoint
    manifest and ``final.json`` record it, so that an edit of the config after training is seen."""
    p = os.path.join(run_dir, "config.json")
    return sha256_file(p) if os.path.isfile(p) else None


# ---------------------------------------------------------------------------------------------
# the run: folder, evaluation history, checkpoints, timing


def has_tensorboard() -> bool:
    """TensorBoard logs need the [tensorboard] extra; without it a run logs the rest and says so."""
    from mas_rukf_env._extras import missing

    if missing(["tensorboard"]):
        print("TensorBoard logs off: tensorboard is not installed (pip install 'mas-rukf-env[tensorboard]')")
        return False
    return True


class Run:
    """Everything a training session writes into its (locked) run folder."""

    def __init__(self, run_dir: str, args: TrainArgs, cfg_train: Any, cfg_eval: Any) -> None:
        self.dir = run_dir
        self.args = args
        self.overrides = effective_overrides(args)
        self.cfg_train = cfg_train
        self.cfg_eval = cfg_eval
        self.ckpt_dir = os.path.join(run_dir, "checkpoints")
        self.monitor_path = os.path.join(run_dir, "monitor", "train.monitor.csv")
        self.tb_dir = os.path.join(run_dir, "tb") if args.tensorboard and has_tensorboard() else None
        self.evals: dict[str, list] = {
            k: [] for k in ("timesteps", "results", "ep_lengths", "rmse", "survived")
        }
        self.next_eval = args.eval_freq
        self.last_ckpt = 0
        self.eval_s = 0.0
        self.ckpt_s = 0.0
        self.session_start = time.perf_counter()
        self.config_sha256: str | None = None  # of config.json, recorded in every manifest

    def open(self) -> None:
        os.makedirs(self.ckpt_dir, exist_ok=True)
        os.makedirs(os.path.dirname(self.monitor_path), exist_ok=True)
        self.config_sha256 = config_digest(self.dir)

    def write_config(self) -> None:
        import mas_rukf_env

        write_json(
            os.path.join(self.dir, "config.json"),
            {
                "args": dataclasses.asdict(self.args),
                "label": run_label(self.args),
                "env_kwargs": {"randomize": True, "split": "train", **self.overrides},
                "scenario_config": dataclasses.asdict(self.cfg_train),
                "created": time.strftime("%Y-%m-%d %H:%M:%S"),
                "versions": _versions(mas_rukf_env.__version__),
                "command": sys.argv,
            },
        )
        self.config_sha256 = config_digest(self.dir)

    # evaluation on held-out test-split episodes ---------------------------------------------
    def evaluate(self, make_tuner: Callable[[], Any], timesteps: int) -> dict[str, float]:
        from mas_rukf_env.policy_runner import run_policy

        t0 = time.perf_counter()
        rets, lens, rmses, surv = [], [], [], []
        H = self.cfg_eval.plant.horizon
        for k in range(self.args.eval_episodes):
            tuner = make_tuner()
            res = run_policy(
                self.cfg_eval,
                tuner,
                EVAL_SEED_OFFSET + k,
                action_mode=None,
                reward_mode=self.args.reward_mode,
            )
            rets.append(float(res.rewards.mean(axis=1).sum()) if res.rewards.size else 0.0)
            lens.append(int(res.cells.shape[0]))
            r = res.window_rms("rmse", 0.0, H)
            rmses.append(PENALTY_RMSE if res.diverged or not np.isfinite(r) else r)
            surv.append(float(not res.diverged))
        for key, v in (
            ("timesteps", timesteps),
            ("results", rets),
            ("ep_lengths", lens),
            ("rmse", rmses),
            ("survived", surv),
        ):
            self.evals[key].append(v)
        self.write_evaluations()
        self.eval_s += time.perf_counter() - t0
        return {
            "return": float(np.mean(rets)),
            "rmse": float(np.mean(rmses)),
            "survival": float(np.mean(surv)),
        }

    def write_evaluations(self) -> None:
        """``evaluations.npz`` (every episode of every evaluation) and ``evaluations.csv`` (one
        row per evaluation: the means that TensorBoard gets as ``eval/*``)."""
        arrays = {k: np.asarray(v) for k, v in self.evals.items()}

        def write(f: BinaryIO) -> None:
            np.savez(f, **arrays)  # type: ignore[arg-type]

        atomic_write(os.path.join(self.dir, "evaluations.npz"), write)
        rows = [EVAL_CSV_HEADER]
        for t, rets, rmses, surv in zip(
            self.evals["timesteps"], self.evals["results"], self.evals["rmse"], self.evals["survived"]
        ):
            rows.append(f"{int(t)},{len(rmses)},{np.mean(rmses):.6g},{np.mean(surv):.6g},{np.mean(rets):.6g}")
        data = ("\n".join(rows) + "\n").encode()

        def write_csv(f: BinaryIO) -> None:
            f.write(data)

        atomic_write(os.path.join(self.dir, "evaluations.csv"), write_csv)

    def eval_due(self, timesteps: int) -> bool:
        return self.args.eval_episodes > 0 and timesteps >= self.next_eval

    def advance_eval(self, timesteps: int) -> None:
        while self.next_eval <= timesteps:
            self.next_eval += self.args.eval_freq

    # checkpoints -----------------------------------------------------------------------------
    def ckpt_due(self, timesteps: int) -> bool:
        return timesteps > self.last_ckpt and timesteps - self.last_ckpt >= self.args.checkpoint_freq

    def save_checkpoint(self, timesteps: int, writers: dict[str, tuple[str, Callable[[str], None]]]) -> None:
        """Write each ``name -> (file name, saver(path))`` atomically, then the checkpoint's
        manifest (sha256 and size of every file), then ``latest.json`` (the same manifest), then
        drop checkpoints beyond ``keep_checkpoints``."""
        t0 = time.perf_counter()
        files = {}
        for name, (fname, saver) in writers.items():
            atomic_save(os.path.join(self.ckpt_dir, fname), saver)
            files[name] = fname
        m = make_manifest(timesteps, self.ckpt_dir, files, self.config_sha256)
        write_json(os.path.join(self.ckpt_dir, f"manifest_{int(timesteps)}.json"), m)
        write_json(os.path.join(self.ckpt_dir, "latest.json"), m)
        self.last_ckpt = timesteps
        self._prune()
        self.ckpt_s += time.perf_counter() - t0

    def _prune(self) -> None:
        """Keep the newest ``keep_checkpoints`` complete checkpoints; delete older ones and the
        files of checkpoints that never completed. Only this process's temporary files go."""
        d = self.ckpt_dir
        names = os.listdir(d)
        complete = sorted(int(m.group(1)) for f in names if (m := MANIFEST_FILE_RE.match(f)))
        keep = set(complete[-self.args.keep_checkpoints :])
        keep_files: set[str] = set()
        for t in keep:
            try:
                keep_files |= set(read_json(os.path.join(d, f"manifest_{t}.json"))["files"].values())
            except (OSError, ValueError, KeyError, TypeError, AttributeError):
                pass
        for f in names:
            m1, m2 = MANIFEST_FILE_RE.match(f), CKPT_FILE_RE.match(f)
            if m1 and int(m1.group(1)) not in keep:
                os.unlink(os.path.join(d, f))
            elif m2 and f not in keep_files and int(m2.group(1)) <= max(keep, default=-1):
                os.unlink(os.path.join(d, f))
        remove_temp_files(d, own_only=True)

    def eval_state(self) -> dict[str, Any]:
        return {"evals": copy.deepcopy(self.evals), "next_eval": self.next_eval}

    def restore_eval_state(self, st: dict[str, Any]) -> None:
        self.evals = copy.deepcopy(st["evals"])
        self.next_eval = st["next_eval"]
        self.write_evaluations()

    # timing ----------------------------------------------------------------------------------
    def write_timing(self, session: dict[str, Any]) -> dict[str, Any]:
        p = os.path.join(self.dir, "timing.json")
        sessions = []
        if os.path.exists(p):
            try:
                sessions = read_json(p).get("sessions", [])
                sessions = [
                    s
                    for s in sessions
                    if isinstance(s, dict)
                    and all(is_number(s.get(k)) for k in ("wall_s", "learn_s", "env_s", "eval_s", "ckpt_s"))
                ]
            except (OSError, ValueError, AttributeError):
                print(f"warning: {p} is damaged; its earlier sessions are dropped", file=sys.stderr)
                sessions = []
        sessions.append(session)
        tot = {
            k: float(sum(s[k] for s in sessions)) for k in ("wall_s", "learn_s", "env_s", "eval_s", "ckpt_s")
        }
        train_s = tot["learn_s"] - tot["eval_s"] - tot["ckpt_s"]
        summary = {
            "sessions": sessions,
            **tot,
            "env_share_of_learn": tot["env_s"] / tot["learn_s"] if tot["learn_s"] > 0 else float("nan"),
            "env_share_of_training": tot["env_s"] / train_s if train_s > 0 else float("nan"),
            "timesteps": session["timesteps"],
        }
        write_json(p, summary)
        return summary

    def write_final(self, timesteps: int, files: dict[str, str]) -> None:
        """``final.json``: the final files with their sha256 (written after them: the run is
        complete once it exists)."""
        write_json(
            os.path.join(self.dir, "final.json"),
            make_manifest(timesteps, self.dir, files, self.config_sha256),
        )


def _versions(pkg_version: str) -> dict[str, str]:
    import gymnasium
    import stable_baselines3
    import torch

    return {
        "mas_rukf_env": pkg_version,
        "stable_baselines3": stable_baselines3.__version__,
        "torch": torch.__version__,
        "gymnasium": gymnasium.__version__,
        "numpy": np.__version__,
        "python": sys.version.split()[0],
    }


def _truncate(path: str, size: int) -> None:
    if os.path.exists(path) and os.path.getsize(path) > size:
        with open(path, "r+b") as f:
            f.truncate(size)


def open_results_writer(path: str, append_at: int | None, env_id: str) -> Any:
    """SB3's monitor CSV writer: fresh (with header) or appending after ``append_at`` bytes
    (what a resumed run keeps of the file: the rows up to its checkpoint)."""
    from stable_baselines3.common.monitor import ResultsWriter

    if append_at is None or not os.path.exists(path):
        return ResultsWriter(path, header={"t_start": time.time(), "env_id": env_id})
    _truncate(path, append_at)
    return ResultsWriter(path, override_existing=False)


def writer_offset(writer: Any) -> int:
    writer.file_handler.flush()
    return int(os.fstat(writer.file_handler.fileno()).st_size)


def make_progress_bar(total: int, initial: int, desc: str, enabled: bool) -> Any:
    from tqdm import tqdm

    return tqdm(
        total=total,
        initial=initial,
        desc=desc,
        unit="step",
        unit_scale=True,
        mininterval=1.0,
        smoothing=0.05,
        disable=not enabled,
        dynamic_ncols=True,
    )


# ---------------------------------------------------------------------------------------------
# 4. learning: Ctrl-C / SIGTERM, callbacks


class StopRun(Exception):
    """Raised at a checkpoint boundary after a stop was asked for (Ctrl-C or SIGTERM)."""


class StopFlag:
    """SIGINT/SIGTERM handlers: the first signal asks the run to stop at the next checkpoint
    boundary (a checkpoint is written there); a second Ctrl-C stops at once."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._old: dict[int, Any] = {}

    def install(self) -> None:
        if threading.current_thread() is not threading.main_thread():
            return  # signals reach the main thread only
        for s in (signal.SIGINT, signal.SIGTERM):
            self._old[s] = signal.signal(s, self._handle)

    def restore(self) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)
        self._old = {}

    def _handle(self, signum: int, frame: Any) -> None:
        if self.signum is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.signum = signum
        print(
            f"\n{signal.Signals(signum).name}: stopping at the next rollout start to write a checkpoint "
            "(Ctrl-C again to stop at once)",
            file=sys.stderr,
            flush=True,
        )

    @property
    def asked(self) -> bool:
        return self.signum is not None
