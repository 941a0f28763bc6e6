"""One resolver: what an estimator or tuner name is, decided in one place.

:func:`resolve` reads a name once and returns a frozen :class:`Resolved` that says what it is.
Every command that takes a name asks it: ``simulate``, ``simulate_many``, ``mas-rukf simulate``,
``evaluate``, ``reproduce``, ``benchmark`` and ``dataset`` (through :func:`make_tuner`).

The rule, in the order it is applied:

1. **A compiled estimator**, a row of :data:`mas_rukf_env.modes.ESTIMATORS`: a plain name
   (``nominal``, ``oracle``, ``aukf``, ``sage-husa``, ``vb-akf``, ``imm``, ``mmae``, ``rukf``)
   or a cell form (``fixed:i,j``, ``huber:i,j``, ``aukf@i,j``, ``sage-husa@i,j``,
   ``vb-akf@i,j``) with the integers of a grid cell. ``simulate`` runs it as one compiled call
   per episode. A name that starts like a cell form but has no two integers after it is a
   ``ValueError`` (``fixed:a,1``), never a tuner.
2. **A tuner of the registry** (:mod:`mas_rukf_env.tuners`: the built-in ``tabular-q``,
   ``heuristic``, ``random``, ``nearest-oracle``, a name given to
   :func:`~mas_rukf_env.register_tuner`, an entry point): ``simulate`` runs it through the
   PettingZoo env in its action mode.

So ``"rukf"`` is the compiled Algorithm 1 everywhere a name is run. Two compiled estimators also
have an **env twin**, the same algorithm as a tuner object (:attr:`Resolved.tuner`): ``rukf``'s
is the registry's ``rukf`` entry (the :class:`~mas_rukf_env.agents.TabularQTuner` of
``cfg.tuning``, ``"move"``; the env-run learner under its own name is ``tabular-q``), and
``fixed:i,j``'s the :class:`~mas_rukf_env.agents.FixedCellTuner` on (i, j), ``"cell"``. A twin
is built only where a tuner object is needed (:func:`make_tuner`: ``mas-rukf dataset``, which
records the env's filter internals, and ``mas_rukf_env.agents.make_tuner``); the tests hold
``rukf``'s twin to the compiled episode.

A registered tuner cannot take a compiled estimator's name (:data:`mas_rukf_env.tuners.RESERVED`),
so the two kinds never overlap.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

from . import tuners
from .config import ScenarioConfig
from .modes import ADAPTIVE_FILTERS, ESTIMATORS, Mode

__all__ = ["TUNER", "Resolved", "estimator_names", "is_registry_tuner", "lookup", "make_tuner", "resolve"]

TUNER = "tuner"
"""The :attr:`Resolved.kind` of a registry tuner."""

# the plain compiled names, and the cell forms by their prefix ("fixed:" -> the fixed:i,j row)
_PLAIN = {m.name: m for m in ESTIMATORS if not m.name.endswith("i,j")}
_CELL_FORMS = {m.name[:-3]: m for m in ESTIMATORS if m.name.endswith("i,j")}


@dataclass(frozen=True)
class Resolved:
    """What a name is (see the module docstring for the rule).

    ``kind``: the compiled estimator (``"nominal"``, ``"oracle"``, ``"fixed"``, ``"huber"``,
    ``"aukf"``, ``"sage-husa"``, ``"vb-akf"``, ``"imm"``, ``"mmae"``, ``"rukf"``) or
    :data:`TUNER`. ``cell``: the grid cell of a cell form (``fixed:1,2`` -> ``(1, 2)``), else
    ``None``. ``estimator``: the :data:`~mas_rukf_env.modes.ESTIMATORS` row of a compiled name
    (``fixed:i,j`` for ``fixed:1,2``), ``None`` for a tuner. ``tuner``: the registry entry of a
    tuner, the env twin of ``rukf`` and ``fixed:i,j``, ``None`` for the other compiled ones
    (not compared: two records of one name are equal).
    """

    name: str
    kind: str
    cell: tuple[int, int] | None = None
    estimator: Mode | None = None
    tuner: tuners.TunerEntry | None = field(default=None, compare=False)

    @property
    def compiled(self) -> bool:
        """Whether ``simulate`` runs the name as one compiled call (else through the env)."""
        return self.estimator is not None

    @property
    def action_mode(self) -> str | None:
        """The env's action mode of the tuner (``None``: the tuner's own attribute, or no tuner)."""
        return None if self.tuner is None else self.tuner.action_mode

    @property
    def family(self) -> str | None:
        """The registry family of the tuner (``"baseline"``, ``"user"``, ...), ``None`` if none."""
        return None if self.tuner is None else self.tuner.family

    def check(self, cfg: ScenarioConfig, arg: str = "estimator") -> Resolved:
        """``self``, after checking that its cell lies in ``cfg``'s grid."""
        if self.cell is not None:
            C, D = cfg.grid.shape
            i, j = self.cell
            if not (0 <= i < C and 0 <= j < D):
                raise ValueError(f"{arg}={self.name!r}: cell outside the {C}x{D} grid")
        return self

    def kernel(self, cfg: ScenarioConfig) -> tuple[ScenarioConfig, str]:
        """The config the compiled episode runs and its kernel kind, after :meth:`check`: an
        adaptive filter's cell is its ``start_cell``; ``huber:i,j`` is ``fixed`` with
        ``cfg.robust.update = "huber"``."""
        if self.estimator is None:
            raise ValueError(f"{self.name!r}: a tuner, not a compiled estimator")
        self.check(cfg)
        if self.kind in ADAPTIVE_FILTERS and self.cell is not None:
            section = ADAPTIVE_FILTERS[self.kind].config
            return replace(cfg, **{section: replace(getattr(cfg, section), start_cell=self.cell)}), self.kind
        if self.kind == "huber":
            return replace(cfg, robust=replace(cfg.robust, update="huber")), "fixed"
        return cfg, self.kind

    def make_tuner(self, arg: str = "name") -> tuple[Any, str]:
        """A fresh tuner object and its action mode: the registry's, or the env twin of a
        compiled estimator; a ``ValueError`` listing the tuner names for a name with neither."""
        if self.tuner is None:
            raise ValueError(tuners.not_a_tuner(self.name, arg))
        return self.tuner.make()


def lookup(name: Any, cfg: ScenarioConfig | None = None, arg: str = "estimator") -> Resolved | None:
    """:func:`resolve`, or ``None`` for a name that is neither a compiled estimator nor a tuner
    (a malformed cell form and a cell outside ``cfg``'s grid are still a ``ValueError``)."""
    if not isinstance(name, str):
        return None
    if name in _PLAIN:
        mode = _PLAIN[name]
        twin = tuners.BUILTIN["rukf"] if name == "rukf" else None
        return Resolved(name, name, None, mode, twin)
    for prefix, mode in _CELL_FORMS.items():
        if name.startswith(prefix):
            cell = tuners.parse_cell(name, name[len(prefix) :], mode.name, arg)
            kind = prefix[:-1]
            twin = tuners.fixed_cell_twin(name, cell) if kind == "fixed" else None
            found = Resolved(name, kind, cell, mode, twin)
            return found if cfg is None else found.check(cfg, arg)
    entry = tuners.find_tuner(name)
    return None if entry is None else Resolved(name, TUNER, None, None, entry)


def is_registry_tuner(name: Any) -> bool:
    """Whether ``name`` resolves to a tuner of the registry (``simulate`` runs it through the
    env); ``False`` for a compiled estimator's name, a malformed one and any other value. The
    ``accept`` test of the commands' ``--baselines`` / ``--estimators`` choices."""
    try:
        found = lookup(name)
    except ValueError:
        return False
    return found is not None and not found.compiled


def estimator_names(plugins: bool = True) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """``(compiled, tuners)``: the compiled estimators' names (the cell forms as ``fixed:i,j``)
    and the names ``simulate`` runs as a registry tuner (``plugins``: the entry points' too, read
    and not imported)."""
    compiled = ESTIMATORS.names
    names = tuple(n for n in tuners.tuner_names(plugins) if n not in compiled and n not in _PLAIN)
    return compiled, names


def resolve(name: Any, cfg: ScenarioConfig | None = None, arg: str = "estimator") -> Resolved:
    """What ``name`` is: a :class:`Resolved` (the rule: the module docstring).

    With ``cfg``, a cell form's cell is checked against ``cfg.grid``. ``arg`` names the caller's
    argument in the errors. An unknown name is a ``ValueError`` that lists the valid names.
    Looking a name up imports the entry point of that name, if a distribution declares one.
    """
    found = lookup(name, cfg, arg)
    if found is None:
        compiled, names = estimator_names()
        raise ValueError(
            f"{arg}={name!r}: must be a compiled estimator ({', '.join(compiled)}), a tuner "
            f"({', '.join(names)}) or a policy object"
        )
    return found


def make_tuner(name: Any, arg: str = "name") -> tuple[Any, str]:
    """A fresh tuner object for ``name`` and the action mode of the env it runs in: the
    registry's tuner, or the env twin of ``rukf`` / ``fixed:i,j``. Any other name is a
    ``ValueError`` naming ``arg`` and listing the tuner names. The cell of ``fixed:i,j`` is
    checked against the grid at ``reset(env)``."""
    found = lookup(name, None, arg)
    if found is None:
        raise ValueError(tuners.not_a_tuner(name, arg))
    return found.make_tuner(arg)
