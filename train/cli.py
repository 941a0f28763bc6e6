"""mas-rukf: the package's command line. Each sub-command has --help."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from typing import Any

from mas_rukf_env.errors import TunerError

from .args import add_dataclass_args, from_namespace, plain

# command -> (the extras it needs, the modules it imports from them); checked before it runs
REQUIRES: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "train": (("rl",), ("stable_baselines3", "torch", "tqdm")),
    "evaluate": (("rl", "plots"), ("stable_baselines3", "torch", "tqdm", "matplotlib")),
    "alignment": (("rl",), ("torch", "tqdm")),
    "headroom": (("rl",), ("stable_baselines3", "torch")),
    "reproduce": (("plots",), ("matplotlib", "tqdm")),
    "sweep": (("plots",), ("tqdm",)),
    "benchmark": (("plots",), ("matplotlib", "tqdm")),
}


# command -> its one-line help, in the order --help lists the commands
HELP: dict[str, str] = {
    "simulate": "run one episode of an estimator or a registered tuner and print its metrics",
    "bench": "time whole episodes of the closed-loop core",
    "train": "train a covariance tuner: PPO, A2C, DQN, SAC (SB3) or tabular Q",
    "evaluate": "evaluate trained tuners and baselines on held-out seeds and noise levels",
    "headroom": "measure the best constant cell, the hindsight-best cell and adaptive tuners per scenario",
    "benchmark": "rank tuners on the suite where adaptation pays, against shipped reference results",
    "alignment": "measure how well each reward mode ranks the grid cells by true estimation error",
    "reproduce": "regenerate the paper's figures and results table",
    "dataset": "export trajectories (states, measurements, estimates) as .npz",
    "sweep": "run a grid of mas-rukf jobs locally or on Ray, skipping finished ones",
    "warmup": "compile the kernels into the cache now (for container images), or show where it is (--info)",
}


def _commands() -> dict[str, tuple[type, Callable[[Any], Any]]]:
    """command -> (its args dataclass, its run function), imported when the parser is built."""
    from .bench import BenchArgs, run_bench
    from .benchmark import BenchmarkArgs, run_benchmark
    from .dataset_cmd import DatasetArgs, run_dataset
    from .learn.train import TrainArgs, run_train
    from .simulate_cmd import SimulateArgs, run_simulate
    from .study.alignment import AlignmentArgs, run_alignment
    from .study.evaluate import EvaluateArgs, run_evaluate
    from .study.headroom import HeadroomArgs, run_headroom
    from .study.reproduce import ReproduceArgs, run_reproduce
    from .sweep import SweepArgs, run_sweep
    from .warmup_cmd import WarmupArgs, run_warmup

    cmds: dict[str, tuple[type, Callable[[Any], Any]]] = {
        "simulate": (SimulateArgs, run_simulate),
        "bench": (BenchArgs, run_bench),
        "train": (TrainArgs, run_train),
        "evaluate": (EvaluateArgs, run_evaluate),
        "headroom": (HeadroomArgs, run_headroom),
        "benchmark": (BenchmarkArgs, run_benchmark),
        "alignment": (AlignmentArgs, run_alignment),
        "reproduce": (ReproduceArgs, run_reproduce),
        "dataset": (DatasetArgs, run_dataset),
        "sweep": (SweepArgs, run_sweep),
        "warmup": (WarmupArgs, run_warmup),
    }
    return cmds


def main(argv: list[str] | None = None) -> int:
    cmds = _commands()
    parser = argparse.ArgumentParser(prog="mas-rukf", description=plain(__doc__ or ""))
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    subparsers = {}
    for name, (cls, _) in cmds.items():
        subparsers[name] = p = sub.add_parser(name, help=HELP[name], description=HELP[name])
        add_dataclass_args(p, cls)
    ns, unknown = parser.parse_known_args(argv)
    if unknown:  # the sub-command's usage, not the top-level one
        subparsers[ns.command].error(f"unrecognized arguments: {' '.join(unknown)}")
    cls, fn = cmds[ns.command]
    try:
        if ns.command in REQUIRES:
            from mas_rukf_env._extras import require

            extras, modules = REQUIRES[ns.command]
            require(f"mas-rukf {ns.command}", extras, modules)
        args: Any = from_namespace(cls, ns)
        fn(args)
    except ModuleNotFoundError as err:
        print(f"mas-rukf {ns.command}: error: {err}", file=sys.stderr)
        return 2
    except (ValueError, KeyError, TunerError) as err:
        print(f"mas-rukf {ns.command}: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:  # the file system (read-only, full, ...): one line, not a traceback
        from mas_rukf_env.atomic import os_error_text

        print(f"mas-rukf {ns.command}: error: {os_error_text(err)}", file=sys.stderr)
        for note in getattr(err, "__notes__", ()):  # what to do next (train: the resume line)
            print(note, file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
