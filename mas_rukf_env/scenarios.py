"""Named scenario presets (data) and ``get_scenario(name, **overrides)``.

``paper/*`` are the paper's literal parameters (Section IV). ``default/*`` are the same system
with the grid, noise levels and learner settings under which the covariance-tuning question is
meaningful (see ``docs/modelling.md``). Every preset exists with both measurement models:
append ``+range-bearing`` to a name (``default/uncertain-dynamics+range-bearing``).

Overrides use ``section__field`` keys (``tuning__period=10``, ``measurement__model="range-bearing"``)
or whole sections (``grid=GridConfig(...)``).
"""

from __future__ import annotations

import dataclasses
import difflib
from typing import Any

import numpy as np

from .config import (
    EventsConfig,
    FaultConfig,
    GridConfig,
    MeasurementConfig,
    PlantConfig,
    ScenarioConfig,
    TuningConfig,
)
from .errors import UnknownArgumentError

__all__ = ["FINE_RATIO_R_VALUES", "fine_ratio", "get_scenario", "list_scenarios", "register_scenario"]

_FAULTS = {
    "uncertain-dynamics": FaultConfig(mode="none"),
    "comm-uncertainty": FaultConfig(mode="uncertainty"),
    "comm-delay": FaultConfig(mode="delay"),
}

# Range-bearing noise: range std 0.1 m (as the paper's measurement error), bearing std 0.05 rad.
_RB_R = ((1e-2, 0.0), (0.0, 2.5e-3))


def _preset(fault: FaultConfig, name: str, grid: GridConfig, tuning: TuningConfig) -> ScenarioConfig:
    """A preset of the paper's plant with position measurements (R_true = 1e-2 I2)."""
    return ScenarioConfig(
        name=name,
        plant=PlantConfig(),
        measurement=MeasurementConfig(model="position", R_true=((1e-2, 0.0), (0.0, 1e-2))),
        fault=fault,
        grid=grid,
        tuning=tuning,
    )


def _paper(fault: FaultConfig, name: str) -> ScenarioConfig:
    return _preset(
        fault,
        name,
        GridConfig(),  # q*I4, r*I2 with q, r in logspace(-5, 2, 4)
        TuningConfig(mode="literal", period=10, reward="paper", alpha=0.2, gamma=0.9, epsilon=0.1),
    )


def _default(fault: FaultConfig, name: str) -> ScenarioConfig:
    return _preset(
        fault,
        name,
        GridConfig(
            q_values=(1e-4, 1e-3, 1e-2, 1e-1),
            r_values=tuple(float(v) for v in np.logspace(-3, -1.5, 4)),
            Q_shape=((1e-2, 0, 0, 0), (0, 1e-2, 0, 0), (0, 0, 1.0, 0), (0, 0, 0, 1.0)),
            init_cell=(0, 3),
        ),
        TuningConfig(
            mode="safe", period=10, reward="log-ratio", probe="random-move", alpha=0.2, gamma=0.9, epsilon=0.0
        ),
    )


def _range_bearing(cfg: ScenarioConfig) -> ScenarioConfig:
    return dataclasses.replace(
        cfg,
        name=cfg.name + "+range-bearing",
        measurement=dataclasses.replace(cfg.measurement, model="range-bearing", R_true=_RB_R),
        grid=dataclasses.replace(cfg.grid, R_shape=((1.0, 0.0), (0.0, 0.25))),
    )


# Within-episode noise events (docs/modelling.md, "Noise events"): the default/uncertain-dynamics
# system with events that the filters' models do not know about, so that a constant (Q, R) cannot
# be right for the whole episode. Events start after the Table-1 fault (t >= 15 s).
_EVENTS = {
    "sensor-degradation": EventsConfig(
        degradation_windows=2,
        degradation_factor=(10.0, 100.0),
        degradation_duration=(4.0, 10.0),
        degradation_per_agent=True,
        event_earliest=15.0,
    ),
    "measurement-outliers": EventsConfig(
        outliers="contaminated",
        outlier_prob=0.2,
        outlier_sigma=10.0,
        outlier_windows=2,
        outlier_duration=(4.0, 10.0),
        outlier_per_agent=True,
        event_earliest=15.0,
    ),
    "process-bursts": EventsConfig(
        burst_windows=3,
        burst_factor=(1778.0, 5623.0),  # 10^3.25 - 10^3.75
        burst_duration=(2.0, 5.0),
        burst_per_agent=False,
        event_earliest=15.0,
    ),
}


# A non-degenerate alternative to the default grid (docs/benchmark.md, "The grid's q/r
# degeneracy"): the estimate depends on q/r only, so on the default grid (q in whole decades,
# r in half decades) cells (i, j) and (i + 1, j + 2) are the same estimator and the 16 cells hold
# 10 distinct ratios. With r in quarter decades every cell has its own ratio: 16 distinct ratios,
# log10(q/r) from -2.25 to +1.5 in steps of 0.25 (q moves by a decade, r by a quarter decade).
FINE_RATIO_R_VALUES = tuple(float(v) for v in np.logspace(-2.5, -1.75, 4))


def fine_ratio(cfg: ScenarioConfig) -> ScenarioConfig:
    """``cfg`` on the non-degenerate grid: the same q values, r in quarter decades
    (:data:`FINE_RATIO_R_VALUES`); presets ``default/*+fine-ratio``."""
    return dataclasses.replace(
        cfg, name=cfg.name + "+fine-ratio", grid=dataclasses.replace(cfg.grid, r_values=FINE_RATIO_R_VALUES)
    )


def _with_events(events: EventsConfig, name: str) -> ScenarioConfig:
    return dataclasses.replace(_default(FaultConfig(mode="none"), name), events=events)


_PRESETS: dict[str, ScenarioConfig] = {}
for _fname, _fault in _FAULTS.items():
    for _family, _make in (("paper", _paper), ("default", _default)):
        _cfg = _make(_fault, f"{_family}/{_fname}")
        _PRESETS[_cfg.name] = _cfg
        _PRESETS[_cfg.name + "+range-bearing"] = _range_bearing(_cfg)
for _ename, _events in _EVENTS.items():
    _cfg = _with_events(_events, f"default/{_ename}")
    _PRESETS[_cfg.name] = _cfg
    _PRESETS[_cfg.name + "+range-bearing"] = _range_bearing(_cfg)
for _name in [n for n in _PRESETS if n.startswith("default/") and "+" not in n]:
    _PRESETS[_name + "+fine-ratio"] = fine_ratio(_PRESETS[_name])

# The benchmark's tasks (docs/benchmark.md, v2): the default presets with nothing to memorise.
# With domain randomisation on, each episode draws its Table-1 switch times and a time shift of
# the disturbance and the communication faults (RandomizationConfig.random_times), and the
# events may start from 5 s on instead of after the fixed 15 s fault, so that neither the clock
# nor a count of decisions tells a tuner when the dynamics fault or an event comes.
#
# On the stationary control the switches are its only non-stationarity, so there they are spread
# over the whole horizon (first in 2-30 s, then 3-12 s apart, so the last one comes anywhere from
# 8 s to past the 50 s end): with every switch before 34 s (the other tasks' ranges) the end of
# every episode was quiet and a clock-keyed schedule fitted on the scan gained +4.4 % over the
# best constant there, against +0.2 % with the spread times (docs/benchmark.md). On the event
# tasks the clock already gains nothing (-0.4 % and below), so their ranges stay those of v2's
# first release and their reference rows and shipped agents stay valid.
BENCH_TASKS = ("sensor-degradation", "measurement-outliers", "process-bursts", "uncertain-dynamics")
BENCH_EVENT_EARLIEST = 5.0
BENCH_TIMING: dict[str, dict[str, tuple[float, float]]] = {
    "uncertain-dynamics": {"switch_first": (2.0, 30.0), "switch_gap": (3.0, 12.0)},
}
"""Per-task RandomizationConfig timing ranges (s) that differ from the field defaults."""


def _bench(cfg: ScenarioConfig, name: str) -> ScenarioConfig:
    ev = cfg.events
    if ev.enabled or ev.process_events:
        ev = dataclasses.replace(ev, event_earliest=BENCH_EVENT_EARLIEST)
    rc, timing = cfg.randomization, BENCH_TIMING.get(name.removeprefix("bench/"), {})
    rnd = dataclasses.replace(
        rc,
        random_times=True,
        switch_first=timing.get("switch_first", rc.switch_first),
        switch_gap=timing.get("switch_gap", rc.switch_gap),
    )
    return dataclasses.replace(cfg, name=name, events=ev, randomization=rnd)


for _task in BENCH_TASKS:
    _PRESETS[f"bench/{_task}"] = _bench(_PRESETS[f"default/{_task}"], f"bench/{_task}")


def register_scenario(cfg: ScenarioConfig, name: str | None = None) -> None:
    """Add a preset under ``name`` (default ``cfg.name``) so that every front end can use it."""
    key = name or cfg.name
    if not isinstance(cfg, ScenarioConfig):
        raise ValueError(f"cfg={cfg!r}: must be a ScenarioConfig")
    _PRESETS[key] = dataclasses.replace(cfg, name=key)


def list_scenarios() -> list[str]:
    """Names of all presets."""
    return sorted(_PRESETS)


def get_scenario(name: str | ScenarioConfig, **overrides: Any) -> ScenarioConfig:
    """A preset by name with overrides applied (``section__field=value`` or ``section=Config``).

    Raises ``KeyError`` for an unknown name (with the closest names),
    :class:`~mas_rukf_env.errors.UnknownArgumentError` (a ``TypeError`` and a ``ValueError``) for
    an unknown override key and ``ValueError`` for a bad value.

    Names added with :func:`register_scenario` exist in the registering process only: a worker
    started with ``spawn`` (``AsyncVectorEnv(..., context="spawn")``, Ray, ``multiprocessing``)
    does not know them; give such workers the ``ScenarioConfig`` itself
    (``scenario=get_scenario("my/name")``), which pickles.
    """
    if isinstance(name, ScenarioConfig):
        cfg = name
    else:
        if name not in _PRESETS:
            close = difflib.get_close_matches(str(name), list(_PRESETS), n=3, cutoff=0.3)
            hint = f"; did you mean {close}?" if close else f"; known: {list_scenarios()}"
            raise KeyError(
                f"unknown scenario {name!r}{hint} (a scenario added with register_scenario() exists only "
                "in the process that registered it: pass the ScenarioConfig itself, "
                "scenario=mre.get_scenario(name), to envs built in spawned workers)"
            )
        cfg = _PRESETS[name]
    sections: dict[str, dict[str, Any]] = {}
    top: dict[str, Any] = {}
    section_names = {f.name for f in dataclasses.fields(ScenarioConfig)}
    for key, value in overrides.items():
        if "__" in key:
            sec, fld = key.split("__", 1)
            if sec not in section_names or sec == "name":
                raise UnknownArgumentError(
                    f"override {key}={value!r}: unknown section {sec!r} (sections: {sorted(section_names - {'name'})})"
                )
            sub = getattr(cfg, sec)
            if fld not in {f.name for f in dataclasses.fields(sub)}:
                raise UnknownArgumentError(
                    f"override {key}={value!r}: {type(sub).__name__} has no field {fld!r}"
                )
            sections.setdefault(sec, {})[fld] = value
        elif key in section_names:
            top[key] = value
        else:
            # Python's own wording (TorchRL's GymEnv matches "unexpected keyword argument 'frameskip'")
            raise UnknownArgumentError(
                f"got an unexpected keyword argument {key!r} ({key}={value!r}): neither an argument of "
                f"the environment nor a scenario override ('section__field', sections: "
                f"{sorted(section_names - {'name'})})"
            )
    for sec, vals in sections.items():
        base = top.get(sec, getattr(cfg, sec))
        top[sec] = dataclasses.replace(base, **vals)
    return dataclasses.replace(cfg, **top) if top else cfg
