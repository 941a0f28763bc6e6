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


def _commands() -> dict[str, tuple[type, Callable[[Any], Any], str]]:
    from .bench import BenchArgs, run_bench
    from .simulate_cmd import SimulateArgs, run_simulate

    cmds: dict[str, tuple[type, Callable[[Any], Any], str]] = {
        "simulate": (
            SimulateArgs,
            run_simulate,
            "run one episode of an estimator or a registered tuner and print its metrics",
        ),
        "bench": (BenchArgs, run_bench, "time whole episodes of the closed-loop core"),
    }
    from .learn.train import TrainArgs, run_train
    from .study.evaluate import EvaluateArgs, run_evaluate

    cmds["train"] = (TrainArgs, run_train, "train a covariance tuner: PPO, A2C, DQN, SAC (SB3) or tabular Q")
    cmds["evaluate"] = (
        EvaluateArgs,
        run_evaluate,
        "evaluate trained tuners and baselines on held-out seeds and noise levels",
    )
    from .benchmark import BenchmarkArgs, run_benchmark
    from .study.alignment import AlignmentArgs, run_alignment
    from .study.headroom import HeadroomArgs, run_headroom

    cmds["headroom"] = (
        HeadroomArgs,
        run_headroom,
        "measure the best constant cell, the hindsight-best cell and adaptive tuners per scenario",
    )
    cmds["benchmark"] = (
        BenchmarkArgs,
        run_benchmark,
        "rank tuners on the suite where adaptation pays, against shipped reference results",
    )
    cmds["alignment"] = (
        AlignmentArgs,
        run_alignment,
        "measure how well each reward mode ranks the grid cells by true estimation error",
    )
    from .dataset_cmd import DatasetArgs, run_dataset
    from .study.reproduce import ReproduceArgs, run_reproduce
    from .sweep import SweepArgs, run_sweep
    from .warmup_cmd import WarmupArgs, run_warmup

    cmds["reproduce"] = (ReproduceArgs, run_reproduce, "regenerate the paper's figures and results table")
    cmds["dataset"] = (
        DatasetArgs,
        run_dataset,
        "export trajectories (states, measurements, estimates) as .npz",
    )
    cmds["sweep"] = (
        SweepArgs,
        run_sweep,
        "run a grid of mas-rukf jobs locally or on Ray, skipping finished ones",
    )
    cmds["warmup"] = (
        WarmupArgs,
        run_warmup,
        "compile the kernels into the cache now (for container images), or show where it is (--info)",
    )
    return cmds


def main(argv: list[str] | None = None) -> int:
    cmds = _commands()
    parser = argparse.ArgumentParser(prog="mas-rukf", description=plain(__doc__ or ""))
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    subparsers = {}
    for name, (cls, _, help_) in cmds.items():
        subparsers[name] = p = sub.add_parser(name, help=help_, description=help_)
        add_dataclass_args(p, cls)
    ns, unknown = parser.parse_known_args(argv)
    if unknown:  # the sub-command's usage, not the top-level one
        subparsers[ns.command].error(f"unrecognized arguments: {' '.join(unknown)}")
    cls, fn, _ = cmds[ns.command]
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
