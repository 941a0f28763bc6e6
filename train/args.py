"""Typed argument dataclasses -> argparse, with each field's ``metadata["help"]`` as its help."""

from __future__ import annotations

import argparse
import dataclasses
import re
import types
import typing
from typing import Any, TypeVar

T = TypeVar("T")

_ROLE = re.compile(r":[a-z]+:`~?([^`]+)`")  # :func:`~a.b` -> group 1 "a.b"


def plain(text: str) -> str:
    """reST/markdown markup of a docstring or help text as plain terminal text:
    ``:func:`~a.b.c``` -> ``c``, ``:class:`a.B``` -> ``a.B``, double and single backticks and
    ``**bold**`` dropped."""

    def role(m: re.Match[str]) -> str:
        target = m.group(1)
        return target.rsplit(".", 1)[-1] if m.group(0).split("`")[1].startswith("~") else target

    text = _ROLE.sub(role, text)
    return text.replace("``", "").replace("`", "").replace("**", "")


def _show(value: Any) -> str:
    """A default as the user would type it on the command line."""
    if isinstance(value, tuple | list):
        return " ".join(str(v) for v in value)
    return str(value)


def _base_type(tp: Any) -> tuple[Any, bool]:
    """(element type, is_sequence) of an annotation such as ``int | None`` or ``tuple[str, ...]``."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return _base_type(args[0])
    if origin in (tuple, list):
        return typing.get_args(tp)[0], True
    return tp, False


def add_dataclass_args(parser: argparse.ArgumentParser, cls: type) -> None:
    """One option per field of ``cls``: ``--field-name``, its ``metadata["help"]`` as plain text,
    and its default, once (not when the help already says what the default is, nor for
    ``None`` or an empty value)."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        tp, seq = _base_type(hints[f.name])
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc,operator]
        flag = "--" + f.name.replace("_", "-")
        help_ = plain(f.metadata.get("help", "")).replace("%", "%%")
        if f.metadata.get("positional"):
            if seq:
                parser.add_argument(f.name, type=tp, help=help_, nargs="*")
            else:
                parser.add_argument(f.name, type=tp, help=help_)
            continue
        if tp is bool:
            act = parser.add_argument(
                flag, action=argparse.BooleanOptionalAction, default=default, help=help_
            )
        elif seq:
            act = parser.add_argument(flag, type=tp, nargs="+", default=default, help=help_)
        else:
            act = parser.add_argument(flag, type=tp, default=default, help=help_)
        # (Python 3.10's BooleanOptionalAction appends "(default: ...)" itself)
        # "(default: ...)", "...: the env's default)"; not "default/..." (a preset) or "families: paper, default"
        if default not in (None, "", ()) and not re.search(
            r"\(default\b|\bdefault:|\bdefault\)", act.help or "", re.I
        ):
            shown = _show(default).replace("%", "%%")
            act.help = f"{act.help} (default: {shown})".strip()


def from_namespace(cls: type[T], ns: argparse.Namespace) -> T:
    kwargs = {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        v = getattr(ns, f.name)
        kwargs[f.name] = tuple(v) if isinstance(v, list) else v
    return cls(**kwargs)
