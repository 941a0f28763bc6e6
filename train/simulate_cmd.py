"""``mas-rukf simulate``: one episode of an estimator or a tuner, its headline metrics.

``--estimator`` is a compiled estimator or a tuner of the registry (the built-in ones, those of
installed ``mas_rukf_env.tuners`` entry points), as :func:`mas_rukf_env.resolve` reads them for
``simulate(cfg, estimator)``.

``--json-out`` is strict JSON (RFC 8259), written atomically: a metric that is NaN (e.g. an
RMSE window after a divergence) or infinite (``t_div`` of an episode that never diverged) is
``null``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from mas_rukf_env.atomic import atomic_json
from mas_rukf_env.resolver import estimator_names

_COMPILED, _TUNERS = estimator_names(plugins=False)

__all__ = ["SimulateArgs", "run_simulate"]


@dataclass(frozen=True)
class SimulateArgs:
    scenario: str = field(default="default/uncertain-dynamics", metadata={"help": "scenario preset"})
    estimator: str = field(
        default="rukf",
        metadata={
            "help": f"a compiled estimator ({' | '.join(_COMPILED)}) or a tuner "
            f"({' | '.join(_TUNERS)} | a plugin's name)"
        },
    )
    seed: int = field(default=0, metadata={"help": "episode seed (an integer >= 0)", "min": 0})
    json_out: str | None = field(
        default=None, metadata={"help": "write the time series as JSON here (NaN and inf as null)"}
    )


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
        "rmse_5_15": res.window_rms("rmse", 5, 15),
        "rmse_15_50": res.window_rms("rmse", 15, 50),
        "aem_true_peak": float(res.aem_true.max()) if res.aem_true.size else float("nan"),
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
        atomic_json(
            args.json_out,
            {
                **summary,
                "t": res.t.tolist(),
                "aem": res.aem.tolist(),
                "rem": res.rem.tolist(),
                "rmse": res.rmse.tolist(),
            },
        )
        print(f"wrote {args.json_out}")
    return summary
