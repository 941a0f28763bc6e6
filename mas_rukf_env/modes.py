"""The mode registries: one table per axis of variation of the simulated system.

Besides the tuners (:mod:`mas_rukf_env.tuners`) and the reward modes
(:mod:`mas_rukf_env.reward_modes`), five axes are picked by name in a config or on the command
line. Each entry (:class:`Mode`) holds the name, the integer code the compiled kernel reads (the
``layout`` constants; ``None`` where the kernel needs none), the config class that holds its
parameters, the function or section that implements it, and a description:

* :data:`SENSORS`: ``MeasurementConfig.model``, the measurement model;
* :data:`FILTER_MODELS`: ``PlantConfig.filter_model``, the dynamics the filters assume;
* :data:`FAULT_MODES`: ``FaultConfig.mode``, the communication fault;
* :data:`ADAPTIVE_FILTERS`: the adaptive output filters (``simulate(cfg, "sage-husa")``), the
  kernel's ``SimState.adapt``;
* :data:`MULTIPLE_MODEL`: the multiple-model output filters (``simulate(cfg, "imm")``), the
  kernel's ``SimState.bank_*``;
* :data:`ESTIMATORS`: the estimators ``simulate()`` runs as one compiled call per episode
  (every other estimator name is a tuner of :mod:`mas_rukf_env.tuners`).

Every name list of the package is derived from these tables: the configs' validation, the
kernel codes of :mod:`mas_rukf_env.core.sim`, ``simulate``'s compiled estimators, the reserved
tuner names, the default rows of ``mas-rukf evaluate``, ``reproduce`` and ``benchmark``, and
their ``--help``. :func:`markdown` renders them for the docs (``docs/architecture.md`` carries
the table; a test holds it equal).

These axes are closed: a new entry needs its compiled implementation in the kernel, so it is
added here, not from a plugin (``docs/architecture.md`` lists the files to touch).
"""

from __future__ import annotations

import collections
from collections.abc import Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from . import config_adaptive as CA
from .core import layout as L

__all__ = [
    "ADAPTIVE_FILTERS",
    "AXES",
    "ESTIMATORS",
    "FAULT_MODES",
    "FILTER_MODELS",
    "MULTIPLE_MODEL",
    "SENSORS",
    "AdaptiveFilter",
    "AdaptiveSettings",
    "Axis",
    "Mode",
    "adaptive_settings",
    "markdown",
]


@dataclass(frozen=True)
class Mode:
    """One entry of an axis: ``code`` is the kernel's integer (``None``: not a kernel code),
    ``config`` the config section (``"ScenarioConfig.field"``) its parameters live in,
    ``implementation`` where it is computed."""

    name: str
    code: int | None
    config: str
    implementation: str
    description: str


@dataclass(frozen=True)
class Axis:
    """The entries of one axis, in their documented order; ``field`` is what selects them."""

    name: str
    field: str
    entries: tuple[Mode, ...]

    def __post_init__(self) -> None:
        names = [m.name for m in self.entries]
        if len(set(names)) != len(names):
            raise ValueError(f"axis {self.name}: duplicate names in {names}")

    def __iter__(self) -> Iterator[Mode]:
        return iter(self.entries)

    def __contains__(self, name: object) -> bool:
        return any(m.name == name for m in self.entries)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(m.name for m in self.entries)

    def __getitem__(self, name: str) -> Mode:
        for m in self.entries:
            if m.name == name:
                return m
        raise KeyError(f"{self.field}={name!r}: must be one of {', '.join(self.names)}")

    def code(self, name: str) -> int:
        """The kernel code of ``name`` (``KeyError`` with the valid names if it has none)."""
        code = self[name].code
        if code is None:
            raise KeyError(f"{self.field}={name!r} has no kernel code")
        return code

    def codes(self) -> dict[str, int]:
        """``{name: code}`` for the entries with a kernel code."""
        return {m.name: m.code for m in self.entries if m.code is not None}


SENSORS = Axis(
    "sensors",
    "measurement.model",
    (
        Mode(
            "position",
            L.POSITION,
            "measurement",
            "core.ukf.measure_h, core.lanes (vectorised)",
            "y = (p_x, p_y)",
        ),
        Mode(
            "linear",
            L.LINEAR,
            "measurement",
            "core.ukf.measure_h, core.lanes",
            "y = H [x; v] with measurement.H",
        ),
        Mode(
            "range-bearing",
            L.RANGE_BEARING,
            "measurement",
            "core.ukf.measure_h (scalar lanes)",
            "range and bearing from the origin; residuals wrapped, means circular",
        ),
    ),
)

FILTER_MODELS = Axis(
    "filter models",
    "plant.filter_model",
    (
        Mode(
            "nominal",
            L.FM_NOMINAL,
            "plant",
            "core.plant.stage_inputs",
            "the nominal plant (Table 1, row 1) at every step",
        ),
        Mode(
            "true",
            L.FM_TRUE,
            "plant",
            "core.plant.stage_inputs",
            "the true, switching plant (Table 1's rows)",
        ),
        Mode(
            "kinematic",
            L.FM_KINEMATIC,
            "plant",
            "core.plant.stage_inputs",
            "a double integrator (no plant model)",
        ),
    ),
)

FAULT_MODES = Axis(
    "fault modes",
    "fault.mode",
    (
        Mode("none", L.FAULT_NONE, "fault", "-", "perfect communication"),
        Mode(
            "uncertainty",
            L.FAULT_UNCERTAINTY,
            "fault",
            "core.faults.fault_value",
            "multiplicative uncertainty of neighbour data (fault.uncertainty)",
        ),
        Mode(
            "delay",
            L.FAULT_DELAY,
            "fault",
            "core.faults.delayed_read",
            "a real time-varying delay of neighbour data (fault.delay)",
        ),
        Mode(
            "phase",
            L.FAULT_PHASE,
            "fault",
            "core.faults.fault_value",
            "fault.delay read as a phase-shifted multiplicative uncertainty",
        ),
    ),
)


@dataclass(frozen=True)
class AdaptiveFilter(Mode):
    """An :data:`ADAPTIVE_FILTERS` entry: a :class:`Mode` whose ``code`` is the filter's kernel
    code (``SimState.adapt``; this entry is where it is declared, the kernel reads it from here),
    ``config`` the name of its :class:`~mas_rukf_env.config.ScenarioConfig` section and
    ``settings`` that section's frozen, validated dataclass (``start_cell`` included), whose
    ``kernel_params()`` gives the kernel's record of it (a ``NamedTuple``, declared next to the
    settings). ``ScenarioConfig`` takes the section, its type check and its ``start_cell`` grid
    check from here, and ``core/sim.py`` the record (:func:`adaptive_settings`, nested in
    ``AdaptParams.filters`` under the section's name): a new filter's settings need no edit of
    ``config.py``, ``core/layout.py`` or ``core/sim.py``."""

    settings: type


ADAPTIVE_FILTERS = Axis(
    "adaptive filters",
    "estimator",
    (
        AdaptiveFilter(
            "aukf",
            1,  # the kernel's ADAPT_AUKF
            "aukf",
            "core.kernel.run_scenarios (AUKF section)",
            "innovation-window covariance matching of the output filter",
            CA.AUKFConfig,
        ),
        AdaptiveFilter(
            "sage-husa",
            2,  # the kernel's ADAPT_SAGE_HUSA
            "sage_husa",
            "core.adaptive.r_match, q_match",
            "Sage-Husa fading-memory noise estimates",
            CA.SageHusaConfig,
        ),
        AdaptiveFilter(
            "vb-akf",
            3,  # the kernel's ADAPT_VB
            "vb",
            "core.adaptive.vb_iterate",
            "variational-Bayes (inverse-Gamma) measurement noise",
            CA.VBConfig,
        ),
    ),
)
"""The adaptive output filters (:class:`AdaptiveFilter` entries)."""

MULTIPLE_MODEL = Axis(
    "multiple-model filters",
    "estimator",
    (
        Mode(
            "imm",
            L.ADAPT_IMM,
            "bank",
            "core.bank.bank_step",
            "IMM (Blom & Bar-Shalom 1988) over a bank of grid-cell UKFs, Markov switching",
        ),
        Mode(
            "mmae",
            L.ADAPT_MMAE,
            "bank",
            "core.bank.bank_step",
            "MMAE: the bank weighted by innovation likelihoods, no switching",
        ),
    ),
)

ESTIMATORS = Axis(
    "compiled estimators",
    "estimator",
    (
        Mode("nominal", None, "filter", "core.episode.run_episode", "the UKF on the nominal (Q, R)"),
        Mode("oracle", None, "filter", "core.episode.run_episode", "the UKF on the true (Q, R) (privileged)"),
        Mode("fixed:i,j", None, "grid", "core.episode.run_episode", "the UKF on grid cell (i, j)"),
        Mode(
            "huber:i,j",
            None,
            "robust",
            "core.robust.huber_r",
            "Huber M-estimation UKF (Karlgaard & Schaub 2007) on grid cell (i, j)",
        ),
        *(
            Mode(m.name, None, m.config, m.implementation, f"adaptive output filter: {m.description}")
            for m in ADAPTIVE_FILTERS
        ),
        *(
            Mode(
                f"{m.name}@i,j",
                None,
                f"{m.config}.start_cell",
                m.implementation,
                f"{m.name} started from grid cell (i, j)'s Q and R",
            )
            for m in ADAPTIVE_FILTERS
        ),
        *(Mode(m.name, None, m.config, m.implementation, m.description) for m in MULTIPLE_MODEL),
        Mode("rukf", None, "tuning", "core.episode.run_episode", "the paper's RUKF, online tabular Q"),
    ),
)

_codes = [L.ADAPT_NONE, *ADAPTIVE_FILTERS.codes().values(), *MULTIPLE_MODEL.codes().values()]
if len(set(_codes)) != len(_codes):
    raise ValueError(f"the output filters' kernel codes must be distinct (ADAPT_NONE = 0 included): {_codes}")


def _settings_record(entries: Axis) -> Any:
    """The kernel's record of the adaptive filters' settings: a ``NamedTuple`` (what numba
    takes) with one field per entry, named by its config section, holding the section's
    ``kernel_params()``. Built once, here, so that the kernel keeps one compiled signature."""
    return collections.namedtuple("AdaptiveSettings", [m.config for m in entries], module=__name__)  # type: ignore[misc]


if TYPE_CHECKING:  # built from the registry, which mypy cannot follow
    AdaptiveSettings = Any
else:
    AdaptiveSettings = _settings_record(ADAPTIVE_FILTERS)
    AdaptiveSettings.__doc__ = """``AdaptParams.filters``: one field per :data:`ADAPTIVE_FILTERS` entry, named by
its config section (``aukf``, ``sage_husa``, ``vb``), holding the section's ``kernel_params()``."""


def adaptive_settings(cfg: Any) -> Any:
    """The :class:`AdaptiveSettings` of the :class:`~mas_rukf_env.config.ScenarioConfig` ``cfg``
    (``AdaptParams.filters``): every registered filter's ``kernel_params()``."""
    return AdaptiveSettings(*(getattr(cfg, name).kernel_params() for name in AdaptiveSettings._fields))


AXES = (SENSORS, FILTER_MODELS, FAULT_MODES, ADAPTIVE_FILTERS, MULTIPLE_MODEL, ESTIMATORS)


def markdown() -> str:
    """The registries as one markdown table (``docs/architecture.md``)."""
    rows = [
        "| axis | selected by | name | kernel code | config | implementation |",
        "|---|---|---|---|---|---|",
    ]
    for axis in AXES:
        for m in axis:
            code = "-" if m.code is None else str(m.code)
            rows.append(
                f"| {axis.name} | `{axis.field}` | `{m.name}` | {code} | `{m.config}` | {m.implementation} "
                f"| {m.description} |"
            )
    return "\n".join(rows) + "\n"
