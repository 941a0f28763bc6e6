"""From a tuner spec on the command line to an :class:`Entry` the workers can run.

A spec is a built-in name (a compiled estimator such as ``rukf``, ``fixed:i,j``, a tuner of the
registry, ``event-oracle``, the open-loop ``v1-schedule`` / ``clock-schedule``), a trained run
folder (evaluated on its own task), a shipped reference agent folder, or a ``module:callable``
factory. Every spec is checked here, in the parent, so that a bad one fails in one line before
the first episode.
"""

from __future__ import annotations

import importlib
import os
import re
from dataclasses import dataclass
from typing import Any

from .tasks import TASKS, task_config

__all__ = [
    "BEST",
    "CEILING",
    "CLOCK",
    "DERIVED",
    "EVENT_ORACLE",
    "HINDSIGHT",
    "RUKF",
    "V1",
    "Entry",
    "compiled_estimators",
    "load_factory",
    "resolve_tuners",
    "tuned_entries",
]

BEST = "best-constant"
HINDSIGHT = "hindsight-best"
EVENT_ORACLE = "event-oracle"
CEILING = "ceiling"  # per episode, the better of HINDSIGHT and EVENT_ORACLE (computed, not run)
RUKF = "rukf"
V1 = "v1-schedule"
CLOCK = "clock-schedule"
DERIVED = (BEST, HINDSIGHT, CEILING)
"""Computed from the fixed-cell rows (and the event oracle's), never run on their own."""
_FACTORY = re.compile(r"^[A-Za-z_][\w.]*:[A-Za-z_]\w*$")
_PRIVILEGED_SIMULATE = ("oracle",)


@dataclass(frozen=True)
class Entry:
    """One tuner to evaluate. ``kind``: ``simulate`` (a compiled estimator, ``fixed:i,j`` included),
    ``policy`` (a registered tuner), ``event`` (the event oracle), ``schedule`` (an open-loop
    schedule), ``factory`` (module:callable), ``run`` (a trained run or shipped agent folder;
    ``learn`` for tabular Q). ``privileged`` entries read the truth: they get the env itself."""

    label: str
    family: str
    kind: str
    spec: str
    train_seed: int = -1
    task: str | None = None  # a run folder is evaluated on its own task only
    learn: bool | None = None
    privileged: bool = False
    overrides: tuple[tuple[str, Any], ...] = ()  # a tuned baseline's setting (get_scenario keys)


def compiled_estimators() -> tuple[str, ...]:
    """The estimator names ``simulate`` runs compiled, the cell forms as ``fixed:i,j``
    (:func:`mas_rukf_env.resolver.estimator_names`)."""
    from mas_rukf_env.resolver import estimator_names

    return estimator_names(plugins=False)[0]


def _resolve(spec: str) -> Any:
    """:func:`mas_rukf_env.resolver.lookup` of ``spec`` against the suite's grid: ``None`` for a
    spec that is no estimator or tuner name (a malformed cell form is a ``ValueError``)."""
    from mas_rukf_env.resolver import lookup

    return lookup(spec, task_config(TASKS[0], "train"), "tuner")


def tuned_entries(
    picks: dict[str, dict[str, str]], family: str = "baseline (tuned on the scan)"
) -> list[Entry]:
    """Entries of baselines whose setting was chosen per task on training episodes: ``picks``
    maps a label to ``{task: compiled estimator}`` (``"huber (tuned)": {"bench/...": "huber:2,2"}``)
    or to ``{task: {"estimator": ..., "overrides": {key: value}}}`` (``get_scenario`` keys such
    as ``sage_husa__b``); each runs on its task only."""
    out = []
    for label, per_task in picks.items():
        for task, pick in per_task.items():
            spec = pick if isinstance(pick, str) else pick["estimator"]
            raw: dict[str, Any] = {} if isinstance(pick, str) else dict(pick.get("overrides", {}))
            ov = {k: tuple(v) if isinstance(v, list) else v for k, v in raw.items()}
            if task not in TASKS:
                raise ValueError(f"tuned baseline {label!r}: {task!r} is not a task of the suite")
            found = _resolve(spec) if isinstance(spec, str) else None
            if found is None or not found.compiled:
                raise ValueError(f"tuned baseline {label!r}: {spec!r} is not a compiled estimator")
            task_config(task, "train", tuple(ov.items()))  # a bad override fails now
            out.append(Entry(label, family, "simulate", spec, task=task, overrides=tuple(sorted(ov.items()))))
    return out


def load_factory(spec: str) -> Any:
    """The callable of a ``module:callable`` spec; a ``ValueError`` of one line otherwise."""
    mod, _, name = spec.partition(":")
    try:
        fn = getattr(importlib.import_module(mod), name)
    except Exception as e:  # an import error, or the module itself raising
        raise ValueError(f"tuner {spec!r}: cannot import it ({type(e).__name__}: {e})") from None
    if not callable(fn):
        raise ValueError(f"tuner {spec!r}: not callable")
    return fn


def make_factory_tuner(spec: str) -> Any:
    """``spec``'s tuner, built; its failure as a one-line ``ValueError`` naming the spec."""
    fn = load_factory(spec)
    try:
        tuner = fn()
    except Exception as e:
        raise ValueError(f"tuner {spec!r}: its factory raised {type(e).__name__}: {e}") from None
    if not (hasattr(tuner, "reset") and hasattr(tuner, "act")):
        raise ValueError(f"tuner {spec!r}: the factory returned {tuner!r}, which has no reset(env) and act()")
    return tuner


def _run_entries(d: str, notes: list[str]) -> list[Entry]:
    from ..learn.train import load_run, run_status
    from .agents import is_agent, load_agent

    if is_agent(d):
        run: Any = load_agent(d)
    else:
        status, why = run_status(d)
        if status != "complete":
            raise ValueError(f"{d}: not a finished run ({status}: {why})")
        run = load_run(d)
    if run.overrides or run.args.scenario not in TASKS:
        what = f"overrides {run.overrides}" if run.overrides else f"scenario {run.args.scenario!r}"
        notes.append(f"skipped {d}: trained with {what}, not a task of the suite as it is")
        return []
    if run.args.reward_mode == "error":
        fam, priv = "learner (privileged reward)", False  # a privileged reward, deployable observations
    else:
        fam, priv = "learner", False
    if run.args.algo == "tabular-q":
        return [
            Entry(f"{run.label} ({m})", fam, "run", d, run.args.seed, run.args.scenario, m == "online", priv)
            for m in ("frozen", "online")
        ]
    return [Entry(run.label, fam, "run", d, run.args.seed, run.args.scenario, None, priv)]


def resolve_tuners(
    specs: tuple[str, ...] | list[str], runs_dir: str | None = None, notes: list[str] | None = None
) -> list[Entry]:
    """The :class:`Entry` list of tuner specs and of every finished run under ``runs_dir``; an
    unknown spec is a ``ValueError`` naming it; an off-suite run is skipped with a line in
    ``notes``."""
    notes = [] if notes is None else notes
    out: list[Entry] = []
    for spec in specs:
        if not isinstance(spec, str) or not spec:
            raise ValueError(f"tuner {spec!r}: must be a non-empty string")
        if spec in DERIVED:
            raise ValueError(
                f"tuner {spec!r}: computed from the reference's fixed-cell rows on every run, not run on its own"
            )
        if spec == EVENT_ORACLE:
            out.append(Entry(spec, "ceiling (privileged)", "event", spec, privileged=True))
            continue
        if spec in (V1, CLOCK):
            out.append(Entry(spec, "open-loop", "schedule", spec))
            continue
        found = _resolve(spec)
        # a fixed:i,j named here is a baseline of the board; the scan's own rows are "constant"
        if found is not None and found.compiled:
            priv = spec in _PRIVILEGED_SIMULATE
            out.append(
                Entry(spec, "ceiling (privileged)" if priv else "baseline", "simulate", spec, privileged=priv)
            )
        elif found is not None:  # a tuner of the registry: heuristic, ..., a plugin's
            fam = str(found.family)
            priv = "privileged" in fam
            out.append(Entry(spec, "ceiling (privileged)" if priv else fam, "policy", spec, privileged=priv))
        elif os.path.isdir(spec):
            out.extend(_run_entries(spec, notes))
        elif _FACTORY.match(spec):
            tuner = make_factory_tuner(spec)  # fails now, in one line, not in a worker
            priv = bool(getattr(tuner, "privileged", False))
            out.append(Entry(spec, "user (privileged)" if priv else "user", "factory", spec, privileged=priv))
        else:
            raise ValueError(
                f"tuner {spec!r}: not a built-in name ({', '.join((*compiled_estimators(), EVENT_ORACLE, V1, CLOCK))}), "
                "a registered tuner, a run folder or a module:callable factory"
            )
    if runs_dir is not None:
        if not os.path.isdir(runs_dir):
            raise ValueError(f"runs_dir={runs_dir!r}: not a folder")
        from ..learn.train import run_status
        from .agents import is_agent

        for name in sorted(os.listdir(runs_dir)):
            d = os.path.join(runs_dir, name)
            if is_agent(d) or (
                os.path.exists(os.path.join(d, "config.json")) and run_status(d)[0] == "complete"
            ):
                out.extend(_run_entries(d, notes))
    labels = [(e.label, e.train_seed, e.task) for e in out]
    dup = {x for x in labels if labels.count(x) > 1}
    if dup:
        raise ValueError(f"tuners given twice: {sorted(str(d[0]) for d in dup)}")
    return out
