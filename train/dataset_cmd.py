"""``mas-rukf dataset``: export trajectories for supervised (KalmanNet-style) estimators."""

from __future__ import annotations

from dataclasses import dataclass, field

from mas_rukf_env.agents import TUNER_NAMES

__all__ = ["DatasetArgs", "run_dataset"]


@dataclass(frozen=True)
class DatasetArgs:
    scenarios: tuple[str, ...] = field(default=("default/uncertain-dynamics",), metadata={"help": "presets"})
    seeds: tuple[int, ...] = field(
        default=(0, 1, 2), metadata={"help": "episode seeds (integers >= 0)", "min": 0}
    )
    estimator: str = field(
        default="rukf",
        metadata={"help": f"{' | '.join(TUNER_NAMES)} (the tuner that runs the loop)"},
    )
    out: str = field(
        default="results/dataset.npz", metadata={"help": "output .npz (a folder for several scenarios)"}
    )


def run_dataset(args: DatasetArgs) -> dict:
    import sys

    from mas_rukf_env.dataset import check_output, export_dataset, load_dataset

    check_output(args.out, len(args.scenarios), "--out")  # before any episode is computed
    summary = export_dataset(args.out, args.scenarios, args.seeds, args.estimator)
    if summary["removed_temp_files"]:
        print(
            f"removed temporary files of an interrupted export: {summary['removed_temp_files']}",
            file=sys.stderr,
        )
    for f in summary["files"]:
        d = load_dataset(f)
        print(
            f"wrote {f}: {d['x'].shape[0]} episodes x {d['x'].shape[1]} steps x {d['x'].shape[2]} agents, "
            f"valid steps {d['length'].tolist()}"
        )
    return summary
