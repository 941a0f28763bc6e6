"""Names from outside the package: the entry-point lookup behind the registries.

A registry (:mod:`mas_rukf_env.tuners`, :mod:`mas_rukf_env.reward_modes`) holds its built-in
entries and those added with its ``register_*`` function. A name it does not hold is looked up,
once, among the installed distributions' entry points of its group (``mas_rukf_env.tuners``,
``mas_rukf_env.reward_modes``); only the entry point of that name is imported, the first time the
name is asked for. Listing the names (an error message, ``--help``) reads the entry points'
names without importing any of them.
"""

from __future__ import annotations

import importlib.metadata as md
import re
from collections.abc import Callable, Collection, Mapping
from typing import Any, TypeVar

__all__ = [
    "PluginError",
    "call",
    "check_name",
    "entry_point_names",
    "find_entry",
    "load_entry_point",
    "registry_names",
]

# a registered name: no ":" (``fixed:i,j``, ``module:callable``), no space, not empty
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$")
_CACHE: dict[str, dict[str, md.EntryPoint]] = {}


class PluginError(RuntimeError):
    """An entry point that fails to load, or whose object fails to build; the message names the
    entry point, its group and the distribution that declares it."""


def check_name(kind: str, name: Any) -> str:
    """``name`` if it is a valid registry name (letters, digits, ``_.+-``; no ``:``), else a
    ``ValueError`` naming ``kind``."""
    if not isinstance(name, str) or not _NAME.match(name):
        raise ValueError(
            f"{kind} name {name!r}: must be a non-empty string of letters, digits and _ . + - "
            "(no ':' and no spaces)"
        )
    return name


def check_free(
    kind: str, name: str, builtin: bool, what: str, registered: dict[str, Any], replace: bool
) -> None:
    """``ValueError`` when ``name`` is a built-in ``what`` (``builtin``) or already in
    ``registered`` (a registry's own entries, each with a ``source``) and ``replace`` is false."""
    if builtin:
        raise ValueError(f"{kind} {name!r}: a built-in {what}; choose another")
    if name in registered and not replace:
        raise ValueError(
            f"{kind} {name!r}: already registered ({registered[name].source}); pass replace=True"
        )


def _entry_points(group: str) -> dict[str, md.EntryPoint]:
    if group not in _CACHE:
        found: dict[str, md.EntryPoint] = {}
        for ep in md.entry_points(group=group):
            found.setdefault(ep.name, ep)  # the first distribution on sys.path wins, as for imports
        _CACHE[group] = found
    return _CACHE[group]


def entry_point_names(group: str) -> tuple[str, ...]:
    """The names of the entry points of ``group``, sorted (none of them is imported)."""
    return tuple(sorted(_entry_points(group)))


def distribution(ep: md.EntryPoint) -> str:
    """``"name version"`` of the distribution that declares ``ep``."""
    dist = getattr(ep, "dist", None)
    if dist is None:
        return "an unknown distribution"
    return f"{dist.metadata['Name'] or dist.name} {dist.version}"


def load_entry_point(group: str, name: str) -> tuple[Any, str] | None:
    """``(object, distribution)`` of the entry point ``name`` of ``group``, ``None`` when no
    installed distribution declares one; a :class:`PluginError` naming the distribution when
    it fails to import."""
    ep = _entry_points(group).get(name)
    if ep is None:
        return None
    dist = distribution(ep)
    try:
        obj = ep.load()
    except Exception as e:
        raise PluginError(
            f"entry point {name!r} ({ep.value}) of group {group!r}, declared by the distribution "
            f"{dist}, failed to load: {type(e).__name__}: {e}"
        ) from e
    return obj, dist


def load_callable(group: str, name: str, expected: str) -> tuple[Any, str] | None:
    """:func:`load_entry_point`, and a :class:`PluginError` naming the distribution when the
    object is not callable (``expected`` says what it must be)."""
    found = load_entry_point(group, name)
    if found is not None and not callable(found[0]):
        raise PluginError(
            f"entry point {name!r} of group {group!r}, declared by the distribution {found[1]}: "
            f"{found[0]!r} is not callable (it must be {expected})"
        )
    return found


def refresh() -> None:
    """Forget the entry points read so far (after installing a distribution in this process)."""
    _CACHE.clear()


E = TypeVar("E")


def call(kind: str, name: str, source: str, fn: Callable[..., Any], *args: Any) -> Any:
    """``fn(*args)`` for the registry entry ``name`` of ``kind`` (``"tuner"``, ``"reward mode"``);
    an exception of an entry point's code becomes a :class:`PluginError` naming its
    distribution (``source``), one of the user's own passes unchanged."""
    try:
        return fn(*args)
    except Exception as e:
        if source.startswith("entry point"):
            raise PluginError(f"{kind} {name!r} ({source}): {type(e).__name__}: {e}") from e
        raise


def find_entry(
    name: Any,
    builtin: Mapping[str, E],
    registered: dict[str, E],
    group: str,
    expected: str,
    make: Callable[[Any, str], E],
    reserved: Collection[str] = (),
) -> E | None:
    """A registry's entry for ``name``: its built-in one, a registered one, else the entry point
    of that name of ``group`` (imported the first time, built by ``make(obj, source)`` and kept
    in ``registered``); ``None`` when there is none, or for a name that is not a string, is
    ``reserved`` or could not be registered."""
    if not isinstance(name, str):
        return None
    entry = builtin.get(name) or registered.get(name)
    if entry is not None or name in reserved or not _NAME.match(name):
        return entry
    found = load_callable(group, name, expected)
    if found is None:
        return None
    obj, dist = found
    entry = make(obj, f"entry point of {dist}")
    registered[name] = entry
    return entry


def registry_names(
    builtin: Mapping[str, Any],
    registered: Mapping[str, Any],
    group: str,
    plugins: bool,
    reserved: Collection[str] = (),
) -> list[str]:
    """A registry's names: the built-in ones, the registered ones, and (``plugins``) the entry
    points' of ``group`` (read, not imported), without the ``reserved`` ones."""
    names = [*builtin, *registered]
    if plugins:
        names += [n for n in entry_point_names(group) if n not in names and n not in reserved]
    return names


def register(
    kind: str,
    name: Any,
    obj: Any,
    taken: Callable[[str], bool],
    what: str,
    registered: dict[str, E],
    replace: bool,
    make: Callable[[str], E],
) -> E:
    """Add ``make(name)`` to ``registered`` under ``name`` (checked by :func:`check_name`), after
    checking that ``obj`` is callable and the name is free (``taken(name)``: a built-in or
    reserved ``what``; an entry already registered unless ``replace``: :func:`check_free`)."""
    name = check_name(kind, name)
    if not callable(obj):
        raise ValueError(f"{kind} {name!r}: {obj!r} is not callable")
    check_free(kind, name, taken(name), what, registered, replace)
    entry = make(name)
    registered[name] = entry
    return entry
