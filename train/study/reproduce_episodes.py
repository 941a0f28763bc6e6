"""The estimators of ``mas-rukf reproduce``'s results table and their episodes.

The table's rows (:data:`ESTIMATORS`, the old names :data:`ESTIMATOR_ALIASES`, the choices of
``--estimators``), each row as a config variant and a ``simulate`` estimator
(:func:`estimator_setup`), and the episodes the command runs in its worker processes: one
evaluation episode (:func:`reproduce_episode`, its metrics :func:`summarise`), one episode of the
fixed-cell scan and the tabular-Q warm start. :mod:`mas_rukf_env.train.study.reproduce` runs them.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mas_rukf_env.modes import ADAPTIVE_FILTERS
from mas_rukf_env.resolver import estimator_names, is_registry_tuner

from ..args import Choices
from .selection import fault_window

ESTIMATORS = (
    "nominal",
    "oracle",
    "best-fixed",
    *ADAPTIVE_FILTERS.names,
    "rukf-literal",
    "rukf",
    "heuristic",
    "tabular-q",
)
# old names still accepted (``mas-rukf reproduce --estimators rukf-safe``): rukf is simulate's name
ESTIMATOR_ALIASES = {"rukf-safe": "rukf"}
# --estimators: the table's rows, the registry's other tuners (listed) and any plugin's (accepted)
ESTIMATOR_CHOICES = Choices(
    (*ESTIMATORS, *(n for n in estimator_names(plugins=False)[1] if n not in ESTIMATORS)),
    ESTIMATOR_ALIASES,
    accept=is_registry_tuner,
)


# ---------------------------------------------------------------------------------------------
# estimators as (config override, simulate estimator)


def estimator_setup(name: str, cfg: Any, best_cell: tuple[int, int] | None) -> tuple[Any, Any]:
    """Config variant and ``simulate`` estimator for a table row name."""
    import mas_rukf_env as mre

    if name in ("nominal", "oracle") or name in ADAPTIVE_FILTERS:
        return cfg, name
    if name == "best-fixed":
        if best_cell is None:
            raise ValueError("best-fixed needs the scan")
        return cfg, f"fixed:{best_cell[0]},{best_cell[1]}"
    if name == "rukf-literal":
        return mre.get_scenario(
            cfg, tuning__mode="literal", tuning__reward="paper", tuning__epsilon=0.1
        ), "rukf"
    name = ESTIMATOR_ALIASES.get(name, name)
    if name in ("rukf", "tabular-q"):
        return mre.get_scenario(
            cfg, tuning__mode="safe", tuning__reward="log-ratio", tuning__probe="random-move"
        ), "rukf"
    if is_registry_tuner(name):  # heuristic, ...: simulate runs the registry's tuner in its mode
        return cfg, name
    raise ValueError(f"estimator {name!r}: must be one of {ESTIMATORS} or a registered tuner")


def summarise(res: Any, horizon: float) -> dict[str, float]:
    f0, f1 = fault_window(horizon)
    late = res.aem_true[res.t >= f0 - 1e-9]
    late = late[np.isfinite(late)]
    return {
        "rmse_0_50": res.window_rms("rmse", 0.0, horizon),
        "rmse_5_15": res.window_rms("rmse", f0, f1),
        "rmse_15_50": res.window_rms("rmse", 15.0, horizon),
        # the peak true AEM from the fault on (before it: the initial transient, equal for all)
        "aem_true_peak": float(late.max()) if late.size else float("nan"),
        "aem_5": res.at("aem", 5.0),
        "aem_15": res.at("aem", 15.0),
        "aem_30": res.at("aem", 30.0),
        "aem_50": res.at("aem", horizon),
        "rem_15": res.at("rem", 15.0),
        "rem_50": res.at("rem", horizon),
        "aem_true_50": res.at("aem_true", horizon),
        "tracking_15_50": res.window_rms("tracking", 15.0, horizon),
        "survived": float(not res.diverged),
        "t_div": res.t_div,
        "wall_s": res.wall_time,
        # compute per simulated second: comparable between runs that lost the plant early and not
        "ms_per_sim_s": 1e3
        * res.wall_time
        / max(len(res.t) * (res.t[1] - res.t[0] if len(res.t) > 1 else 1.0), 1e-9),
    }


def reproduce_episode(job: dict) -> dict:
    """One episode (runs in a worker)."""
    import mas_rukf_env as mre

    cfg = mre.get_scenario(job["scenario"])
    cfg_e, est = estimator_setup(job["estimator"], cfg, job.get("best_cell"))
    q_table = np.array(job["q_table"]) if job.get("q_table") is not None else None
    res = mre.simulate(cfg_e, est, seed=job["seed"], record=True, q_table=q_table)
    row = {
        "scenario": job["scenario"],
        "estimator": job["estimator"],
        "seed": job["seed"],
        **summarise(res, cfg.plant.horizon),
    }
    if job.get("series"):
        k = 5  # keep every 5th step for the figures
        row["series"] = {
            "t": res.t[::k].tolist(),
            "aem": res.aem[::k].tolist(),
            "rem": res.rem[::k].tolist(),
            "aem_true": res.aem_true[::k].tolist(),
            "rem_true": res.rem_true[::k].tolist(),
            "rmse": res.rmse[::k].tolist(),
            "tracking": res.tracking[::k].tolist(),
            "e_est": (res.x_hat[::k, :, :2] - res.x0[::k, None, :]).tolist(),
            "e_true": (res.x_hat[::k, :, :2] - res.x[::k, :, :2]).tolist(),
            "e_track": (res.x[::k, :, :2] - res.x0[::k, None, :]).tolist(),
        }
    if job.get("return_table") and res.q_table is not None:
        row["q_table"] = res.q_table.tolist()
    return row


def _scan_job(job: dict) -> dict:
    import mas_rukf_env as mre

    cfg = mre.get_scenario(job["scenario"])
    i, j = job["cell"]
    res = mre.simulate(cfg, f"fixed:{i},{j}", seed=job["seed"], record=True)
    return {
        "scenario": job["scenario"],
        "cell": [i, j],
        "seed": job["seed"],
        **summarise(res, cfg.plant.horizon),
    }


def _train_job(job: dict) -> dict:
    """Tabular-Q warm start: the safe learner over ``episodes`` training episodes."""
    import mas_rukf_env as mre

    cfg = mre.get_scenario(job["scenario"])
    cfg_e, _ = estimator_setup("tabular-q", cfg, None)
    table = None
    for ep in range(job["episodes"]):
        res = mre.simulate(cfg_e, "rukf", seed=job["seed0"] + ep, record=False, q_table=table)
        table = res.q_table
    return {"scenario": job["scenario"], "q_table": None if table is None else table.tolist()}
