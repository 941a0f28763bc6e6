"""The tuner registry: every tuner usable by name, in one table.

A tuner is any object with ``reset(env)`` and ``act(observations, infos) -> actions`` over the
PettingZoo env (:mod:`mas_rukf_env.agents`). An entry of the registry (:class:`TunerEntry`)
holds its name, the ``action_mode`` of the env it runs in (``None``: the tuner's own
``action_mode`` attribute, else ``"move"``), its family (the benchmark's column: ``baseline``,
``baseline (privileged)`` for one that reads the true noise, ``user`` for a plugin), a
description and a zero-argument factory that returns a fresh tuner.

Three sources, looked up in this order:

1. the built-in tuners (:data:`BUILTIN`, the table below);
2. :func:`register_tuner` (``mas_rukf_env.register_tuner``), in this process: a worker process
   of ``mas-rukf evaluate``/``benchmark`` started by ``spawn`` does not see it (a forked one
   does); an entry point does;
3. the entry points of the group ``mas_rukf_env.tuners`` of the installed distributions, each a
   zero-argument callable that returns a tuner (which may declare ``action_mode``), imported the
   first time its name is asked for (:mod:`mas_rukf_env._plugins`).

What a name is (a compiled estimator of :data:`mas_rukf_env.modes.ESTIMATORS` or a tuner of
this table) is decided by :func:`mas_rukf_env.resolver.resolve`, and every command that takes a
name asks it: ``simulate(cfg, name)``, ``mas-rukf simulate --estimator``, ``mas-rukf dataset
--estimator`` (:func:`mas_rukf_env.resolver.make_tuner`), ``mas-rukf evaluate --baselines``,
``mas-rukf reproduce --estimators`` and ``mas-rukf benchmark``. Their name lists and ``--help``
come from :func:`tuner_names`. The entry ``rukf`` is the env twin of the compiled estimator
``rukf`` (the resolver's rule), built only where a tuner object is needed; the env-run learner's
own name is ``tabular-q``. The pattern ``fixed:i,j`` (the :class:`~mas_rukf_env.agents.FixedCellTuner`
on cell (i, j), ``"cell"`` mode) is listed with the names.
"""

from __future__ import annotations

import importlib
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from . import _plugins
from .modes import ESTIMATORS

__all__ = [
    "BUILTIN",
    "GROUP",
    "PATTERNS",
    "RESERVED",
    "TunerEntry",
    "find_tuner",
    "fixed_cell",
    "is_tuner",
    "load_path",
    "make_tuner",
    "register_tuner",
    "tuner_entry",
    "tuner_names",
]

GROUP = "mas_rukf_env.tuners"  # the entry-point group of plugin tuners
PATTERNS = ("fixed:i,j",)
# the compiled estimators' names and those the commands give to rows that are not tuners: a
# registered tuner cannot take them (the built-in "rukf" entry is the compiled rukf's env twin)
RESERVED = (
    *(n for n in ESTIMATORS.names if not n.endswith("i,j")),
    "best-fixed",
    "best-constant",
    "hindsight-best",
    "event-oracle",
    "v1-schedule",
    "clock-schedule",
    "rukf-literal",
    "rukf-safe",
    "ceiling",
)


@dataclass(frozen=True)
class TunerEntry:
    """One tuner of the registry (see the module docstring)."""

    name: str
    factory: Callable[[], Any]
    action_mode: str | None = None
    family: str = "user"
    description: str = ""
    source: str = "register_tuner"

    def make(self) -> tuple[Any, str]:
        """A fresh tuner and the action mode of the env it runs in."""
        from .envs.base import ACTION_MODES

        tuner = _plugins.call("tuner", self.name, self.source, self.factory)
        if not (hasattr(tuner, "reset") and hasattr(tuner, "act")):
            raise TypeError(
                f"tuner {self.name!r} ({self.source}): its factory returned {tuner!r}, which has no "
                "reset(env) and act(observations, infos)"
            )
        mode = self.action_mode or getattr(tuner, "action_mode", None) or "move"
        if mode not in ACTION_MODES:
            raise ValueError(
                f"tuner {self.name!r}: action_mode={mode!r}: must be one of {list(ACTION_MODES)}"
            )
        return tuner, str(mode)


def _deprecated(old: str, new: str) -> None:
    warnings.warn(f"{old} is deprecated; use {new}", DeprecationWarning, stacklevel=3)


def fixed_cell(name: str, arg: str = "estimator") -> tuple[int, int] | None:
    """Deprecated: ``mas_rukf_env.resolve(name).cell``. The cell ``(i, j)`` of a ``"fixed:i,j"``
    name, ``None`` for a name without the prefix."""
    _deprecated("fixed_cell(name)", "mas_rukf_env.resolve(name).cell")
    if not (isinstance(name, str) and name.startswith("fixed:")):
        return None
    return parse_cell(name, name[len("fixed:") :], "fixed:i,j", arg)


def parse_cell(name: str, rest: str, form: str, arg: str) -> tuple[int, int]:
    """The cell ``(i, j)`` that ``rest`` (the part of ``name`` after a cell form's prefix, say
    ``"2,1"``) names; a ``ValueError`` naming ``arg`` and ``form`` for anything else (the one
    reading of a cell form: :func:`mas_rukf_env.resolver.resolve` uses it too)."""
    try:
        i, j = (int(v) for v in rest.split(","))
    except ValueError:
        raise ValueError(f"{arg}={name!r}: expected {form!r} with integers") from None
    if i < 0 or j < 0:
        raise ValueError(f"{arg}={name!r}: a grid cell's indices are >= 0")
    return i, j


def fixed_cell_twin(name: str, cell: tuple[int, int]) -> TunerEntry:
    """The env twin of the compiled ``fixed:i,j``: a :class:`TunerEntry` of ``FixedCellTuner(cell)``."""

    def factory() -> Any:
        return load_path(FIXED_CELL_TUNER)(cell)

    return TunerEntry(name, factory, "cell", "constant", f"FixedCellTuner{cell}", "built-in")


def not_a_tuner(name: Any, arg: str) -> str:
    """The error of a name that is no tuner, listing the tuner names."""
    return f"{arg}={name!r}: not a tuner name; must be one of {', '.join(tuner_names())}"


def load_path(path: str) -> Any:
    """The object ``module:attr`` names, imported now. The built-in tuners live in
    :mod:`mas_rukf_env.agents`, which stands above this table (its ``registry`` imports it): the
    table holds their paths as data and no import statement of this package names ``agents``."""
    mod, _, attr = path.partition(":")
    return getattr(importlib.import_module(mod), attr)


def _lazy(path: str) -> Callable[[], Any]:
    """A factory that imports ``module:attr`` when first called (the registry imports no tuner)."""
    attr = path.partition(":")[2]

    def factory() -> Any:
        return load_path(path)()

    factory.__qualname__ = factory.__name__ = attr
    return factory


FIXED_CELL_TUNER = "mas_rukf_env.agents.baselines:FixedCellTuner"
"""The class of the pattern ``fixed:i,j`` (called with the cell ``(i, j)``)."""


def _builtin(name: str, path: str, mode: str, family: str, description: str) -> TunerEntry:
    return TunerEntry(name, _lazy(path), mode, family, description, "built-in")


# the built-in tuners: name -> entry; each takes its default arguments
BUILTIN: dict[str, TunerEntry] = {
    e.name: e
    for e in (
        _builtin(
            "rukf",
            "mas_rukf_env.agents.tabular_q:TabularQTuner",
            "move",
            "baseline",
            "the env twin of the compiled estimator rukf: the grid Q-learner of Algorithm 1, "
            "untrained (safe or literal wiring as cfg.tuning says); built only where a tuner "
            "object is needed (make_tuner, mas-rukf dataset), simulate() runs the compiled rukf",
        ),
        _builtin(
            "tabular-q",
            "mas_rukf_env.agents.tabular_q:TabularQTuner",
            "move",
            "baseline",
            "the same learner run through the env by simulate() (mas-rukf reproduce: warm-started tables)",
        ),
        _builtin(
            "heuristic",
            "mas_rukf_env.agents.heuristic:NisBandTuner",
            "move",
            "baseline",
            "NIS band on Q + covariance-matched R",
        ),
        _builtin(
            "random",
            "mas_rukf_env.agents.baselines:RandomTuner",
            "move",
            "baseline",
            "a random walk over the grid (seed 0)",
        ),
        _builtin(
            "nearest-oracle",
            "mas_rukf_env.agents.baselines:NearestOracleTuner",
            "cell",
            "baseline (privileged)",
            "the cell nearest the episode's true noise, set at once",
        ),
    )
}
_REGISTERED: dict[str, TunerEntry] = {}  # register_tuner and the entry points loaded so far


def register_tuner(
    name: str,
    factory: Callable[[], Any],
    action_mode: str | None = None,
    *,
    family: str = "user",
    description: str = "",
    replace: bool = False,
) -> TunerEntry:
    """Make ``factory`` (a zero-argument callable returning a fresh tuner) usable by ``name``
    everywhere a tuner name is taken: ``simulate(cfg, name)``, ``mas-rukf simulate --estimator
    name``, ``evaluate``, ``reproduce``, ``benchmark``, ``dataset``.

    ``action_mode``: ``"move"``, ``"cell"`` or ``"continuous"``; ``None`` (default): the tuner's
    ``action_mode`` attribute, else ``"move"``. A built-in name, a name the commands reserve
    (:data:`RESERVED`) or one already registered (unless ``replace``) is a ``ValueError``.
    Registration lasts for this process (see the module docstring for worker processes).
    """
    if action_mode is not None:
        from .envs.base import ACTION_MODES

        if action_mode not in ACTION_MODES:
            raise ValueError(f"action_mode={action_mode!r}: must be one of {list(ACTION_MODES)} or None")
    return _plugins.register(
        "tuner",
        name,
        factory,
        lambda n: n in BUILTIN or n in RESERVED,
        "name",
        _REGISTERED,
        replace,
        lambda n: TunerEntry(n, factory, action_mode, str(family), str(description), "register_tuner"),
    )


def find_tuner(name: Any) -> TunerEntry | None:
    """The :class:`TunerEntry` of ``name``, ``None`` when the registry has none; an entry point
    of that name is loaded (and a :class:`~mas_rukf_env._plugins.PluginError` if it fails)."""
    return _plugins.find_entry(
        name,
        BUILTIN,
        _REGISTERED,
        GROUP,
        "a zero-argument callable returning a tuner",
        lambda factory, source: TunerEntry(
            name, factory, None, "user", getattr(factory, "__doc__", None) or "", source
        ),
        RESERVED,
    )


def is_tuner(name: Any) -> bool:
    """Deprecated: ``mas_rukf_env.resolve(name)`` says what a name is. Whether ``name`` is a
    registered tuner name (``rukf``, the compiled estimator's twin, included; not ``fixed:i,j``)."""
    _deprecated("is_tuner(name)", "mas_rukf_env.resolve(name)")
    return find_tuner(name) is not None


def tuner_names(plugins: bool = True) -> tuple[str, ...]:
    """Every tuner name: the built-in ones, the registered ones, the entry points' (``plugins``;
    read, not imported) and the pattern ``fixed:i,j``, in that order."""
    return (*_plugins.registry_names(BUILTIN, _REGISTERED, GROUP, plugins, RESERVED), *PATTERNS)


def tuner_entry(name: str, arg: str = "name") -> TunerEntry:
    """The :class:`TunerEntry` of ``name``; a ``ValueError`` naming the argument ``arg`` and
    listing the names when there is none."""
    entry = find_tuner(name)
    if entry is None:
        raise ValueError(f"{arg}={name!r}: not a tuner name; must be one of {', '.join(tuner_names())}")
    return entry


def make_tuner(name: str, arg: str = "name") -> tuple[Any, str]:
    """Deprecated: :func:`mas_rukf_env.resolver.make_tuner` (also ``mas_rukf_env.agents.make_tuner``)."""
    _deprecated("mas_rukf_env.tuners.make_tuner", "mas_rukf_env.resolver.make_tuner")
    if isinstance(name, str) and name.startswith("fixed:"):
        entry: TunerEntry | None = fixed_cell_twin(
            name, parse_cell(name, name[len("fixed:") :], "fixed:i,j", arg)
        )
    else:
        entry = find_tuner(name)
    if entry is None:
        raise ValueError(not_a_tuner(name, arg))
    return entry.make()
