"""``mas-rukf train``: deep-RL (SB3 PPO, A2C, DQN, SAC; sb3-contrib RecurrentPPO) and tabular-Q
covariance tuners.

:func:`run_train` reads top to bottom: validate every argument and build the training env and
the model (nothing is written before all of it passed), create and lock the run folder
``runs/{scenario}__{algo}__{seed}__{YYYYmmdd-HHMMSS}`` and write ``config.json``, create the
model or restore it from the last verified checkpoint (``--resume``), learn with checkpoints and
held-out evaluations, save the final model. :func:`load_run` rebuilds a run's tuner from its
folder (``obs_history`` from its ``config.json``). The arguments are resolved and checked, and
read back from a run folder, by :mod:`~mas_rukf_env.train.learn.run_args`.

``docs/evaluation.md``, "Training", is the manual: the algorithms and action modes, the history
learners and their defaults, the run folder's files, the seeds, and what a resumed run repeats
bit for bit and what it does not.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import sys
from dataclasses import dataclass
from typing import Any

from mas_rukf_env.atomic import (
    FolderLock,
    atomic_save,
    atomic_write,
    check_writable_folder,
    refuse_links,
    remove_temp_files,
    sha256_file,
)

from .checkpoints import find_checkpoint, latest_checkpoint, load_vecnormalize
from .checkpoints import state_classes as state_classes
from .run_args import EVENT_OBS_HISTORY as EVENT_OBS_HISTORY
from .run_args import _check_run_memory, args_from_config, resolve_args, scenario_configs
from .run_args import default_obs_history as default_obs_history
from .run_folder import Run, StopFlag, config_digest, new_run_dir
from .sb3_loop import EnvChain, load_sb3_model, make_base_env, make_model, train_sb3
from .tabular_loop import train_tabular
from .train_base import (
    ALGOS,
    CHECKPOINT_FORMAT,
    EVAL_SEED_OFFSET,
    TRAIN_SEED_BASE,
    check_field_types,
    effective_overrides,
    parse_overrides,
    read_json,
    run_label,
)
from .train_base import ENV_ID as ENV_ID
from .train_base import RECURRENT_BATCH_SIZE as RECURRENT_BATCH_SIZE
from .train_base import SESSION_FIELDS as SESSION_FIELDS
from .train_base import TrainArgs as TrainArgs
from .train_base import check_args as check_args
from .train_base import train_seed as train_seed
from .tuner_source import TunerSource, policy_tuner, tabular_tuner

__all__ = [
    "ALGOS",
    "EVAL_SEED_OFFSET",
    "TRAIN_SEED_BASE",
    "TrainArgs",
    "TrainedRun",
    "atomic_save",
    "atomic_write",
    "check_args",
    "effective_overrides",
    "find_checkpoint",
    "latest_checkpoint",
    "load_run",
    "load_sb3_model",
    "parse_overrides",
    "policy_tuner",
    "run_train",
    "tabular_tuner",
]


# ---------------------------------------------------------------------------------------------
# entry point


def _warm_up(cfg: Any) -> None:
    """One step of a throw-away env, so that the kernel's first-call compilation (or cache load)
    is not counted as time inside the env."""
    import dataclasses as dc

    from mas_rukf_env.envs.parallel import MasRukfParallelEnv

    short = dc.replace(cfg, plant=dc.replace(cfg.plant, horizon=cfg.plant.dt * cfg.tuning.period))
    env = MasRukfParallelEnv(scenario=short)
    env.reset(seed=0)
    env.step(dict.fromkeys(env.possible_agents, 4))


def _ignored_options(given: TrainArgs, saved: TrainArgs) -> list[str]:
    """Options given with ``--resume`` that the run's config.json overrides (non-default values
    that differ from the saved ones)."""
    out = []
    for f in dataclasses.fields(TrainArgs):
        if f.name in SESSION_FIELDS:
            continue
        v = getattr(given, f.name)
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc,operator]
        if v != default and v != getattr(saved, f.name):
            out.append(f"--{f.name.replace('_', '-')} {v!r} (the run has {getattr(saved, f.name)!r})")
    return out


def _prepare_new(args: TrainArgs) -> tuple[TrainArgs, Any, Any, Any]:
    """Everything of a new run that can fail, before anything is written: the arguments, the
    configs, the memory estimate, the env and the model (SB3 validates its hyperparameters)."""
    args = resolve_args(args)
    check_writable_folder(args.runs_dir, "--runs-dir")  # before the minutes of compiling
    cfg_train, cfg_eval = scenario_configs(args)
    _check_run_memory(args, cfg_train)
    import torch

    torch.set_num_threads(max(1, args.torch_threads))
    _warm_up(cfg_train)
    prepared = None
    if args.algo != "tabular-q":
        chain = EnvChain(args, make_base_env(args, cfg_train), None)
        prepared = (chain, make_model(args, chain.top, None))
    return args, cfg_train, cfg_eval, prepared


def _clear_run(run_dir: str) -> None:
    """``--restart``: remove what a training session writes (config.json stays)."""
    import shutil

    for sub in ("checkpoints", "monitor", "tb"):
        shutil.rmtree(os.path.join(run_dir, sub), ignore_errors=True)
    for f in (
        "evaluations.npz",
        "evaluations.csv",
        "timing.json",
        "final.json",
        "final_model.zip",
        "final_vecnormalize.npz",
        "final_vecnormalize.pkl",
        "final_q_tables.npz",
    ):
        p = os.path.join(run_dir, f)
        if os.path.exists(p):
            os.unlink(p)


def _resume_hint(run_dir: str, timesteps: int | None) -> str:
    at = f" (last checkpoint: timestep {timesteps})" if timesteps is not None else ""
    return f"resume with: mas-rukf train --resume {run_dir}{at}"


def run_train(args: TrainArgs) -> dict[str, Any]:
    """Train (or resume) one run; returns ``run_dir``, ``timesteps``, ``timing``, ``label``.

    Ctrl-C or SIGTERM ends the run at the next rollout start (tabular-q: episode end) after a
    checkpoint, prints a ``resume with: ...`` line and raises ``SystemExit(130)`` (143 for
    SIGTERM)."""
    import torch

    if not isinstance(args, TrainArgs):
        raise ValueError(f"args: expected TrainArgs, got {type(args).__name__}")
    stop = StopFlag()
    lock: FolderLock | None = None
    run: Run | None = None
    resume_dir = args.resume
    try:
        if args.resume:
            check_field_types(args, "")
            run_dir = args.resume
            if not os.path.isdir(run_dir):
                raise ValueError(f"resume={run_dir!r}: no such run folder")
            if not os.path.exists(os.path.join(run_dir, "config.json")):
                raise ValueError(f"resume={run_dir!r}: not a run folder (no config.json)")
            refuse_links(run_dir, "run folder")
            lock = FolderLock(run_dir, ".lock", "run folder").acquire()
            saved = args_from_config(run_dir)
            ignored = _ignored_options(args, saved)
            if ignored:
                print(
                    f"warning: --resume takes the run's options from {os.path.join(run_dir, 'config.json')}; "
                    f"ignoring {', '.join(ignored)}",
                    file=sys.stderr,
                )
            new = dataclasses.replace(
                saved,
                progress_bar=args.progress_bar,
                torch_threads=args.torch_threads,
                verbose=args.verbose,
                max_env_memory_gb=args.max_env_memory_gb,
            )
            check_args(new, "")
            cfg_train, cfg_eval = scenario_configs(new, f"{run_dir}/config.json: ")
            _check_run_memory(new, cfg_train)
            removed = remove_temp_files(run_dir, own_only=False) + remove_temp_files(
                os.path.join(run_dir, "checkpoints"), own_only=False
            )
            if removed:
                print(f"removed temporary files of an interrupted session: {removed}", file=sys.stderr)
            if args.restart:
                _clear_run(run_dir)
                ckpt, notes = None, ["--restart: starting the run over (its checkpoints were deleted)"]
            else:
                ckpt, notes = find_checkpoint(run_dir)
                if ckpt is not None and ckpt.get("config_sha256") not in (None, config_digest(run_dir)):
                    raise ValueError(
                        f"{os.path.join(run_dir, 'config.json')} was edited after the checkpoint at "
                        f"timestep {ckpt['timesteps']} (its sha256 differs from the manifest's): restore "
                        "it, or train the run over with --restart"
                    )
                if ckpt is None and os.path.exists(os.path.join(run_dir, "final.json")):
                    raise ValueError(
                        f"{run_dir}: the run is complete (final.json) but has no checkpoint to continue "
                        "from; use --restart to train it again"
                    )
            for n in notes:
                print(f"warning: {n}", file=sys.stderr)
            print(
                f"resuming {run_dir} from "
                + ("scratch (no checkpoint)" if ckpt is None else f"timestep {ckpt['timesteps']}"),
                file=sys.stderr,
            )
            args = new
            torch.set_num_threads(max(1, args.torch_threads))
            _warm_up(cfg_train)
            prepared = None
            if ckpt is None and args.algo != "tabular-q":
                chain = EnvChain(args, make_base_env(args, cfg_train), None)
                prepared = (chain, make_model(args, chain.top, None))
            run = Run(run_dir, args, cfg_train, cfg_eval)
            run.open()
            if ckpt is None and os.path.exists(run.monitor_path):
                os.unlink(run.monitor_path)  # a resumed run without a checkpoint starts over
        else:
            if args.restart:
                raise ValueError("restart=True: only with --resume RUN_DIR")
            args, cfg_train, cfg_eval, prepared = _prepare_new(args)
            ckpt = None
            run_dir, lock = new_run_dir(args)
            run = Run(run_dir, args, cfg_train, cfg_eval)
            run.open()
            run.write_config()
        stop.install()
        try:
            if args.algo == "tabular-q":
                out = train_tabular(run, ckpt, stop)
            else:
                out = train_sb3(run, ckpt, prepared, stop)
        except KeyboardInterrupt:
            last = find_checkpoint(run.dir)[0] if os.path.isdir(run.ckpt_dir) else None
            print(
                f"\ninterrupted. {_resume_hint(run.dir, None if last is None else last['timesteps'])}",
                file=sys.stderr,
            )
            raise SystemExit(130) from None
        finally:
            stop.restore()
        if out.get("stopped"):
            print(
                f"{signal.Signals(stop.signum).name if stop.signum else 'stop'}: checkpoint written at "
                f"timestep {out['timesteps']}. {_resume_hint(run.dir, out['timesteps'])}",
                file=sys.stderr,
            )
            raise SystemExit(143 if stop.signum == signal.SIGTERM else 130)
    except OSError as e:  # a full disk, say: one line and how to continue (the checkpoints are whole)
        where = resume_dir or (run.dir if run is not None else None)
        err = OSError(e.errno, e.strerror or str(e), e.filename if e.filename is not None else where)
        if where is not None and os.path.exists(os.path.join(where, "config.json")):
            try:
                last = (
                    find_checkpoint(where)[0] if os.path.isdir(os.path.join(where, "checkpoints")) else None
                )
            except (OSError, ValueError):
                last = None
            # cli.main prints the notes after the error line
            err.__notes__ = [_resume_hint(where, None if last is None else last["timesteps"])]
        raise err from None
    except KeyboardInterrupt:  # Ctrl-C before training started
        where = resume_dir or (run.dir if run is not None else None)
        if where is not None and os.path.exists(os.path.join(where, "config.json")):
            print(f"\ninterrupted before training started. {_resume_hint(where, None)}", file=sys.stderr)
        else:
            print("\ninterrupted before anything was written", file=sys.stderr)
        raise SystemExit(130) from None
    finally:
        if lock is not None:
            lock.release()
    t = out["timing"]
    print(
        f"{out['label']}: {out['timesteps']} timesteps in {t['learn_s']:.1f} s "
        f"(env {100 * (t['env_share_of_learn'] or 0):.0f}% of the learning time, "
        f"{100 * (t['env_share_of_training'] or 0):.0f}% without evaluation and checkpoints); "
        f"run folder {run.dir}"
    )
    return out


# ---------------------------------------------------------------------------------------------
# loading trained runs (used by mas-rukf evaluate)


@dataclass
class TrainedRun(TunerSource):
    """A run folder, ready to evaluate: ``make_tuner()`` gives a fresh tuner per episode."""

    run_dir: str
    args: TrainArgs
    label: str
    complete: bool
    model_path: str
    norm_path: str | None = None
    _model: Any = None
    _norm: Any = None

    def _q_tables(self) -> str:
        return self.model_path

    def _load_policy(self) -> tuple[Any, Any]:
        cfg, _ = scenario_configs(self.args, f"{self.run_dir}: ")
        spaces = make_base_env(dataclasses.replace(self.args, num_envs=1), cfg)
        model = load_sb3_model(self.model_path, self.args, spaces, "cpu")
        model.env = None  # the model only predicts
        norm = None
        if self.norm_path is not None:
            norm = load_vecnormalize(self.norm_path)
            norm.training = False
        return model, norm


def run_status(run_dir: str) -> tuple[str, str]:
    """``("complete", "")``, or ``("incomplete" | "damaged" | "legacy", why)`` for a run folder
    (``final.json`` and the checksums of the final files; older runs: the final model exists)."""
    fin = os.path.join(run_dir, "final.json")
    try:
        args = args_from_config(run_dir)
    except ValueError as e:
        return "damaged", str(e)
    tab = args.algo == "tabular-q"
    model = os.path.join(run_dir, "final_q_tables.npz" if tab else "final_model.zip")
    if os.path.exists(fin):
        try:
            m = read_json(fin)
        except (OSError, ValueError) as e:
            return "damaged", f"{fin} is damaged ({type(e).__name__}: {e})"
        files = m.get("files") if isinstance(m, dict) else None
        sha = m.get("sha256") if isinstance(m, dict) else None
        if not isinstance(files, dict) or not isinstance(sha, dict) or not files:
            return "damaged", f"{fin} lists no files with checksums"
        if m.get("format") != CHECKPOINT_FORMAT:
            return "damaged", f"{fin} has format {m.get('format')!r}, not {CHECKPOINT_FORMAT}"
        cfg_sha = m.get("config_sha256")  # runs of earlier versions did not record it
        if cfg_sha is not None and cfg_sha != config_digest(run_dir):
            return (
                "damaged",
                f"{os.path.join(run_dir, 'config.json')} was edited after the run ended "
                "(its sha256 differs from final.json's)",
            )
        for fname in files.values():
            p = os.path.join(run_dir, str(fname))
            if os.path.basename(str(fname)) != fname or not os.path.isfile(p):
                return "damaged", f"{p} is missing"
            if sha.get(fname) != sha256_file(p):
                return "damaged", f"{p} is damaged (its sha256 differs from final.json)"
        return "complete", ""
    if not os.path.exists(model):
        return (
            "incomplete",
            f"no {os.path.basename(model)} (resume it with mas-rukf train --resume {run_dir})",
        )
    if not tab and os.path.exists(os.path.join(run_dir, "final_vecnormalize.pkl")):
        return "legacy", "final_vecnormalize.pkl is a pickle of an older mas-rukf (not loaded)"
    return "complete", ""


def load_run(run_dir: str) -> TrainedRun:
    """The final model of a run folder (or, for an unfinished run, its last verified checkpoint)."""
    args = args_from_config(run_dir)
    tab = args.algo == "tabular-q"
    final = os.path.join(run_dir, "final_q_tables.npz" if tab else "final_model.zip")
    norm = os.path.join(run_dir, "final_vecnormalize.npz")
    legacy = os.path.join(run_dir, "final_vecnormalize.pkl")
    if os.path.exists(final):
        status, why = run_status(run_dir)
        if status == "damaged":
            raise ValueError(f"{run_dir}: {why}")
        if not tab and args.normalize and not os.path.exists(norm):
            if os.path.exists(legacy):
                load_vecnormalize(legacy)  # raises: a pickle is not loaded
            raise ValueError(f"{run_dir}: no final_vecnormalize.npz (the run normalised its observations)")
        return TrainedRun(
            run_dir, args, run_label(args), True, final, norm if os.path.exists(norm) and not tab else None
        )
    ckpt = latest_checkpoint(run_dir)
    if ckpt is None:
        raise ValueError(f"{run_dir}: no final model and no checkpoint")
    files = ckpt["files"]
    d = os.path.join(run_dir, "checkpoints")
    model = os.path.join(d, files["q_tables" if tab else "model"])
    npath = os.path.join(d, files["vecnormalize"]) if "vecnormalize" in files else None
    return TrainedRun(run_dir, args, run_label(args), False, model, npath)
