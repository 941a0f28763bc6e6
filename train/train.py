"""``mas-rukf train``: deep-RL (SB3 PPO, A2C, DQN, SAC) and tabular-Q covariance tuners.

Reads top to bottom:

1. validate every argument (types, ranges, the scenario and its overrides, the SB3
   hyperparameters, the memory the environments need) and build the training environment and
   the model: **nothing is written before all of this passed**. Then create and lock the run
   folder ``runs/{scenario}__{algo}__{seed}__{YYYYmmdd-HHMMSS}`` (or ``--run-name``) and write
   ``config.json`` (the arguments and the resolved training scenario);
2. the training environment is the randomised *training* distribution
   (``randomize=True, split="train"``): parameter sharing (``--sharing shared``,
   :func:`mas_rukf_env.envs.sb3.make_sb3_env`, every (scenario, agent) pair a sub-env) or the
   centralised Gymnasium view (``--sharing centralised``, SB3's ``DummyVecEnv``), wrapped in a
   timer (the env's share of the wall time), ``VecMonitor`` (``monitor/*.monitor.csv``) and
   optionally ``VecNormalize``;
3. create the model, or restore model, env, normaliser, replay buffer and every RNG from the
   last verified checkpoint (``--resume RUN_DIR``);
4. learn with callbacks: a tqdm progress bar, atomic checkpoints, held-out evaluation on the
   *test* split (``evaluations.npz``); Ctrl-C (or SIGTERM) writes a checkpoint at the next
   rollout start and ends with a ``resume with: ...`` line;
5. save the final model, ``final.json`` (its checksums) and ``timing.json``.

``--algo tabular-q`` runs :class:`mas_rukf_env.agents.tabular_q.TabularQTuner` over whole training episodes
(its tables carry across episodes) through the same run-folder machinery. ``--wiring safe`` (the
default) trains every learner under the safe RUKF wiring (:data:`SAFE_WIRING`, what the
``default/*`` presets use; for ``paper/*`` it becomes part of the run's scenario overrides).

Run folder (no pickles: state is ``.npz`` + JSON, read by :func:`mas_rukf_env.atomic.load_state`,
which rebuilds only an explicit list of classes; SB3's model zip is SB3's own format, loaded
without unpickling its pickled entries, see :func:`load_sb3_model`)::

    .lock                     held (flock) by the process writing the folder; names its pid/host
    config.json               arguments + dataclasses.asdict(training scenario)
    tb/                       TensorBoard logs
    monitor/*.monitor.csv     episode returns and lengths (one row per agent with sharing)
    checkpoints/manifest_<t>.json   one per complete checkpoint: its files with sha256 and size
    checkpoints/latest.json   the manifest of the last complete checkpoint (written last)
    checkpoints/model_<t>.zip, vecnormalize_<t>.npz, replay_buffer_<t>.npz, state_<t>.npz
                              (tabular-q: q_tables_<t>.npz, state_<t>.npz)
    evaluations.npz           timesteps, results (returns), ep_lengths, rmse, survived
    final_model.zip, final_vecnormalize.npz (tabular-q: final_q_tables.npz), final.json
    timing.json               wall time, time inside the env, evaluation and checkpoint time

Seeds: training episodes use seeds ``TRAIN_SEED_BASE + 100000 * seed + k`` (the SB3 env's
scenario k, continued by each scenario's own seed sequence; tabular-q episode k); the held-out
evaluation during training uses ``EVAL_SEED_OFFSET + k``; ``mas-rukf evaluate`` uses its own
offset (20000). ``torch``, ``numpy`` and ``random`` are seeded by SB3 from ``--seed``.

Resuming (``--resume RUN_DIR``) continues from the newest checkpoint whose files match their
sha256 (a damaged one is skipped with a warning naming the file; a missing ``latest.json`` is
replaced by the newest manifest) with ``reset_num_timesteps=False`` and the remaining
timesteps. It never starts over while checkpoint files exist, unless ``--restart`` is given. A
checkpoint is taken at the start of a rollout (after the previous update) and holds the model
(with optimiser state), SB3's last observation and episode buffers, the whole training env
(every scenario's state and noise generators), the ``VecNormalize`` statistics, the replay
buffer, the ``VecMonitor`` episode accumulators, the evaluation history and the states of the
``numpy``, ``random``, ``torch`` and action-space generators. A resumed run therefore computes
the same parameters as an uninterrupted one (tested for every algorithm); what differs is listed
in ``docs/evaluation.md``.
"""

from __future__ import annotations

import copy
import dataclasses
import inspect
import json
import math
import os
import random
import re
import signal
import sys
import threading
import time
import typing
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, BinaryIO

import numpy as np

from mas_rukf_env.atomic import (
    FolderLock,
    atomic_save,
    atomic_write,
    load_state,
    remove_temp_files,
    save_state,
    sha256_file,
    strict_json,
)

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
    "run_train",
]

ALGOS = ("ppo", "a2c", "dqn", "sac", "tabular-q")
SHARINGS = ("shared", "centralised", "per-agent")
ENV_ID = "mas_rukf_env/CovarianceTuning-v0"
TRAIN_SEED_BASE = 2**30
EVAL_SEED_OFFSET = 10_000
PENALTY_RMSE = 10.0  # m: the RMSE a diverged evaluation episode counts with
CHECKPOINT_FORMAT = 2  # 2: npz/JSON state files and a sha256 manifest (1: pickles, refused)
MAX_SEED = 2**32 - 1  # numpy's legacy seeding, which SB3 uses, takes seeds below 2**32


@dataclass(frozen=True)
class TrainArgs:
    algo: str = field(default="ppo", metadata={"help": "ppo | a2c | dqn | sac | tabular-q"})
    scenario: str = field(default="default/uncertain-dynamics", metadata={"help": "scenario preset"})
    action_mode: str | None = field(
        default=None,
        metadata={
            "help": "move | cell | continuous | joint-cell (centralised only); "
            "None: move (continuous for sac, joint-cell for centralised dqn)"
        },
    )
    sharing: str = field(
        default="shared",
        metadata={
            "help": "shared: one policy over every (scenario, agent) pair (make_sb3_env); centralised: "
            "one policy sets every agent's covariances (Gymnasium env in a DummyVecEnv); tabular-q: "
            "shared (one table for all agents) or per-agent"
        },
    )
    reward_mode: str = field(
        default="energy", metadata={"help": "energy (default) | nll | innovation | nis | error (privileged)"}
    )
    wiring: str = field(
        default="safe",
        metadata={
            "help": "safe: the safe RUKF wiring (tuning mode safe, log-ratio reward, random-move probe; "
            "what default/* presets use) for every learner; scenario: the preset's own wiring"
        },
    )
    total_timesteps: int = field(
        default=300_000,
        metadata={
            "help": "training budget in SB3 timesteps: agent-decisions with shared/per-agent, "
            "whole-system decisions with centralised"
        },
    )
    seed: int = field(
        default=0, metadata={"help": "seed of the model, the learner and the training episodes (0..2**32-1)"}
    )
    num_envs: int = field(
        default=4, metadata={"help": "scenario copies stepped together (shared: num_envs * A sub-envs)"}
    )
    overrides: tuple[str, ...] = field(
        default=(),
        metadata={
            "help": "scenario overrides key=value (get_scenario keys, JSON values): plant__horizon=2.0"
        },
    )
    normalize: bool = field(default=True, metadata={"help": "VecNormalize the observations"})
    norm_reward: bool = field(default=False, metadata={"help": "VecNormalize the rewards too"})
    learning_rate: float | None = field(default=None, metadata={"help": "None: the algorithm's default"})
    gamma: float = field(default=0.9, metadata={"help": "discount factor (the tabular learner's is 0.9)"})
    n_steps: int | None = field(
        default=None, metadata={"help": "ppo/a2c rollout steps per sub-env (None: 256 ppo, 8 a2c)"}
    )
    batch_size: int | None = field(
        default=None, metadata={"help": "minibatch size (None: 512 ppo, 256 dqn/sac)"}
    )
    n_epochs: int | None = field(default=None, metadata={"help": "ppo epochs per update (None: 10)"})
    ent_coef: float | None = field(default=None, metadata={"help": "ppo/a2c entropy bonus (None: 0.0)"})
    net_arch: tuple[int, ...] = field(default=(64, 64), metadata={"help": "hidden layer sizes"})
    buffer_size: int = field(default=100_000, metadata={"help": "dqn/sac replay buffer size"})
    learning_starts: int | None = field(
        default=None, metadata={"help": "dqn/sac random steps before learning (None: 2000)"}
    )
    hyperparams: str = field(
        default="",
        metadata={"help": "extra SB3 constructor keyword arguments as a JSON object (checked by name)"},
    )
    eval_freq: int = field(
        default=100_000, metadata={"help": "held-out evaluation every this many timesteps"}
    )
    eval_episodes: int = field(default=3, metadata={"help": "test-split episodes per evaluation (0: none)"})
    checkpoint_freq: int = field(default=100_000, metadata={"help": "checkpoint every this many timesteps"})
    keep_checkpoints: int = field(
        default=2, metadata={"help": "complete checkpoints kept on disk (>= 1; 2 leaves one to fall back to)"}
    )
    runs_dir: str = field(default="runs", metadata={"help": "parent folder of the run folders"})
    run_name: str | None = field(
        default=None,
        metadata={
            "help": "run folder name (None: scenario__algo__seed__time); an existing folder that "
            "holds a run is refused (continue it with --resume)"
        },
    )
    resume: str | None = field(
        default=None,
        metadata={
            "help": "continue this run folder from its last verified checkpoint; its config.json fixes "
            "every option except --progress-bar, --torch-threads, --verbose, --max-env-memory-gb, "
            "--restart (others given are reported as ignored)"
        },
    )
    restart: bool = field(
        default=False,
        metadata={"help": "with --resume: start the run over in its folder, deleting its checkpoints"},
    )
    max_env_memory_gb: float | None = field(
        default=None,
        metadata={
            "help": "refuse settings whose environments and buffers need more memory than this (GiB; "
            "None: $MAS_RUKF_MAX_ENV_MEMORY_GB, else min(4, half the RAM))"
        },
    )
    tensorboard: bool = field(default=True, metadata={"help": "write TensorBoard logs"})
    progress_bar: bool = field(default=True, metadata={"help": "show a tqdm progress bar"})
    torch_threads: int = field(
        default=1, metadata={"help": "torch.set_num_threads (1 is fastest on 2 cores)"}
    )
    device: str = field(default="cpu", metadata={"help": "torch device"})
    verbose: int = field(default=0, metadata={"help": "SB3 verbosity (0, 1, 2)"})


# options a resumed run takes from the command line; every other one comes from config.json
SESSION_FIELDS = ("resume", "restart", "progress_bar", "torch_threads", "verbose", "max_env_memory_gb")


# ---------------------------------------------------------------------------------------------
# 1. arguments


def parse_overrides(items: tuple[str, ...] | list[str]) -> dict[str, Any]:
    """``("plant__horizon=2.0", ...)`` -> ``{"plant__horizon": 2.0}`` (values parsed as JSON)."""
    out: dict[str, Any] = {}
    for item in items:
        if not isinstance(item, str) or "=" not in item:
            raise ValueError(f"overrides: {item!r}: expected key=value")
        k, v = item.split("=", 1)
        if not k.strip():
            raise ValueError(f"overrides: {item!r}: empty key")
        try:
            out[k.strip()] = json.loads(v)
        except json.JSONDecodeError:
            out[k.strip()] = v
    return out


SAFE_WIRING = {"tuning__mode": "safe", "tuning__reward": "log-ratio", "tuning__probe": "random-move"}


def effective_overrides(args: TrainArgs) -> dict[str, Any]:
    """The scenario overrides a run trains and is evaluated under: ``--overrides`` plus, with
    ``wiring="safe"``, the safe wiring where the preset differs from it (none for default/*)."""
    from mas_rukf_env.scenarios import get_scenario

    ov = parse_overrides(args.overrides)
    if args.wiring == "safe":
        tuning = get_scenario(args.scenario).tuning
        for k, v in SAFE_WIRING.items():
            if k not in ov and getattr(tuning, k.split("__", 1)[1]) != v:
                ov[k] = v
    return ov


def _type_ok(v: Any, tp: Any) -> tuple[bool, str]:
    """Whether ``v`` fits the annotation ``tp`` (the field types TrainArgs uses), and its name."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, __import__("types").UnionType):
        oks = [_type_ok(v, a) for a in args]
        return any(ok for ok, _ in oks), " or ".join(n for _, n in oks)
    if tp is type(None):
        return v is None, "None"
    if origin in (tuple, list):
        el = args[0]
        ok = isinstance(v, tuple | list) and all(_type_ok(x, el)[0] for x in v)
        return ok, f"a list of {_type_ok(0, el)[1]}"
    if tp is bool:
        return isinstance(v, bool), "a bool"
    if tp is int:
        return isinstance(v, int) and not isinstance(v, bool), "an integer"
    if tp is float:
        ok = isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
        return ok, "a finite number"
    if tp is str:
        return isinstance(v, str), "a string"
    return True, str(tp)  # pragma: no cover


def _check_types(args: TrainArgs, where: str) -> None:
    hints = typing.get_type_hints(TrainArgs)
    for f in dataclasses.fields(TrainArgs):
        v = getattr(args, f.name)
        ok, want = _type_ok(v, hints[f.name])
        if not ok:
            raise ValueError(f"{where}{f.name}={v!r}: must be {want}, got {type(v).__name__}")


# SB3 constructor arguments mas-rukf sets itself (refused in --hyperparams)
_RESERVED_HP = {"policy", "env", "seed", "device", "verbose", "tensorboard_log", "_init_setup_model"}
# value rules of the SB3 hyperparameters: (kind, bound)
_HP_RULES: dict[str, tuple[str, float]] = {
    **dict.fromkeys(
        ("n_steps", "batch_size", "n_epochs", "buffer_size", "target_update_interval"), ("int", 1)
    ),
    **dict.fromkeys(("stats_window_size",), ("int", 1)),
    **dict.fromkeys(("learning_starts",), ("int", 0)),
    **dict.fromkeys(("gradient_steps", "sde_sample_freq"), ("int", -1)),
    **dict.fromkeys(
        (
            "gamma",
            "gae_lambda",
            "tau",
            "exploration_fraction",
            "exploration_initial_eps",
            "exploration_final_eps",
        ),
        ("unit", 0),
    ),
    **dict.fromkeys(("learning_rate", "clip_range", "max_grad_norm", "rms_prop_eps"), ("pos", 0)),
    **dict.fromkeys(("vf_coef",), ("nonneg", 0)),
    **dict.fromkeys(("target_kl", "clip_range_vf"), ("pos-or-none", 0)),
    **dict.fromkeys(
        (
            "normalize_advantage",
            "use_rms_prop",
            "use_sde",
            "use_sde_at_warmup",
            "optimize_memory_usage",
            "sde_sample_freq_bool",
        ),
        ("bool", 0),
    ),
    **dict.fromkeys(("policy_kwargs", "replay_buffer_kwargs", "rollout_buffer_kwargs"), ("dict", 0)),
}


def _number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _check_hyperparams(algo: str, hp: dict[str, Any], where: str) -> None:
    """Every key an argument of the algorithm's constructor, with a value of the right kind."""
    import difflib

    cls = _algo_cls(algo)
    params = set(inspect.signature(cls.__init__).parameters) - {"self", "args", "kwargs"}
    for k, v in hp.items():
        if k in _RESERVED_HP:
            raise ValueError(f"{where}hyperparams: {k!r} is set by mas-rukf train (use its own option)")
        if k not in params:
            close = difflib.get_close_matches(k, sorted(params - _RESERVED_HP), n=3)
            hint = f"; did you mean {close}" if close else f"; {algo} takes {sorted(params - _RESERVED_HP)}"
            raise ValueError(f"{where}hyperparams: {k!r} is not an argument of SB3 {cls.__name__}{hint}")
        kind, bound = _HP_RULES.get(k, ("any", 0))
        bad = False
        if kind == "int":
            bad = not (isinstance(v, int) and not isinstance(v, bool) and v >= bound)
            if k == "gradient_steps" and v == 0:
                bad = True
        elif kind == "unit":
            bad = not (_number(v) and 0.0 <= v <= 1.0)
        elif kind == "pos":
            bad = not (_number(v) and v > 0)
        elif kind == "nonneg":
            bad = not (_number(v) and v >= 0)
        elif kind == "pos-or-none":
            bad = v is not None and not (_number(v) and v > 0)
        elif kind == "bool":
            bad = not isinstance(v, bool)
        elif kind == "dict":
            bad = not isinstance(v, dict)
        elif k == "ent_coef":
            bad = not (
                (_number(v) and v >= 0) or (algo == "sac" and isinstance(v, str) and v.startswith("auto"))
            )
        elif k == "train_freq":
            ok_int = isinstance(v, int) and not isinstance(v, bool) and v >= 1
            ok_pair = (
                isinstance(v, list)
                and len(v) == 2
                and isinstance(v[0], int)
                and not isinstance(v[0], bool)
                and v[0] >= 1
                and v[1] in ("step", "episode")
            )
            bad = not (ok_int or ok_pair)
        if bad:
            rule = {
                "int": f"an integer >= {bound:g}" + (" (not 0)" if k == "gradient_steps" else ""),
                "unit": "a number in [0, 1]",
                "pos": "a number > 0",
                "nonneg": "a number >= 0",
                "pos-or-none": "null or a number > 0",
                "bool": "true or false",
                "dict": "a JSON object",
            }.get(kind, "a valid value (see the SB3 documentation)")
            raise ValueError(f"{where}hyperparams: {k}={v!r}: must be {rule}")


def check_args(args: TrainArgs, where: str = "") -> None:
    """Every argument's type and range, before anything is built or written (``where`` prefixes
    the message, e.g. the config.json it came from). Raises ``ValueError`` naming the argument."""
    _check_types(args, where)
    if args.algo not in ALGOS:
        raise ValueError(f"{where}algo={args.algo!r}: must be one of {list(ALGOS)}")
    if args.sharing not in SHARINGS:
        raise ValueError(f"{where}sharing={args.sharing!r}: must be one of {list(SHARINGS)}")
    from mas_rukf_env.envs.base import REWARD_MODES

    if args.reward_mode not in REWARD_MODES:
        raise ValueError(f"{where}reward_mode={args.reward_mode!r}: must be one of {list(REWARD_MODES)}")
    if args.wiring not in ("safe", "scenario"):
        raise ValueError(f"{where}wiring={args.wiring!r}: must be 'safe' or 'scenario'")
    for name in (
        "total_timesteps",
        "num_envs",
        "eval_freq",
        "checkpoint_freq",
        "keep_checkpoints",
        "buffer_size",
    ):
        if getattr(args, name) < 1:
            raise ValueError(f"{where}{name}={getattr(args, name)!r}: must be >= 1")
    for name in ("n_steps", "batch_size", "n_epochs"):
        v = getattr(args, name)
        if v is not None and v < 1:
            raise ValueError(f"{where}{name}={v!r}: must be >= 1 (or None for the default)")
    if args.learning_starts is not None and args.learning_starts < 0:
        raise ValueError(f"{where}learning_starts={args.learning_starts!r}: must be >= 0 (or None)")
    if args.eval_episodes < 0:
        raise ValueError(f"{where}eval_episodes={args.eval_episodes!r}: must be >= 0")
    if not 0 <= args.seed <= MAX_SEED:
        raise ValueError(f"{where}seed={args.seed!r}: must lie in [0, 2**32 - 1]")
    if not 0.0 <= args.gamma <= 1.0:
        raise ValueError(f"{where}gamma={args.gamma!r}: must lie in [0, 1]")
    if args.learning_rate is not None and not args.learning_rate > 0:
        raise ValueError(f"{where}learning_rate={args.learning_rate!r}: must be > 0 (or None)")
    if args.ent_coef is not None and args.ent_coef < 0:
        raise ValueError(f"{where}ent_coef={args.ent_coef!r}: must be >= 0 (or None)")
    if any(n < 1 for n in args.net_arch):
        raise ValueError(f"{where}net_arch={list(args.net_arch)!r}: every layer needs >= 1 unit")
    if not 1 <= args.torch_threads <= 4096:
        raise ValueError(f"{where}torch_threads={args.torch_threads!r}: must lie in [1, 4096]")
    if args.verbose not in (0, 1, 2):
        raise ValueError(f"{where}verbose={args.verbose!r}: must be 0, 1 or 2")
    if args.max_env_memory_gb is not None and not args.max_env_memory_gb > 0:
        raise ValueError(f"{where}max_env_memory_gb={args.max_env_memory_gb!r}: must be > 0 (or None)")
    if not args.runs_dir:
        raise ValueError(f"{where}runs_dir={args.runs_dir!r}: must not be empty")
    if args.run_name is not None:
        _safe_name(args.run_name, f"{where}run_name")
    try:
        import torch

        torch.device(args.device)
    except (RuntimeError, ValueError) as e:
        raise ValueError(f"{where}device={args.device!r}: not a torch device ({e})") from None
    parse_overrides(args.overrides)
    if args.hyperparams:
        try:
            hp = json.loads(args.hyperparams)
        except json.JSONDecodeError as e:
            raise ValueError(f"{where}hyperparams={args.hyperparams!r}: not JSON ({e})") from None
        if not isinstance(hp, dict):
            raise ValueError(f"{where}hyperparams={args.hyperparams!r}: must be a JSON object")
        if args.algo == "tabular-q" and hp:
            raise ValueError(f"{where}hyperparams: tabular-q takes no SB3 hyperparameters")
        if args.algo != "tabular-q":
            _check_hyperparams(args.algo, hp, where)


def _safe_name(name: str, what: str) -> str:
    """A run-folder name: one path component, sanitised the way folder names are."""
    clean = re.sub(r"[^A-Za-z0-9_.+=-]", "_", name)
    if not clean or clean in (".", "..") or clean.startswith(".") or len(clean) > 200:
        raise ValueError(
            f"{what}={name!r}: must be a folder name (not empty, '.', '..' or hidden; <= 200 chars)"
        )
    return clean


def resolve_args(args: TrainArgs, where: str = "") -> TrainArgs:
    """Validate ``args`` and fill the per-algorithm defaults (a new, frozen ``TrainArgs``)."""
    check_args(args, where)
    central = args.sharing == "centralised"
    mode = args.action_mode
    if args.algo == "tabular-q":
        mode = mode or "move"
        if args.sharing == "centralised":
            raise ValueError(f"{where}sharing='centralised': tabular-q needs shared or per-agent")
        if mode != "move":
            raise ValueError(f"{where}action_mode={mode!r}: tabular-q moves on the grid (action_mode='move')")
    else:
        if args.sharing == "per-agent":
            raise ValueError(
                f"{where}sharing='per-agent' is for tabular-q; {args.algo} takes shared or centralised"
            )
        if args.algo == "sac":
            mode = mode or "continuous"
        elif args.algo == "dqn":
            mode = mode or ("joint-cell" if central else "move")
        else:
            mode = mode or "move"
        allowed = {
            ("ppo", False): ("move", "cell", "continuous"),
            ("a2c", False): ("move", "cell", "continuous"),
            ("ppo", True): ("move", "cell", "joint-cell", "continuous"),
            ("a2c", True): ("move", "cell", "joint-cell", "continuous"),
            ("dqn", False): ("move", "cell"),
            ("dqn", True): ("joint-cell",),
            ("sac", False): ("continuous",),
            ("sac", True): ("continuous",),
        }[(args.algo, central)]
        if mode not in allowed:
            raise ValueError(
                f"{where}action_mode={mode!r}: {args.algo} with sharing={args.sharing!r} takes {list(allowed)}"
            )
    defaults: dict[str, Any] = {
        "ppo": {"learning_rate": 3e-4, "n_steps": 512 if central else 256, "batch_size": 512, "n_epochs": 10},
        "a2c": {"learning_rate": 7e-4, "n_steps": 32 if central else 8},
        "dqn": {"learning_rate": 5e-4, "batch_size": 256, "learning_starts": 2000},
        "sac": {"learning_rate": 3e-4, "batch_size": 256, "learning_starts": 2000},
        "tabular-q": {},
    }[args.algo]
    fill = {k: v for k, v in defaults.items() if getattr(args, k) is None}
    if args.algo in ("ppo", "a2c") and args.ent_coef is None:
        fill["ent_coef"] = 0.0
    return dataclasses.replace(args, action_mode=mode, resume=None, restart=False, **fill)


def _scenario_configs(args: TrainArgs, where: str = "") -> tuple[Any, Any]:
    """The training and held-out configs; ``ValueError`` naming the scenario or override."""
    from mas_rukf_env.envs.base import make_config

    try:
        ov = effective_overrides(args)
        return make_config(args.scenario, True, "train", **ov), make_config(args.scenario, True, "test", **ov)
    except KeyError as e:
        raise ValueError(f"{where}scenario={args.scenario!r}: {e.args[0] if e.args else e}") from None
    except ValueError as e:
        raise ValueError(
            f"{where}scenario={args.scenario!r} with overrides {list(args.overrides)}: {e}"
        ) from None


def _check_run_memory(args: TrainArgs, cfg: Any, where: str = "") -> None:
    """The environments' and SB3 buffers' estimated memory against the limit."""
    from mas_rukf_env.envs.base import OBS_DIM
    from mas_rukf_env.envs.vector import check_memory, estimate_memory

    A = cfg.n_agents
    need = estimate_memory(cfg, args.num_envs)
    if args.sharing == "centralised":
        need = int(need * 1.5)  # num_envs separate Gymnasium envs, each with its own objects
    n_sub = args.num_envs * (1 if args.sharing == "centralised" else A)
    obs = OBS_DIM * (A if args.sharing == "centralised" else 1)
    act = 2 * A if args.sharing == "centralised" else 2
    if args.algo in ("dqn", "sac"):
        need += args.buffer_size * (2 * 4 * obs + 8 * act + 3 * 4)
    elif args.algo in ("ppo", "a2c") and args.n_steps is not None:
        need += args.n_steps * n_sub * 4 * (obs + act + 6)
    what = f"num_envs={args.num_envs}" + (
        f", buffer_size={args.buffer_size}"
        if args.algo in ("dqn", "sac")
        else f", n_steps={args.n_steps}"
        if args.algo in ("ppo", "a2c")
        else ""
    )
    check_memory(
        f"{where}{what}",
        need,
        args.max_env_memory_gb,
        "--max-env-memory-gb",
    )


def run_label(args: TrainArgs) -> str:
    """The tuner's name in evaluations: ``ppo-shared``, ``ppo-centralised``, ``tabular-q``, ..."""
    if args.algo == "tabular-q":
        name = "tabular-q" if args.sharing == "shared" else "tabular-q-per-agent"
    else:
        name = f"{args.algo}-{args.sharing}"
    return name if args.reward_mode == "energy" else f"{name} (reward={args.reward_mode})"


def train_seed(seed: int) -> int:
    return TRAIN_SEED_BASE + 100_000 * int(seed)


def _new_run_dir(args: TrainArgs) -> tuple[str, FolderLock]:
    """Create and lock the run folder. ``--run-name``: exactly that folder (an empty one, or one
    that holds only a sweep's logs, is used; one that holds a run is refused). Otherwise
    ``scenario__algo__seed__time`` with ``-2``, ``-3``, ... when taken."""
    os.makedirs(args.runs_dir, exist_ok=True)
    if args.run_name:
        path = os.path.join(args.runs_dir, _safe_name(args.run_name, "run_name"))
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
    name = _safe_name(f"{args.scenario.replace('/', '_')}__{args.algo}__{args.seed}__{stamp}", "run name")
    k = 1
    while True:
        path = os.path.join(args.runs_dir, name if k == 1 else f"{name}-{k}")
        try:
            os.makedirs(path)
        except FileExistsError:
            k += 1
            continue
        return path, FolderLock(path, ".lock", "run folder").acquire()


# ---------------------------------------------------------------------------------------------
# files


def _write_json(path: str, obj: Any) -> None:
    data = strict_json(obj, default=_json_default).encode()

    def write(f: BinaryIO) -> None:
        f.write(data)

    atomic_write(path, write)


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def _read_json(path: str) -> Any:
    with open(path, encoding="utf-8") as f:
        return json.load(f)


# ---------------------------------------------------------------------------------------------
# checkpoints: manifests with checksums, verification, fallback

_CKPT_FILE = re.compile(r"^[a-z_]+_(\d+)\.(zip|pkl|npz)$")
_MANIFEST = re.compile(r"^manifest_(\d+)\.json$")


def _manifest(timesteps: int, folder: str, files: dict[str, str]) -> dict[str, Any]:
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
    }


def _verify(folder: str, m: Any, src: str) -> str | None:
    """Why the checkpoint manifest ``m`` (read from ``src``) cannot be used, or ``None``."""
    if not isinstance(m, dict):
        return f"{src} is not a JSON object"
    if m.get("format") != CHECKPOINT_FORMAT or not isinstance(m.get("sha256"), dict):
        return f"{src} is a checkpoint of format {m.get('format', 1)!r} (pickled state, no checksums)"
    t, files, sha = m.get("timesteps"), m.get("files"), m["sha256"]
    if not isinstance(t, int) or isinstance(t, bool) or t < 0 or not isinstance(files, dict) or not files:
        return f"{src}: bad 'timesteps' or 'files'"
    for fname in files.values():
        if not isinstance(fname, str) or not _CKPT_FILE.match(fname) or fname.endswith(".pkl"):
            return f"{src}: bad file name {fname!r}"
        p = os.path.join(folder, fname)
        if not os.path.isfile(p):
            return f"{p} is missing"
        if m.get("bytes", {}).get(fname) not in (None, os.path.getsize(p)):
            return f"{p} has {os.path.getsize(p)} bytes, the manifest says {m['bytes'][fname]} (truncated?)"
        if sha.get(fname) != sha256_file(p):
            return f"{p} is damaged (its sha256 differs from the manifest's)"
    return None


def find_checkpoint(run_dir: str) -> tuple[dict[str, Any] | None, list[str]]:
    """The newest complete, verified checkpoint of ``run_dir`` (its manifest) and warnings about
    the newer ones that were skipped (each names the file). ``(None, [])`` when the folder holds
    no checkpoint files at all; ``ValueError`` when it holds some but none is usable (never a
    silent restart: the caller decides, e.g. ``--restart``)."""
    d = os.path.join(run_dir, "checkpoints")
    names = os.listdir(d) if os.path.isdir(d) else []
    cands: dict[int, tuple[dict[str, Any], str]] = {}
    notes: list[str] = []
    legacy: list[str] = []
    latest = os.path.join(d, "latest.json")
    for f in ["latest.json", *sorted(f for f in names if _MANIFEST.match(f))]:
        p = os.path.join(d, f)
        if not os.path.exists(p):
            continue
        try:
            m = _read_json(p)
        except (OSError, ValueError) as e:
            notes.append(f"{p} is damaged ({type(e).__name__}: {e})")
            continue
        if isinstance(m, dict) and m.get("format") != CHECKPOINT_FORMAT:
            legacy.append(p)
            continue
        t = m.get("timesteps") if isinstance(m, dict) else None
        if isinstance(t, int) and not isinstance(t, bool) and t not in cands:
            cands[t] = (m, p)
        elif not isinstance(t, int):
            notes.append(f"{p}: no valid 'timesteps'")
    data_files = [f for f in names if _CKPT_FILE.match(f)]
    if not cands:
        if legacy or any(f.endswith(".pkl") for f in data_files):
            raise ValueError(
                f"{legacy[0] if legacy else d}: a checkpoint written by an older mas-rukf (pickled "
                "state, no checksums). It is not loaded, because unpickling a file can run code; "
                "start the run over with --restart (deletes its checkpoints)"
            )
        steps = {int(m.group(1)) for f in data_files if (m := _CKPT_FILE.match(f))}
        no_state = not any(f.startswith("state_") for f in data_files)
        if not notes and len(steps) == 1 and no_state and not os.path.exists(latest):
            # state_<t> is written last, the manifest after it: files of one timestep without a
            # state file are the first checkpoint, interrupted before it was complete; they hold
            # nothing a run could resume from
            return None, [
                f"{d}: {sorted(data_files)} are an interrupted first checkpoint (no state file, no "
                "manifest); starting the run over"
            ]
        if data_files or notes:
            raise ValueError(
                f"{d}: holds checkpoint files {sorted(data_files)[:4]} but no complete checkpoint "
                f"({'; '.join(notes) or 'no manifest'}). Not starting over: that would discard them; "
                "use --restart to start the run over"
            )
        return None, []
    if not os.path.exists(latest):
        notes.append(f"{latest} is missing")
    bad: list[str] = []
    for t in sorted(cands, reverse=True):
        m, src = cands[t]
        why = _verify(d, m, src)
        if why is None:
            if bad or notes:
                newest = max(cands)
                lost = f" ({newest - t} timesteps are redone)" if newest > t else ""
                notes = [*notes, *bad]
                notes.append(f"resuming from the checkpoint at timestep {t} ({src}){lost}")
            return m, notes
        bad.append(f"checkpoint at timestep {t}: {why}")
    raise ValueError(
        f"{d}: no intact checkpoint ({'; '.join(notes + bad)}). Not starting over: that would "
        "discard them; use --restart to start the run over"
    )


def latest_checkpoint(run_dir: str) -> dict[str, Any] | None:
    """The newest verified checkpoint's manifest (``timesteps``, ``files``, ``sha256``) or ``None``."""
    return find_checkpoint(run_dir)[0]


def _checkpoint_files(run_dir: str) -> list[str]:
    d = os.path.join(run_dir, "checkpoints")
    if not os.path.isdir(d):
        return []
    return [f for f in os.listdir(d) if _CKPT_FILE.match(f) or _MANIFEST.match(f) or f == "latest.json"]


# ---------------------------------------------------------------------------------------------
# the run: folder, evaluation history, checkpoints, timing


def _has_tensorboard() -> bool:
    """TensorBoard logs need the [tensorboard] extra; without it a run logs the rest and says so."""
    from mas_rukf_env._extras import missing

    if missing(["tensorboard"]):
        print("TensorBoard logs off: tensorboard is not installed (pip install 'mas-rukf-env[tensorboard]')")
        return False
    return True


class _Run:
    """Everything a training session writes into its (locked) run folder."""

    def __init__(self, run_dir: str, args: TrainArgs, cfg_train: Any, cfg_eval: Any) -> None:
        self.dir = run_dir
        self.args = args
        self.overrides = effective_overrides(args)
        self.cfg_train = cfg_train
        self.cfg_eval = cfg_eval
        self.ckpt_dir = os.path.join(run_dir, "checkpoints")
        self.monitor_path = os.path.join(run_dir, "monitor", "train.monitor.csv")
        self.tb_dir = os.path.join(run_dir, "tb") if args.tensorboard and _has_tensorboard() else None
        self.evals: dict[str, list] = {
            k: [] for k in ("timesteps", "results", "ep_lengths", "rmse", "survived")
        }
        self.next_eval = args.eval_freq
        self.last_ckpt = 0
        self.eval_s = 0.0
        self.ckpt_s = 0.0
        self.session_start = time.perf_counter()

    def open(self) -> None:
        os.makedirs(self.ckpt_dir, exist_ok=True)
        os.makedirs(os.path.dirname(self.monitor_path), exist_ok=True)

    def write_config(self) -> None:
        import mas_rukf_env

        _write_json(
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
        arrays = {k: np.asarray(v) for k, v in self.evals.items()}

        def write(f: BinaryIO) -> None:
            np.savez(f, **arrays)  # type: ignore[arg-type]

        atomic_write(os.path.join(self.dir, "evaluations.npz"), write)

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
        m = _manifest(timesteps, self.ckpt_dir, files)
        _write_json(os.path.join(self.ckpt_dir, f"manifest_{int(timesteps)}.json"), m)
        _write_json(os.path.join(self.ckpt_dir, "latest.json"), m)
        self.last_ckpt = timesteps
        self._prune()
        self.ckpt_s += time.perf_counter() - t0

    def _prune(self) -> None:
        """Keep the newest ``keep_checkpoints`` complete checkpoints; delete older ones and the
        files of checkpoints that never completed. Only this process's temporary files go."""
        d = self.ckpt_dir
        names = os.listdir(d)
        complete = sorted(int(m.group(1)) for f in names if (m := _MANIFEST.match(f)))
        keep = set(complete[-self.args.keep_checkpoints :])
        keep_files: set[str] = set()
        for t in keep:
            try:
                keep_files |= set(_read_json(os.path.join(d, f"manifest_{t}.json"))["files"].values())
            except (OSError, ValueError, KeyError, TypeError, AttributeError):
                pass
        for f in names:
            m1, m2 = _MANIFEST.match(f), _CKPT_FILE.match(f)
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
                sessions = _read_json(p).get("sessions", [])
                sessions = [
                    s
                    for s in sessions
                    if isinstance(s, dict)
                    and all(_number(s.get(k)) for k in ("wall_s", "learn_s", "env_s", "eval_s", "ckpt_s"))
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
        _write_json(p, summary)
        return summary

    def write_final(self, timesteps: int, files: dict[str, str]) -> None:
        """``final.json``: the final files with their sha256 (written after them: the run is
        complete once it exists)."""
        _write_json(os.path.join(self.dir, "final.json"), _manifest(timesteps, self.dir, files))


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


def _results_writer(path: str, append_at: int | None, env_id: str) -> Any:
    """SB3's monitor CSV writer: fresh (with header) or appending after ``append_at`` bytes
    (what a resumed run keeps of the file: the rows up to its checkpoint)."""
    from stable_baselines3.common.monitor import ResultsWriter

    if append_at is None or not os.path.exists(path):
        return ResultsWriter(path, header={"t_start": time.time(), "env_id": env_id})
    _truncate(path, append_at)
    return ResultsWriter(path, override_existing=False)


def _writer_offset(writer: Any) -> int:
    writer.file_handler.flush()
    return int(os.fstat(writer.file_handler.fileno()).st_size)


def _progress(total: int, initial: int, desc: str, enabled: bool) -> Any:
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
# 2. environments


def _env_timer_cls() -> type:
    from stable_baselines3.common.vec_env import VecEnvWrapper

    class EnvTimer(VecEnvWrapper):
        """Accumulates the wall time spent inside the wrapped VecEnv (reset, step_async/wait)."""

        def __init__(self, venv: Any) -> None:
            super().__init__(venv)
            self.env_s = 0.0
            self.calls = 0

        def reset(self) -> Any:
            t0 = time.perf_counter()
            obs = self.venv.reset()
            self.env_s += time.perf_counter() - t0
            return obs

        def step_async(self, actions: np.ndarray) -> None:
            t0 = time.perf_counter()
            self.venv.step_async(actions)
            self.env_s += time.perf_counter() - t0

        def step_wait(self) -> Any:
            t0 = time.perf_counter()
            out = self.venv.step_wait()
            self.env_s += time.perf_counter() - t0
            self.calls += 1
            return out

    return EnvTimer


def make_base_env(args: TrainArgs, cfg: Any) -> Any:
    """The unwrapped training VecEnv: parameter sharing or the centralised view in DummyVecEnv."""
    if args.sharing == "centralised":
        import functools

        import gymnasium as gym
        from stable_baselines3.common.vec_env import DummyVecEnv

        import mas_rukf_env  # noqa: F401  (registers the env id)

        make = functools.partial(
            gym.make,
            ENV_ID,
            scenario=cfg,
            action_mode=args.action_mode,
            reward_mode=args.reward_mode,
            render_mode=None,
        )
        return DummyVecEnv([make for _ in range(args.num_envs)])
    from mas_rukf_env.envs.sb3 import make_sb3_env

    mode = str(args.action_mode)
    # the memory was checked for the whole run (_check_run_memory), with the run's limit
    return make_sb3_env(
        cfg,
        num_envs=args.num_envs,
        action_mode=mode,
        reward_mode=args.reward_mode,
        max_memory_gb=1e9,
        monitor=False,  # _EnvChain adds its own VecMonitor
    )


def state_classes() -> list[type]:
    """The classes a training env's state file may hold (everything else is refused on load)."""
    import gymnasium.spaces as gs
    from gymnasium.envs.registration import EnvSpec
    from gymnasium.vector import AutoresetMode
    from gymnasium.wrappers.common import OrderEnforcing, PassiveEnvChecker
    from stable_baselines3.common.vec_env import DummyVecEnv

    import mas_rukf_env.config as C
    from mas_rukf_env.core.rng import NoiseStreams
    from mas_rukf_env.core.sim import PeriodOutput, SimState
    from mas_rukf_env.envs.base import TuningCore
    from mas_rukf_env.envs.gym_env import CovarianceTuningEnv
    from mas_rukf_env.envs.render import Renderer
    from mas_rukf_env.envs.sb3 import SB3ParameterSharingVecEnv
    from mas_rukf_env.envs.vector import CovarianceTuningVectorEnv

    configs = [c for _, c in inspect.getmembers(C, inspect.isclass) if c.__module__ == C.__name__]
    return [
        *configs,
        TuningCore,
        SimState,
        PeriodOutput,
        NoiseStreams,
        Renderer,
        CovarianceTuningVectorEnv,
        SB3ParameterSharingVecEnv,
        CovarianceTuningEnv,
        gs.Box,
        gs.Discrete,
        gs.MultiDiscrete,
        EnvSpec,
        AutoresetMode,
        OrderEnforcing,
        PassiveEnvChecker,
        DummyVecEnv,
    ]


def _norm_classes() -> list[type]:
    import gymnasium.spaces as gs
    from stable_baselines3.common.running_mean_std import RunningMeanStd

    return [RunningMeanStd, gs.Box, gs.Discrete, gs.MultiDiscrete]


def save_vecnormalize(path: str, norm: Any) -> None:
    """``VecNormalize`` statistics (what SB3 pickles, less the env) as a state file."""
    save_state(path, norm.__getstate__(), _norm_classes(), "vecnormalize")


def load_vecnormalize(path: str) -> Any:
    """A ``VecNormalize`` without an env (``set_venv`` attaches one) from :func:`save_vecnormalize`."""
    from stable_baselines3.common.running_mean_std import RunningMeanStd
    from stable_baselines3.common.vec_env import VecNormalize

    if path.endswith(".pkl"):
        raise ValueError(
            f"{path}: a pickled VecNormalize of an older mas-rukf; not loaded, because unpickling "
            "a file can run code (retrain the run, or evaluate it with the version that wrote it)"
        )
    st = load_state(path, _norm_classes(), "vecnormalize")
    need = {"obs_rms": RunningMeanStd, "ret_rms": RunningMeanStd}
    if not isinstance(st, dict) or any(not isinstance(st.get(k), c) for k, c in need.items()):
        raise ValueError(f"{path}: not VecNormalize statistics (needs obs_rms and ret_rms)")
    for k in ("clip_obs", "clip_reward", "gamma", "epsilon"):
        if not _number(st.get(k)):
            raise ValueError(f"{path}: VecNormalize {k}={st.get(k)!r} must be a finite number")
    for k in ("norm_obs", "norm_reward", "training"):
        if not isinstance(st.get(k), bool):
            raise ValueError(f"{path}: VecNormalize {k}={st.get(k)!r} must be a bool")
    for rms in (st["obs_rms"], st["ret_rms"]):
        mean, var = rms.mean, rms.var
        if not all(isinstance(a, np.ndarray | np.floating | float) for a in (mean, var)) or (
            np.shape(mean) != np.shape(var)
        ):
            raise ValueError(f"{path}: VecNormalize running statistics must be matching arrays")
        if not (np.isfinite(mean).all() and np.isfinite(var).all() and (np.asarray(var) >= 0).all()):
            raise ValueError(f"{path}: VecNormalize running statistics must be finite, with variances >= 0")
    norm = VecNormalize.__new__(VecNormalize)
    norm.__setstate__(st)  # what VecNormalize.load does after unpickling
    return norm


class _EnvChain:
    """base VecEnv -> EnvTimer -> VecMonitor -> (VecNormalize): built fresh or from a checkpoint.
    Writes nothing until :meth:`open_monitor`."""

    def __init__(self, args: TrainArgs, base: Any, state: dict[str, Any] | None, norm: Any = None) -> None:
        from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

        self.base = base
        self.timer = _env_timer_cls()(base)
        self.monitor = VecMonitor(self.timer)
        if state is not None:
            m = state["monitor"]
            self.monitor.episode_returns = m["returns"].copy()
            self.monitor.episode_lengths = m["lengths"].copy()
            self.monitor.episode_count = m["count"]
            self.monitor.t_start = m["t_start"]
        else:
            self.monitor.t_start = time.time()
        self.norm = None
        if norm is not None:
            norm.set_venv(self.monitor)
            norm.returns = state["norm_returns"].copy() if state is not None else norm.returns
            self.norm = norm
        elif state is None and (args.normalize or args.norm_reward):
            self.norm = VecNormalize(
                self.monitor, norm_obs=args.normalize, norm_reward=args.norm_reward, gamma=args.gamma
            )
        self.top = self.norm if self.norm is not None else self.monitor

    def open_monitor(self, path: str, append_at: int | None, label: str) -> None:
        self.monitor.results_writer = _results_writer(path, append_at, label)

    def state(self) -> dict[str, Any]:
        mon = self.monitor
        return {
            "env": self.base,
            "monitor": {
                "returns": mon.episode_returns.copy(),
                "lengths": mon.episode_lengths.copy(),
                "count": mon.episode_count,
                "t_start": mon.t_start,
                "offset": _writer_offset(mon.results_writer),
            },
            "norm_returns": None if self.norm is None else np.array(self.norm.returns, copy=True),
        }


# ---------------------------------------------------------------------------------------------
# 3. models


def _algo_cls(algo: str) -> Any:
    from stable_baselines3 import A2C, DQN, PPO, SAC

    return {"ppo": PPO, "a2c": A2C, "dqn": DQN, "sac": SAC}[algo]


def _model_kwargs(args: TrainArgs, n: int) -> dict[str, Any]:
    """The SB3 constructor arguments (less policy, env) of ``args`` for ``n`` sub-envs."""
    kw: dict[str, Any] = {
        "seed": args.seed,
        "device": args.device,
        "verbose": args.verbose,
        "gamma": args.gamma,
        "learning_rate": args.learning_rate,
        "policy_kwargs": {"net_arch": list(args.net_arch)},
    }
    if args.algo == "ppo":
        assert args.n_steps is not None and args.batch_size is not None
        kw.update(
            n_steps=args.n_steps,
            batch_size=max(2, min(args.batch_size, args.n_steps * n)),
            n_epochs=args.n_epochs,
            ent_coef=args.ent_coef,
        )
    elif args.algo == "a2c":
        kw.update(n_steps=args.n_steps, ent_coef=args.ent_coef)
    elif args.algo == "dqn":
        kw.update(
            buffer_size=args.buffer_size,
            learning_starts=args.learning_starts,
            batch_size=args.batch_size,
            train_freq=1,
            gradient_steps=max(1, n // 12),
            target_update_interval=2000,
            exploration_fraction=0.2,
            exploration_final_eps=0.05,
        )
    else:  # sac
        kw.update(
            buffer_size=args.buffer_size,
            learning_starts=args.learning_starts,
            batch_size=args.batch_size,
            train_freq=1,
            gradient_steps=max(1, n // 12),
        )
    if args.hyperparams:
        hp = json.loads(args.hyperparams)
        if isinstance(hp.get("train_freq"), list):
            hp["train_freq"] = tuple(hp["train_freq"])
        kw.update(hp)
    return kw


def _make_model(args: TrainArgs, env: Any, tb_dir: str | None) -> Any:
    """The SB3 model; an error of SB3 about the arguments becomes a ``ValueError`` naming them."""
    kw = _model_kwargs(args, env.num_envs)
    try:
        return _algo_cls(args.algo)(policy="MlpPolicy", env=env, tensorboard_log=tb_dir, **kw)
    except (AssertionError, TypeError, ValueError, RuntimeError) as e:
        msg = str(e) or type(e).__name__
        raise ValueError(
            f"SB3 {args.algo.upper()} rejected the arguments (hyperparams={args.hyperparams or '{}'}, "
            f"n_steps={args.n_steps}, batch_size={args.batch_size}, net_arch={list(args.net_arch)}): {msg}"
        ) from None


# entries of SB3's model data that SB3 cloudpickles and mas-rukf rebuilds instead of unpickling:
# the spaces, classes and schedules come from the run's own arguments (SB3's _setup_model
# rebuilds the schedules), the last observation and episode buffers from the checkpoint state
_SB3_REBUILT = {
    "observation_space",
    "action_space",
    "policy_class",
    "policy_kwargs",
    "lr_schedule",
    "clip_range",
    "clip_range_vf",
    "train_freq",
    "exploration_schedule",
    "rollout_buffer_class",
    "replay_buffer_class",
    "rollout_buffer_kwargs",
    "replay_buffer_kwargs",
    "action_noise",
    "_last_obs",
    "_last_episode_starts",
    "_last_original_obs",
    "ep_info_buffer",
    "ep_success_buffer",
}
_SB3_EXTRA = (
    "_last_obs",
    "_last_episode_starts",
    "_last_original_obs",
    "ep_info_buffer",
    "ep_success_buffer",
)


def load_sb3_model(path: str, args: TrainArgs, env: Any, device: str = "cpu") -> Any:
    """An SB3 model zip, loaded the way SB3 offers for untrusted entries: every cloudpickled
    entry of its ``data`` is passed as ``custom_objects`` (rebuilt from ``args`` and ``env``, see
    :data:`_SB3_REBUILT`), so nothing is unpickled; the tensors are read by
    ``torch.load(weights_only=True)``. An entry this code cannot rebuild, or a data key the
    algorithm does not have, refuses the file."""
    import zipfile

    cls = _algo_cls(args.algo)
    try:
        with zipfile.ZipFile(path) as z:
            data = json.loads(z.read("data"))
    except FileNotFoundError:
        raise ValueError(f"{path}: no such model file") from None
    except (zipfile.BadZipFile, KeyError, ValueError, OSError) as e:
        raise ValueError(f"{path}: not an SB3 model zip ({type(e).__name__}: {e})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: SB3 model data is not a JSON object")
    pickled = sorted(k for k, v in data.items() if isinstance(v, dict) and ":serialized:" in v)
    unknown = [k for k in pickled if k not in _SB3_REBUILT]
    if unknown:
        raise ValueError(
            f"{path}: SB3 model data holds pickled entries {unknown} that mas-rukf cannot rebuild; "
            "not loaded (unpickling them could run code)"
        )
    skel = cls(policy="MlpPolicy", env=env, _init_setup_model=False, **_model_kwargs(args, env.num_envs))
    # SB3 never saves these (the env, the policy object, buffers, logger): a file that sets them is crafted
    excluded = set(skel._excluded_save_params())
    strange = [k for k in data if k in excluded or k.startswith("__")]
    if strange:
        raise ValueError(f"{path}: SB3 model data sets {strange[:5]}, which SB3 never saves; not loaded")
    custom = {k: getattr(skel, k, None) for k in pickled}
    try:
        model = cls.load(path, env=env, device=device, force_reset=False, custom_objects=custom)
    except Exception as e:  # a damaged zip member, mismatching tensors, ...
        raise ValueError(f"{path}: SB3 could not load the model ({type(e).__name__}: {e})") from None
    return model


def _sb3_extra(model: Any) -> dict[str, Any]:
    """What SB3 keeps between rollouts outside the weights (restored on resume)."""
    return {k: getattr(model, k, None) for k in _SB3_EXTRA}


def _restore_sb3_extra(model: Any, extra: dict[str, Any]) -> None:
    from collections import deque

    for k in _SB3_EXTRA:
        v = extra.get(k)
        if k in ("ep_info_buffer", "ep_success_buffer") and v is not None:
            v = deque(v, maxlen=model._stats_window_size)
        setattr(model, k, v)


def save_replay_buffer(path: str, buffer: Any) -> None:
    """An SB3 ``ReplayBuffer``'s arrays and position (not its spaces or device) as a state file."""
    st = {k: v for k, v in vars(buffer).items() if k not in ("observation_space", "action_space", "device")}
    save_state(path, st, (), "replay-buffer")


def load_replay_buffer(path: str, buffer: Any) -> None:
    """Fill ``buffer`` (made by SB3 for this run) from :func:`save_replay_buffer`; every array
    must have the shape and dtype SB3 allocated."""
    st = load_state(path, (), "replay-buffer")
    if not isinstance(st, dict):
        raise ValueError(f"{path}: not a replay buffer")
    mine = {k: v for k, v in vars(buffer).items() if k not in ("observation_space", "action_space", "device")}
    if set(st) != set(mine):
        raise ValueError(f"{path}: replay buffer fields {sorted(st)} differ from SB3's {sorted(mine)}")
    for k, v in st.items():
        cur = mine[k]
        if isinstance(cur, np.ndarray):
            if not isinstance(v, np.ndarray) or v.shape != cur.shape or v.dtype != cur.dtype:
                raise ValueError(
                    f"{path}: replay buffer {k} is {getattr(v, 'shape', v)!r}, expected {cur.shape} {cur.dtype}"
                )
        elif type(v) is not type(cur) and not (cur is None or v is None):
            raise ValueError(f"{path}: replay buffer {k}={v!r} has the wrong type")
    if not 0 <= st["pos"] <= buffer.buffer_size:
        raise ValueError(f"{path}: replay buffer pos={st['pos']!r} outside [0, {buffer.buffer_size}]")
    for k, v in st.items():
        setattr(buffer, k, v)


def _rng_state(model: Any) -> dict[str, Any]:
    import torch

    return {
        "numpy": np.random.get_state(),  # noqa: NPY002  (SB3 draws from the legacy global state)
        "random": random.getstate(),
        "torch": torch.get_rng_state().numpy().copy(),
        "action_space": copy.deepcopy(model.action_space.np_random.bit_generator.state),
    }


def _restore_rng(model: Any, st: dict[str, Any]) -> None:
    import torch

    np.random.set_state(st["numpy"])  # noqa: NPY002
    random.setstate(st["random"])
    torch.set_rng_state(torch.from_numpy(np.array(st["torch"], dtype=np.uint8)))
    model.action_space.np_random.bit_generator.state = st["action_space"]


# ---------------------------------------------------------------------------------------------
# 4. learning: Ctrl-C / SIGTERM, callbacks


class _Stop(Exception):
    """Raised at a checkpoint boundary after a stop was asked for (Ctrl-C or SIGTERM)."""


class _StopFlag:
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


def _callbacks(run: _Run, chain: _EnvChain, total: int, stop: _StopFlag) -> Any:
    from mas_rukf_env.agents.sb3_policy import SB3PolicyTuner
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList

    args = run.args

    class ProgressBar(BaseCallback):
        """tqdm over timesteps (SB3's own bar needs ``rich``)."""

        def _on_training_start(self) -> None:
            self.bar = _progress(total, self.model.num_timesteps, run_label(args), args.progress_bar)

        def _on_step(self) -> bool:
            self.bar.update(self.model.num_timesteps - self.bar.n)
            return True

        def _on_training_end(self) -> None:
            self.bar.update(self.model.num_timesteps - self.bar.n)
            self.bar.close()

    class Checkpoint(BaseCallback):
        """Atomic checkpoints at the start of a rollout (right after the previous update); a
        stop that was asked for ends the run there, after a checkpoint."""

        def _on_rollout_start(self) -> None:
            t = self.model.num_timesteps
            if run.ckpt_due(t) or (stop.asked and t > run.last_ckpt):
                save_sb3_checkpoint(run, self.model, chain)
            if stop.asked:
                raise _Stop

        def _on_step(self) -> bool:
            return True

    class HeldOutEval(BaseCallback):
        """Deterministic episodes of the test split every ``eval_freq`` timesteps."""

        def make_tuner(self) -> Any:
            return SB3PolicyTuner(
                self.model,
                True,
                "centralised" if args.sharing == "centralised" else "shared",
                args.action_mode,
                chain.norm if args.normalize else None,
            )

        def _on_step(self) -> bool:
            t = self.model.num_timesteps
            if run.eval_due(t):
                r = run.evaluate(self.make_tuner, t)
                run.advance_eval(t)
                self.logger.record("eval/rmse", r["rmse"])
                self.logger.record("eval/return", r["return"])
                self.logger.record("eval/survival", r["survival"])
            return True

        def _on_training_end(self) -> None:
            t = self.model.num_timesteps
            if args.eval_episodes > 0 and (not run.evals["timesteps"] or run.evals["timesteps"][-1] < t):
                run.evaluate(self.make_tuner, t)

    return CallbackList([ProgressBar(), Checkpoint(), HeldOutEval()])


def save_sb3_checkpoint(run: _Run, model: Any, chain: _EnvChain) -> None:
    t = int(model.num_timesteps)
    state = {
        "timesteps": t,
        "rng": _rng_state(model),
        "eval": run.eval_state(),
        "timer": {"env_s": chain.timer.env_s, "calls": chain.timer.calls},
        "sb3": _sb3_extra(model),
        **chain.state(),
    }
    writers: dict[str, tuple[str, Callable[[str], None]]] = {"model": (f"model_{t}.zip", model.save)}
    if chain.norm is not None:
        norm = chain.norm
        writers["vecnormalize"] = (f"vecnormalize_{t}.npz", lambda p: save_vecnormalize(p, norm))
    if hasattr(model, "replay_buffer") and model.replay_buffer is not None:
        rb = model.replay_buffer
        writers["replay_buffer"] = (f"replay_buffer_{t}.npz", lambda p: save_replay_buffer(p, rb))
    writers["state"] = (f"state_{t}.npz", lambda p: save_state(p, state, state_classes(), "sb3-checkpoint"))
    run.save_checkpoint(t, writers)


def _load_sb3_state(path: str, args: TrainArgs, cfg: Any) -> dict[str, Any]:
    """A checkpoint's state file, checked against the run (its env is the run's scenario)."""
    st = load_state(path, state_classes(), "sb3-checkpoint")
    keys = {"timesteps", "rng", "eval", "timer", "sb3", "env", "monitor", "norm_returns"}
    if not isinstance(st, dict) or set(st) != keys:
        raise ValueError(f"{path}: a checkpoint state needs the keys {sorted(keys)}")
    env = st["env"]
    from stable_baselines3.common.vec_env import DummyVecEnv

    from mas_rukf_env.envs.sb3 import SB3ParameterSharingVecEnv

    want = DummyVecEnv if args.sharing == "centralised" else SB3ParameterSharingVecEnv
    if not isinstance(env, want):
        raise ValueError(f"{path}: holds a {type(env).__name__}, the run trains on a {want.__name__}")
    e: Any = env
    env_cfg = e.envs[0].unwrapped.cfg if args.sharing == "centralised" else e.venv.cfg
    if env_cfg != cfg:
        raise ValueError(f"{path}: its environment's scenario differs from the run's config.json")
    n = args.num_envs if args.sharing == "centralised" else args.num_envs * cfg.n_agents
    if env.num_envs != n:
        raise ValueError(f"{path}: {env.num_envs} sub-envs, the run has {n}")
    return st


def _train_sb3(run: _Run, ckpt: dict[str, Any] | None, prepared: Any, stop: _StopFlag) -> dict[str, Any]:
    args = run.args
    if ckpt is None:
        chain, model = prepared
        chain.open_monitor(run.monitor_path, None, run_label(args))
        model.tensorboard_log = run.tb_dir
        # training episodes get their own seeds (SB3 seeded the env with the model seed)
        chain.top.seed(train_seed(args.seed))
    else:
        files = ckpt["files"]
        state = _load_sb3_state(os.path.join(run.ckpt_dir, files["state"]), args, run.cfg_train)
        norm = None
        if "vecnormalize" in files:
            norm = load_vecnormalize(os.path.join(run.ckpt_dir, files["vecnormalize"]))
        # the model loads onto a fresh env of the same spaces; load() re-seeds the env and every
        # generator, so the checkpoint's env and generator states are put in afterwards
        chain = _EnvChain(args, make_base_env(args, run.cfg_train), state, norm)
        model = load_sb3_model(os.path.join(run.ckpt_dir, files["model"]), args, chain.top, args.device)
        if model.num_timesteps != state["timesteps"]:
            raise ValueError(
                f"{files['model']}: the model is at timestep {model.num_timesteps}, its checkpoint at "
                f"{state['timesteps']}"
            )
        model.tensorboard_log = run.tb_dir
        if "replay_buffer" in files:
            load_replay_buffer(os.path.join(run.ckpt_dir, files["replay_buffer"]), model.replay_buffer)
        chain.base = state["env"]
        chain.timer.venv = chain.base
        chain.timer.env_s = state["timer"]["env_s"]
        chain.timer.calls = state["timer"]["calls"]
        _restore_sb3_extra(model, state["sb3"])
        _restore_rng(model, state["rng"])
        chain.open_monitor(run.monitor_path, state["monitor"]["offset"], run_label(args))
        run.restore_eval_state(state["eval"])
        run.last_ckpt = state["timesteps"]
    env_s0 = chain.timer.env_s
    remaining = args.total_timesteps - int(model.num_timesteps)
    t0 = time.perf_counter()
    stopped = False
    if remaining > 0:
        try:
            model.learn(
                total_timesteps=remaining,
                callback=_callbacks(run, chain, args.total_timesteps, stop),
                reset_num_timesteps=ckpt is None,
                tb_log_name=args.algo,
                progress_bar=False,
            )
        except _Stop:
            stopped = True
    learn_s = time.perf_counter() - t0
    if not stopped:
        # 5. final model
        final = {"model": "final_model.zip"}
        atomic_save(os.path.join(run.dir, "final_model.zip"), model.save)
        if chain.norm is not None:
            norm = chain.norm
            atomic_save(os.path.join(run.dir, "final_vecnormalize.npz"), lambda p: save_vecnormalize(p, norm))
            final["vecnormalize"] = "final_vecnormalize.npz"
        if run.last_ckpt < model.num_timesteps:
            save_sb3_checkpoint(run, model, chain)
        run.write_final(int(model.num_timesteps), final)
    assert chain.monitor.results_writer is not None
    chain.monitor.results_writer.close()
    timing = run.write_timing(
        {
            "wall_s": time.perf_counter() - run.session_start,
            "learn_s": learn_s,
            "env_s": chain.timer.env_s - env_s0,
            "eval_s": run.eval_s,
            "ckpt_s": run.ckpt_s,
            "timesteps": int(model.num_timesteps),
            "resumed_from": None if ckpt is None else ckpt["timesteps"],
            **({"stopped_by": signal.Signals(stop.signum).name} if stopped and stop.signum else {}),
        }
    )
    chain.top.close()
    return {
        "run_dir": run.dir,
        "timesteps": int(model.num_timesteps),
        "timing": timing,
        "label": run_label(args),
        "stopped": stopped,
    }


# ---------------------------------------------------------------------------------------------
# tabular Q over training episodes


def _train_tabular(run: _Run, ckpt: dict[str, Any] | None, stop: _StopFlag) -> dict[str, Any]:
    from mas_rukf_env.agents.tabular_q import TabularQTuner, load_q_tables, save_q_tables
    from stable_baselines3.common.logger import configure

    from mas_rukf_env.envs.parallel import MasRukfParallelEnv

    args = run.args
    cfg = run.cfg_train
    env = MasRukfParallelEnv(scenario=cfg, action_mode="move", reward_mode=args.reward_mode)
    A = cfg.n_agents
    per_episode = env.core.episode_length * A
    n_episodes = math.ceil(args.total_timesteps / per_episode)
    tuner = TabularQTuner(shared=args.sharing == "shared", seed=args.seed)
    episode, timesteps, env_s = 0, 0, 0.0
    state: dict[str, Any] | None = None
    if ckpt is not None:
        p = os.path.join(run.ckpt_dir, ckpt["files"]["state"])
        state = load_state(p, (), "tabular-checkpoint")
        keys = {"episode", "timesteps", "env_s", "rng", "eval", "monitor_offset"}
        if not isinstance(state, dict) or set(state) != keys:
            raise ValueError(f"{p}: a tabular checkpoint state needs the keys {sorted(keys)}")
        load_q_tables(os.path.join(run.ckpt_dir, ckpt["files"]["q_tables"]), tuner)
        try:
            tuner.rng.bit_generator.state = state["rng"]
        except (TypeError, ValueError, KeyError) as e:
            raise ValueError(f"{p}: bad generator state ({e})") from None
        episode, timesteps, env_s = state["episode"], state["timesteps"], state["env_s"]
        run.restore_eval_state(state["eval"])
        run.last_ckpt = timesteps
    writer = _results_writer(
        run.monitor_path, None if state is None else state["monitor_offset"], "tabular-q"
    )
    logger = configure(run.tb_dir, ["tensorboard"]) if run.tb_dir else None
    env_s0 = env_s

    def make_eval_tuner() -> Any:
        t = TabularQTuner(shared=tuner.shared, learn=True, seed=args.seed)
        t.tables = None if tuner.tables is None else tuner.tables.copy()
        return t

    def checkpoint() -> None:
        assert tuner.tables is not None
        st = {
            "episode": episode,
            "timesteps": timesteps,
            "env_s": env_s,
            "rng": copy.deepcopy(tuner.rng.bit_generator.state),
            "eval": run.eval_state(),
            "monitor_offset": _writer_offset(writer),
        }
        run.save_checkpoint(
            timesteps,
            {
                "q_tables": (f"q_tables_{timesteps}.npz", lambda p: save_q_tables(p, tuner)),
                "state": (f"state_{timesteps}.npz", lambda p: save_state(p, st, (), "tabular-checkpoint")),
            },
        )

    bar = _progress(args.total_timesteps, timesteps, run_label(args), args.progress_bar)
    t_start = time.perf_counter()
    t_mon = time.time()
    stopped = False
    while episode < n_episodes:
        if stop.asked:
            if timesteps > run.last_ckpt:
                checkpoint()
            stopped = True
            break
        t0 = time.perf_counter()
        obs, infos = env.reset(seed=train_seed(args.seed) + episode)
        env_s += time.perf_counter() - t0
        tuner.reset(env)
        ret = np.zeros(A)
        n = 0
        while env.agents:
            acts = tuner.act(obs, infos)
            t0 = time.perf_counter()
            obs, rew, _, _, infos = env.step(acts)
            env_s += time.perf_counter() - t0
            ret += [rew[a] for a in env.possible_agents]
            n += 1
        episode += 1
        timesteps += n * A
        for a in range(A):
            writer.write_row({"r": round(float(ret[a]), 6), "l": n, "t": round(time.time() - t_mon, 6)})
        if logger is not None:
            logger.record("rollout/ep_rew_mean", float(ret.mean()))
        if run.eval_due(timesteps):
            r = run.evaluate(make_eval_tuner, timesteps)
            run.advance_eval(timesteps)
            if logger is not None:
                logger.record("eval/rmse", r["rmse"])
                logger.record("eval/return", r["return"])
        if logger is not None:
            logger.dump(timesteps)
        if run.ckpt_due(timesteps) or episode == n_episodes:
            checkpoint()
        bar.update(timesteps - bar.n)
    bar.close()
    learn_s = time.perf_counter() - t_start
    if not stopped:
        if args.eval_episodes > 0 and (not run.evals["timesteps"] or run.evals["timesteps"][-1] < timesteps):
            run.evaluate(make_eval_tuner, timesteps)
        if tuner.tables is not None:
            save_q_tables(os.path.join(run.dir, "final_q_tables.npz"), tuner, {"timesteps": timesteps})
            run.write_final(timesteps, {"q_tables": "final_q_tables.npz"})
    writer.close()
    if logger is not None:
        logger.close()
    timing = run.write_timing(
        {
            "wall_s": time.perf_counter() - run.session_start,
            "learn_s": learn_s,
            "env_s": env_s - env_s0,
            "eval_s": run.eval_s,
            "ckpt_s": run.ckpt_s,
            "timesteps": timesteps,
            "resumed_from": None if ckpt is None else ckpt["timesteps"],
        }
    )
    return {
        "run_dir": run.dir,
        "timesteps": timesteps,
        "timing": timing,
        "label": run_label(args),
        "stopped": stopped,
    }


# ---------------------------------------------------------------------------------------------
# entry point


def _args_from_config(run_dir: str) -> TrainArgs:
    """The run's arguments from its ``config.json``, checked like command-line arguments (a
    ``ValueError`` names the file and the argument)."""
    p = os.path.join(run_dir, "config.json")
    if not os.path.isdir(run_dir):
        raise ValueError(f"{run_dir}: no such run folder")
    if not os.path.exists(p):
        raise ValueError(f"{run_dir}: not a run folder (no config.json)")
    try:
        doc = _read_json(p)
    except (OSError, ValueError) as e:
        raise ValueError(f"{p}: not valid JSON ({type(e).__name__}: {e})") from None
    saved = doc.get("args") if isinstance(doc, dict) else None
    if not isinstance(saved, dict):
        raise ValueError(f"{p}: needs an object 'args' (the run's arguments)")
    names = {f.name for f in dataclasses.fields(TrainArgs)}
    unknown = sorted(set(saved) - names)
    if unknown:
        raise ValueError(f"{p}: args: unknown argument(s) {unknown}")
    seq = {
        f.name
        for f in dataclasses.fields(TrainArgs)
        if typing.get_origin(typing.get_type_hints(TrainArgs)[f.name]) is tuple
    }
    kw: dict[str, Any] = {k: tuple(v) if k in seq and isinstance(v, list) else v for k, v in saved.items()}
    args = TrainArgs(**kw)
    return resolve_args(dataclasses.replace(args, resume=None, restart=False), where=f"{p}: args.")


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
    cfg_train, cfg_eval = _scenario_configs(args)
    _check_run_memory(args, cfg_train)
    import torch

    torch.set_num_threads(max(1, args.torch_threads))
    _warm_up(cfg_train)
    prepared = None
    if args.algo != "tabular-q":
        chain = _EnvChain(args, make_base_env(args, cfg_train), None)
        prepared = (chain, _make_model(args, chain.top, None))
    return args, cfg_train, cfg_eval, prepared


def _clear_run(run_dir: str) -> None:
    """``--restart``: remove what a training session writes (config.json stays)."""
    import shutil

    for sub in ("checkpoints", "monitor", "tb"):
        shutil.rmtree(os.path.join(run_dir, sub), ignore_errors=True)
    for f in (
        "evaluations.npz",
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
    stop = _StopFlag()
    lock: FolderLock | None = None
    run: _Run | None = None
    resume_dir = args.resume
    try:
        if args.resume:
            _check_types(args, "")
            run_dir = args.resume
            if not os.path.isdir(run_dir):
                raise ValueError(f"resume={run_dir!r}: no such run folder")
            if not os.path.exists(os.path.join(run_dir, "config.json")):
                raise ValueError(f"resume={run_dir!r}: not a run folder (no config.json)")
            lock = FolderLock(run_dir, ".lock", "run folder").acquire()
            saved = _args_from_config(run_dir)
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
            cfg_train, cfg_eval = _scenario_configs(new, f"{run_dir}/config.json: ")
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
                chain = _EnvChain(args, make_base_env(args, cfg_train), None)
                prepared = (chain, _make_model(args, chain.top, None))
            run = _Run(run_dir, args, cfg_train, cfg_eval)
            run.open()
            if ckpt is None and os.path.exists(run.monitor_path):
                os.unlink(run.monitor_path)  # a resumed run without a checkpoint starts over
        else:
            if args.restart:
                raise ValueError("restart=True: only with --resume RUN_DIR")
            args, cfg_train, cfg_eval, prepared = _prepare_new(args)
            ckpt = None
            run_dir, lock = _new_run_dir(args)
            run = _Run(run_dir, args, cfg_train, cfg_eval)
            run.open()
            run.write_config()
        stop.install()
        try:
            if args.algo == "tabular-q":
                out = _train_tabular(run, ckpt, stop)
            else:
                out = _train_sb3(run, ckpt, prepared, stop)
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
class TrainedRun:
    """A run folder, ready to evaluate: ``make_tuner()`` gives a fresh tuner per episode."""

    run_dir: str
    args: TrainArgs
    label: str
    complete: bool
    model_path: str
    norm_path: str | None = None
    _model: Any = None
    _norm: Any = None

    @property
    def overrides(self) -> dict[str, Any]:
        return effective_overrides(self.args)

    def make_tuner(self) -> Any:
        if self.args.algo == "tabular-q":
            from mas_rukf_env.agents.tabular_q import TabularQTuner, load_q_tables

            tuner = TabularQTuner(shared=self.args.sharing == "shared", learn=True, seed=self.args.seed)
            return load_q_tables(self.model_path, tuner)
        from mas_rukf_env.agents.sb3_policy import SB3PolicyTuner

        if self._model is None:
            cfg, _ = _scenario_configs(self.args, f"{self.run_dir}: ")
            spaces = make_base_env(dataclasses.replace(self.args, num_envs=1), cfg)
            self._model = load_sb3_model(self.model_path, self.args, spaces, "cpu")
            self._model.env = None  # the model only predicts
            if self.norm_path is not None:
                self._norm = load_vecnormalize(self.norm_path)
                self._norm.training = False
        sharing = "centralised" if self.args.sharing == "centralised" else "shared"
        return SB3PolicyTuner(self._model, True, sharing, self.args.action_mode, self._norm)


def run_status(run_dir: str) -> tuple[str, str]:
    """``("complete", "")``, or ``("incomplete" | "damaged" | "legacy", why)`` for a run folder
    (``final.json`` and the checksums of the final files; older runs: the final model exists)."""
    fin = os.path.join(run_dir, "final.json")
    try:
        args = _args_from_config(run_dir)
    except ValueError as e:
        return "damaged", str(e)
    tab = args.algo == "tabular-q"
    model = os.path.join(run_dir, "final_q_tables.npz" if tab else "final_model.zip")
    if os.path.exists(fin):
        try:
            m = _read_json(fin)
        except (OSError, ValueError) as e:
            return "damaged", f"{fin} is damaged ({type(e).__name__}: {e})"
        files = m.get("files") if isinstance(m, dict) else None
        sha = m.get("sha256") if isinstance(m, dict) else None
        if not isinstance(files, dict) or not isinstance(sha, dict) or not files:
            return "damaged", f"{fin} lists no files with checksums"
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
    args = _args_from_config(run_dir)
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
