"""The constants and small helpers of ``mas-rukf train`` that every training module shares.

The algorithm and sharing names, the seed bases, the checkpoint format; the ``--overrides`` parser and the
effective overrides of a run (with :data:`SAFE_WIRING`), the run label and the training seed of a run seed,
and the JSON helpers of the run folder. It imports no other training module, so
:mod:`mas_rukf_env.train.train` and the modules below it can all import it without a cycle.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import typing
from typing import TYPE_CHECKING, Any, BinaryIO

import numpy as np

from mas_rukf_env.atomic import atomic_write, strict_json

if TYPE_CHECKING:
    from .train import TrainArgs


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


def _number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _safe_name(name: str, what: str) -> str:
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


def as_json(obj: Any) -> Any:
    """``obj`` as :func:`_write_json` writes it and ``json.load`` reads it back (tuples as lists,
    numpy values as Python ones, NaN as None): what a JSON file of the run holds for it."""
    return json.loads(strict_json(obj, default=_json_default))


def _read_json(path: str) -> Any:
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
