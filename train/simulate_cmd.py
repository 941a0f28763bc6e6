"""``mas-rukf simulate``: one episode of a built-in estimator, its headline metrics."""

from __future__ import annotations

import json
from dataclasses import dataclass, field

__all__ = ["SimulateArgs", "run_simulate"]


@dataclass(frozen=True)
class SimulateArgs:
    scenario: str = field(default="default/uncertain-dynamics", metadata={"help": "scenario preset"})
    estimator: str = field(default="rukf", metadata={"help": "nominal | oracle | fixed:i,j | aukf | rukf"})
    seed: int = field(default=0, metadata={"help": "episode seed"})
    json_out: str | None = field(default=None, metadata={"help": "write the time series as JSON here"})


def run_simulate(args: SimulateArgs) -> dict:
    import mas_rukf_env as mre

    res = mre.simulate(args.scenario, args.estimator, seed=args.seed)
    summary = {
        "scenario": args.scenario,
        "estimator": args.estimator,
        "seed": args.seed,
        "diverged": res.diverged,
        "t_div": res.t_div,
        "rmse_0_50": res.window_rms("rmse", 0, 50),
        "rmse_15_50": res.window_rms("rmse", 15, 50),
        "aem_est_15": res.at("aem", 15),
        "aem_est_50": res.at("aem", 50),
        "rem_est_15": res.at("rem", 15),
        "rem_est_50": res.at("rem", 50),
        "tracking_15_50": res.window_rms("tracking", 15, 50),
        "wall_s": res.wall_time,
    }
    for k, v in summary.items():
        print(f"{k:16s} {v}")
    if args.json_out:
        with open(args.json_out, "w") as f:
            json.dump(
                {
                    **summary,
                    "t": res.t.tolist(),
                    "aem": res.aem.tolist(),
                    "rem": res.rem.tolist(),
                    "rmse": res.rmse.tolist(),
                },
                f,
            )
        print(f"wrote {args.json_out}")
    return summary
