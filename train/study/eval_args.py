"""The arguments of ``mas-rukf evaluate`` (:class:`EvaluateArgs`) and their choices.

The default baselines (:data:`BASELINES`; ``--baselines`` also takes the registry's other tuners
and any plugin's), their table labels, the evaluation conditions, the ``--quick`` scenario, the
``--protocol`` learners and the tabular-Q evaluation modes. Every other module of the command
imports them from here; :mod:`mas_rukf_env.train.study.evaluate` re-exports them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from mas_rukf_env.core.rewards import REWARD_MODES
from mas_rukf_env.modes import ADAPTIVE_FILTERS
from mas_rukf_env.resolver import estimator_names, is_registry_tuner

from ..args import Choices
from .figures import DEFAULT_DPI, FIG_FORMATS

BASELINES = (
    "rukf",
    "best-fixed",
    "hindsight-best",
    "heuristic",
    "nominal",
    "oracle",
    *ADAPTIVE_FILTERS.names,
)
# --baselines: the defaults, the registry's other tuners (listed) and any plugin's (accepted)
BASELINE_CHOICES = Choices(
    (*BASELINES, *(n for n in estimator_names(plugins=False)[1] if n not in BASELINES)),
    accept=is_registry_tuner,
)
BASELINE_LABELS = {"rukf": "rukf (untrained, online)", "hindsight-best": "hindsight-best fixed (ceiling)"}
CONDITIONS = ("train", "test")
QUICK_SCENARIO = "default/uncertain-dynamics"
PROTOCOL_LEARNERS = ("ppo:shared", "tabular-q", "dqn:shared")
TABULAR_MODES = ("frozen", "online")


@dataclass(frozen=True)
class EvaluateArgs:
    runs: tuple[str, ...] = field(
        default=(), metadata={"help": "run folders to evaluate (default: every run under --runs-dir)"}
    )
    runs_dir: str = field(default="runs", metadata={"help": "where to discover (and --protocol: write) runs"})
    scenario: tuple[str, ...] = field(
        default=(),
        metadata={
            "help": "only runs of these scenario presets, each reported on its own; a listed preset "
            "without runs is evaluated on its baselines (--protocol/--quick: train on each; "
            f"default {QUICK_SCENARIO})"
        },
    )
    seeds: int = field(default=10, metadata={"help": "evaluation seeds per (tuner, scenario, condition)"})
    seed_offset: int = field(
        default=20_000,
        metadata={"help": "evaluation seeds are offset+0..offset+n-1 (training never uses them)"},
    )
    conditions: tuple[str, ...] = field(
        default=CONDITIONS,
        metadata={"help": "train: held-out seeds, training ranges; test: the test split (see the table)"},
    )
    baselines: tuple[str, ...] = field(
        default=BASELINES,
        metadata={"help": "baselines (a tuner of the registry, a plugin's too)", "choices": BASELINE_CHOICES},
    )
    tabular_modes: tuple[str, ...] = field(
        default=TABULAR_MODES,
        metadata={
            "help": "how tabular-Q runs are evaluated: frozen (tables fixed), online (still learning)",
            "choices": TABULAR_MODES,
        },
    )
    scan_seeds: int = field(default=3, metadata={"help": "seeds per cell of the best-fixed-cell scan"})
    penalty_rmse: float = field(default=10.0, metadata={"help": "RMSE (m) a diverged episode counts with"})
    n_boot: int = field(default=2000, metadata={"help": "bootstrap resamples"})
    out: str = field(default="results/evaluate", metadata={"help": "output folder"})
    workers: int = field(default=2, metadata={"help": "worker processes (training and evaluation)"})
    protocol: bool = field(
        default=False,
        metadata={
            "help": "train every --learners learner on --train-seeds seeds with --budget each, then evaluate"
        },
    )
    learners: tuple[str, ...] = field(
        default=PROTOCOL_LEARNERS,
        metadata={
            "help": "--protocol: learners as algo, algo:sharing or algo:sharing:hK (observation history "
            "of K periods): ppo:shared, tabular-q, dqn:shared, ppo:shared:h4, recurrent-ppo:shared"
        },
    )
    train_seeds: int = field(default=5, metadata={"help": "--protocol: training seeds 0..n-1 per learner"})
    budget: int = field(
        default=1_000_000,
        metadata={"help": "--protocol: training budget of every learner (agent-decisions = SB3 timesteps)"},
    )
    reward_mode: str | None = field(
        default=None,
        metadata={
            "help": "--protocol/--quick: training reward mode (None: the env's default)",
            "choices": REWARD_MODES,
        },
    )
    train_overrides: tuple[str, ...] = field(
        default=(), metadata={"help": "--protocol/--quick: scenario overrides key=value of the training runs"}
    )
    train_options: str = field(
        default="",
        metadata={"help": "--protocol/--quick: further TrainArgs fields as JSON, e.g. '{\"num_envs\": 2}'"},
    )
    quick: bool = field(
        default=False,
        metadata={"help": f"train PPO (shared) and tabular Q on {QUICK_SCENARIO}, one seed, then evaluate"},
    )
    quick_timesteps: int = field(
        default=2_500_000, metadata={"help": "--quick: training timesteps (agent-decisions) of each learner"}
    )
    progress_bar: bool = field(default=True, metadata={"help": "progress bars"})
    torch_threads: int = field(default=1, metadata={"help": "torch threads per process"})
    fig_format: str = field(default="png", metadata={"help": "figure file format", "choices": FIG_FORMATS})
    dpi: int = field(
        default=DEFAULT_DPI, metadata={"help": "figure resolution (raster parts of pdf/svg too)"}
    )

    def __post_init__(self) -> None:
        # one preset name (the form before scenario lists) is a list of one
        if isinstance(self.scenario, str):
            object.__setattr__(self, "scenario", (self.scenario,))
        elif self.scenario is None:
            object.__setattr__(self, "scenario", ())
