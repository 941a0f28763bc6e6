"""Typed argument dataclasses -> argparse, with each field's ``metadata["help"]`` as its help."""

from __future__ import annotations

import argparse
import dataclasses
import re
import types
import typing
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

T = TypeVar("T")

_ROLE = re.compile(r":[a-z]+:`~?([^`]+)`")  # :func:`~a.b` -> group 1 "a.b"
# **bold**: opened after a space or punctuation, closed before one; not the ** of 2**32
_BOLD = re.compile(r"(?<![\w*])\*\*(?=\S)(.+?)(?<=\S)\*\*(?![\w*])")


def plain(text: str) -> str:
    """reST/markdown markup of a docstring or help text as plain terminal text:
    ``:func:`~a.b.c``` -> ``c``, ``:class:`a.B``` -> ``a.B``, double and single backticks and
    the stars of ``**bold**`` dropped (a power such as ``2**32`` stays)."""

    def role(m: re.Match[str]) -> str:
        target = m.group(1)
        return target.rsplit(".", 1)[-1] if m.group(0).split("`")[1].startswith("~") else target

    text = _ROLE.sub(role, text)
    return _BOLD.sub(r"\1", text.replace("``", "").replace("`", ""))


class Choices(tuple):
    """The values an option accepts, as argparse shows them (``{a,b,c}``), plus ``aliases``:
    old names that are accepted too but not listed (``Choices(("rukf",), {"rukf-safe": "rukf"})``).
    The dataclass maps an alias to its name (``canonical``). ``accept``: a test of further
    values that are accepted but not listed (a registry's names, plugins included, looked up only
    when given: :func:`mas_rukf_env.resolver.is_registry_tuner`)."""

    aliases: dict[str, str]
    accept: Callable[[str], bool] | None

    def __new__(
        cls,
        names: Sequence[str],
        aliases: dict[str, str] | None = None,
        accept: Callable[[str], bool] | None = None,
    ) -> Choices:
        self = super().__new__(cls, names)
        self.aliases = dict(aliases or {})
        self.accept = accept
        bad = {a: n for a, n in self.aliases.items() if n not in names}
        if bad:
            raise ValueError(f"aliases={bad!r}: every alias must name one of {list(names)}")
        return self

    def __contains__(self, value: object) -> bool:
        if super().__contains__(value) or value in self.aliases:
            return True
        return self.accept is not None and isinstance(value, str) and bool(self.accept(value))

    def canonical(self, value: str) -> str:
        """``value``'s name (itself unless it is an alias)."""
        return self.aliases.get(value, value)


def check_each(name: str, values: Sequence[Any], allowed: Any, rule: str | None = None) -> None:
    """Each of ``values`` (the field ``name`` of an args dataclass) must be ``in allowed``;
    ``ValueError("{name}: {value!r} {rule}")`` for the first that is not (``rule``, by default,
    ``is not one of {allowed}``)."""
    for v in values:
        if v not in allowed:
            raise ValueError(f"{name}: {v!r} {f'is not one of {allowed}' if rule is None else rule}")


def _show(value: Any) -> str:
    """A default as the user would type it on the command line."""
    if isinstance(value, tuple | list):
        return " ".join(str(v) for v in value)
    return str(value)


def base_type(tp: Any) -> tuple[Any, bool]:
    """(element type, is_sequence) of an annotation such as ``int | None`` or ``tuple[str, ...]``."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return base_type(args[0])
    if origin in (tuple, list):
        return typing.get_args(tp)[0], True
    return tp, False


def at_least(minimum: int) -> Any:
    """An argparse ``type``: an integer >= ``minimum``; anything else is argparse's usage error
    naming the option (``argument --repeats: must be an integer >= 1, got '0'``)."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            v = None
        if v is None or v < minimum:
            raise argparse.ArgumentTypeError(f"must be an integer >= {minimum}, got {text!r}")
        return v

    parse.__name__ = f"integer >= {minimum}"
    return parse


def add_dataclass_args(parser: argparse.ArgumentParser, cls: type) -> None:
    """One option per field of ``cls``: ``--field-name``, its ``metadata["help"]`` as plain text,
    its ``metadata["choices"]`` (a sequence or :class:`Choices`; argparse lists them and
    refuses any other value), its ``metadata["min"]`` (an integer field's smallest value: a
    smaller one is argparse's error naming the option) and its default, once (not when the help
    already says what the default is, nor for ``None`` or an empty value)."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        tp, seq = base_type(hints[f.name])
        if "min" in f.metadata:
            tp = at_least(int(f.metadata["min"]))
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc,operator]
        flag = "--" + f.name.replace("_", "-")
        help_ = plain(f.metadata.get("help", "")).replace("%", "%%")
        choices = f.metadata.get("choices")
        if f.metadata.get("positional"):
            if seq:
                parser.add_argument(f.name, type=tp, help=help_, nargs="*", choices=choices)
            else:
                parser.add_argument(f.name, type=tp, help=help_, choices=choices)
            continue
        if tp is bool:
            act = parser.add_argument(
                flag, action=argparse.BooleanOptionalAction, default=default, help=help_
            )
        elif seq and choices:
            # one metavar and the list once in the help, not "{a,b,c} [{a,b,c} ...]" in the usage
            shown_choices = ", ".join(str(c) for c in choices).replace("%", "%%")
            act = parser.add_argument(
                flag, type=tp, nargs="+", default=default, choices=choices,
                metavar=f.name.upper(), help=f"{help_}; one or more of: {shown_choices}",
            )  # fmt: skip
        elif seq:
            act = parser.add_argument(flag, type=tp, nargs="+", default=default, help=help_)
        else:
            act = parser.add_argument(flag, type=tp, default=default, help=help_, choices=choices)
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
