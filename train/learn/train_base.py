"""The constants and small helpers of ``mas-rukf train`` that every training module shares.

The algorithm and sharing names, the seed bases, the checkpoint format; the ``--overrides`` parser and the
effective overrides of a run (with :data:`SAFE_WIRING`), the run label and the training seed of a run seed,
the JSON helpers of the run folder, and :class:`TrainArgs` with :func:`check_args` (the arguments of
a run and their checks). It imports no other training module at import time, so
:mod:`mas_rukf_env.train.learn.train` and the modules below it can all import it without a cycle.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import typing
from dataclasses import dataclass, field
from typing import Any, BinaryIO

import numpy as np

from mas_rukf_env.atomic import atomic_write, strict_json

from .hyperparams import check_hyperparams, is_number  # noqa: F401  (is_number: its home was here)

# the SB3 algorithms (recurrent-ppo: sb3-contrib's RecurrentPPO with an LSTM policy) and tabular Q
SB3_ALGOS = ("ppo", "a2c", "dqn", "sac", "recurrent-ppo")
ALGOS = (*SB3_ALGOS, "tabular-q")
SHARINGS = ("shared", "centralised", "per-agent")
ENV_ID = "mas_rukf_env/CovarianceTuning-v0"
TRAIN_SEED_BASE = 2**30
EVAL_SEED_OFFSET = 10_000
PENALTY_RMSE = 10.0  # m: the RMSE a diverged evaluation episode counts with
CHECKPOINT_FORMAT = 2  # 2: npz/JSON state files and a sha256 manifest (1: pickles, refused)
MAX_SEED = 2**32 - 1  # numpy's legacy seeding, which SB3 uses, takes seeds below 2**32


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


def safe_name(name: str, what: str) -> str:
    """A run-folder name: one path component, sanitised the way folder names are."""
    clean = re.sub(r"[^A-Za-z0-9_.+=-]", "_", name)
    if not clean or clean in (".", "..") or clean.startswith(".") or len(clean) > 200:
        raise ValueError(
            f"{what}={name!r}: must be a folder name (not empty, '.', '..' or hidden; <= 200 chars)"
        )
    return clean


def run_label(args: TrainArgs) -> str:
    """The tuner's name in evaluations: ``ppo-shared``, ``ppo-centralised``, ``tabular-q``,
    ``recurrent-ppo-shared``, ``ppo-shared-h4`` (``obs_history=4``), ..."""
    if args.algo == "tabular-q":
        name = "tabular-q" if args.sharing == "shared" else "tabular-q-per-agent"
    else:
        name = f"{args.algo}-{args.sharing}"
    if (args.obs_history or 1) > 1:  # None (not resolved yet): the default of a stationary run
        name = f"{name}-h{args.obs_history}"
    return name if args.reward_mode == "energy" else f"{name} (reward={args.reward_mode})"


def is_deep_rl(label: str) -> bool:
    """Whether a tuner label (:func:`run_label`) names an SB3 learner (``recurrent-ppo-...``
    included)."""
    return label.startswith(tuple(f"{a}-" for a in SB3_ALGOS))


def train_seed(seed: int) -> int:
    return TRAIN_SEED_BASE + 100_000 * int(seed)


# ---------------------------------------------------------------------------------------------
# files


def write_json(path: str, obj: Any) -> None:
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


def as_json(obj: Any) -> Any:
    """``obj`` as :func:`write_json` writes it and ``json.load`` reads it back (tuples as lists,
    numpy values as Python ones, NaN as None): what a JSON file of the run holds for it."""
    return json.loads(strict_json(obj, default=_json_default))


def read_json(path: str) -> Any:
    with open(path, encoding="utf-8") as f:
        return json.load(f)


def _type_ok(v: Any, tp: Any) -> tuple[bool, str]:
    """Whether ``v`` fits the annotation ``tp`` (the field types of the args dataclasses), and its name."""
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


def check_field_types(args: Any, where: str) -> None:
    """Every field of the dataclass instance ``args`` fits its annotation; raises ``ValueError``
    naming the field, the value and the type it must have (``where`` prefixes the message)."""
    hints = typing.get_type_hints(type(args))
    for f in dataclasses.fields(args):
        v = getattr(args, f.name)
        ok, want = _type_ok(v, hints[f.name])
        if not ok:
            raise ValueError(f"{where}{f.name}={v!r}: must be {want}, got {type(v).__name__}")


# ---------------------------------------------------------------------------------------------
# the arguments of a training run (mas-rukf train), and their checks


@dataclass(frozen=True)
class TrainArgs:
    algo: str = field(
        default="ppo",
        metadata={
            "help": "ppo | a2c | dqn | sac | recurrent-ppo (sb3-contrib RecurrentPPO, LSTM) | tabular-q"
        },
    )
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
        default="energy",
        metadata={
            "help": "energy (default) | nll | innovation | nis | error (privileged), or a registered "
            "reward mode (mas_rukf_env.register_reward_mode, entry points mas_rukf_env.reward_modes)"
        },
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
            "whole-system decisions with centralised; rounded up to whole PPO/A2C rollouts "
            "(n_steps x sub-envs; the run says so when it does), to whole episodes for tabular-q"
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
    obs_history: int | None = field(
        default=None,
        metadata={
            "help": "decision periods per observation: the last K periods' 14 features, oldest first "
            "(SB3 algorithms; None: 4 on scenarios with noise events, where it made energy-PPO "
            "reliable, 1 otherwise and for tabular-q)"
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


# recurrent-ppo's default minibatch: larger than any rollout, i.e. the whole rollout
RECURRENT_BATCH_SIZE = 1 << 20

# options a resumed run takes from the command line; every other one comes from config.json
SESSION_FIELDS = ("resume", "restart", "progress_bar", "torch_threads", "verbose", "max_env_memory_gb")


def check_args(args: TrainArgs, where: str = "") -> None:
    """Every argument's type and range, before anything is built or written (``where`` prefixes
    the message, e.g. the config.json it came from). Raises ``ValueError`` naming the argument."""
    check_field_types(args, where)
    if args.algo not in ALGOS:
        raise ValueError(f"{where}algo={args.algo!r}: must be one of {list(ALGOS)}")
    if args.sharing not in SHARINGS:
        raise ValueError(f"{where}sharing={args.sharing!r}: must be one of {list(SHARINGS)}")
    from mas_rukf_env.reward_modes import reward_mode

    reward_mode(args.reward_mode, f"{where}reward_mode")  # built-in, registered or a plugin's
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
        safe_name(args.run_name, f"{where}run_name")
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
            check_hyperparams(args.algo, hp, where)
