"""The config of ``mas-rukf sweep``: its schema check and its expansion into jobs.

:func:`load_config` parses a JSON or TOML file and :func:`check_config` checks it against the
schema that :mod:`mas_rukf_env.train.sweep` describes (keys by name, every ``grid``/``args`` key
an option of its command with a value of its type); :func:`expand` turns a checked config into
its :class:`Job` list, in a stable order, with unique names. Nothing here runs a job.
"""

from __future__ import annotations

import dataclasses
import difflib
import itertools
import json
import math
import os
import re
from collections import Counter
from dataclasses import dataclass
from typing import Any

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
    """The parsed config, checked against the schema (see :mod:`mas_rukf_env.train.sweep`)."""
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
        # grid: option -> a non-empty list of values (one run each); args: option -> one value
        tables: dict[str, dict[str, Any]] = {}
        for key, holds in (("grid", "non-empty lists"), ("args", "values (an object/table)")):
            sec = f"{where}groups[{gi}].{key}"
            table = tables[key] = g.get(key, {})
            if not isinstance(table, dict):
                raise ValueError(f"{sec}: must map option names to {holds}, got {type(table).__name__}")
            for k, vals in table.items():
                name = _option(cmd, k, fields, f"{sec}: ")
                if key == "args":
                    vals = [vals]
                elif not isinstance(vals, list) or not vals:
                    raise ValueError(f"{sec}.{k}: must be a non-empty list of values, got {vals!r}")
                for v in vals:
                    _check_value(cmd, name, v, fields, f"{sec}.")
        grid, args = tables["grid"], tables["args"]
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
