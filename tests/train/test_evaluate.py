"""mas-rukf evaluate: episode metrics, best-cell selection, the whole pipeline on tiny runs."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

import mas_rukf_env as mre
from train.cli import main
from train.evaluate import (
    EvaluateArgs,
    best_fixed_cell,
    condition_config,
    episode_metrics,
    group_key,
    improvement,
    nearest_true_cell,
    run_evaluate,
)

SHORT = ["--overrides", "plant__horizon=2.0"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("runs")
    common = ["--runs-dir", str(d), "--num-envs", "1", "--no-progress-bar", "--eval-episodes", "1", *SHORT]
    assert main(["train", "--algo", "ppo", "--total-timesteps", "384", "--n-steps", "32", *common]) == 0
    assert main(["train", "--algo", "tabular-q", "--total-timesteps", "240", *common]) == 0
    return d


def test_episode_metrics_penalise_divergence() -> None:
    cfg = mre.get_scenario("default/uncertain-dynamics")
    res = mre.simulate(cfg, "nominal", seed=0)  # loses the plant during the 5-10 s fault
    assert res.diverged
    m = episode_metrics(res, cfg, 10.0, False)
    assert m["survived"] == 0.0 and np.isnan(m["rmse_15_50"])
    assert m["rmse_15_50_pen"] == m["rmse_0_50_pen"] == 10.0 and np.isnan(m["return"])
    short = mre.get_scenario("default/uncertain-dynamics", plant__horizon=2.0)
    res = mre.simulate(short, "fixed:2,3", seed=0)
    m = episode_metrics(res, short, 10.0, False)
    assert m["survived"] == 1.0 and m["rmse_15_50_pen"] == m["rmse_15_50"] < 1.0
    assert m["cell_mode"] == "2,3" and m["cell_q_mean"] == 2.0 and m["cell_r_mean"] == 3.0


def test_conditions_and_true_cell() -> None:
    tr = condition_config("default/uncertain-dynamics", {}, "train")
    te = condition_config("default/uncertain-dynamics", {"plant__horizon": 2.0}, "test")
    assert tr.randomization.enabled and tr.randomization.split == "train"
    assert te.randomization.split == "test" and te.plant.horizon == 2.0
    with pytest.raises(ValueError):
        condition_config("default/uncertain-dynamics", {}, "valid")
    cfg = mre.get_scenario("default/uncertain-dynamics")
    q, r = cfg.grid.q_values[1], cfg.grid.r_values[2]
    Qt = q * np.diag(np.asarray(cfg.grid.Q_shape)) * np.eye(4)
    Rt = r * np.asarray(cfg.grid.R_shape)
    assert nearest_true_cell(cfg, Qt, Rt) == (1, 2)
    assert (
        group_key("a/b", {}) == "a/b"
        and group_key("a/b", {"plant__horizon": 2.0}) == "a/b [plant__horizon=2.0]"
    )


def test_best_fixed_cell_prefers_survival_then_error() -> None:
    def row(cell: tuple[int, int], surv: float, rmse: float) -> dict:
        return {"cell": cell, "survived": surv, "t_div": np.inf if surv else 8.0, "rmse_15_50": rmse}

    rows = [row((i, j), 1.0, 0.1 + i + j) for i in range(2) for j in range(2)]
    assert best_fixed_cell(rows, (2, 2)) == (0, 0)
    rows[0] = row((0, 0), 0.0, np.nan)
    assert best_fixed_cell(rows, (2, 2)) in ((0, 1), (1, 0))


def test_paired_improvement_counts_wins_per_seed() -> None:
    rows = []
    for c in ("train", "test"):
        for s in range(5):
            rows.append(
                {"scenario": "s", "tuner": "ppo", "condition": c, "seed": s, "rmse_15_50_pen": 1.0 + s}
            )
            rows.append(
                {"scenario": "s", "tuner": "tab", "condition": c, "seed": s, "rmse_15_50_pen": 1.5 + s}
            )
    out = {r["condition"]: r for r in improvement(rows, "ppo", "tab", ("train", "test"), n_boot=200)}
    assert set(out) == {"train", "test", "all"}
    assert out["all"]["win"] == 1.0 and out["all"]["diff"] == pytest.approx(-0.5)
    # unpaired: P(X < Y) over all 25 pairs: 15 wins, no ties
    assert out["train"]["p"] == pytest.approx(15 / 25)


def test_evaluate_pipeline(runs: Path, tmp_path: Path) -> None:
    out = tmp_path / "eval"
    args = EvaluateArgs(
        runs_dir=str(runs), seeds=3, scan_seeds=1, n_boot=200, out=str(out), workers=1, progress_bar=False
    )
    summary = run_evaluate(args)
    tuners = {"ppo-shared", "tabular-q", "heuristic", "nominal", "oracle", "aukf"}
    with open(out / "episodes.csv") as f:
        rows = list(csv.DictReader(f))
    names = {r["tuner"] for r in rows}
    assert tuners <= names and any(n.startswith("best-fixed ") for n in names)
    assert len(rows) == 7 * 2 * 3
    assert {r["condition"] for r in rows} == {"train", "test"}
    assert {int(r["seed"]) for r in rows} == {20_000, 20_001, 20_002}
    # every tuner saw the same episode noise for a seed
    by_seed = {(r["condition"], r["seed"]): r["log10_r_true"] for r in rows if r["tuner"] == "nominal"}
    assert all(by_seed[(r["condition"], r["seed"])] == r["log10_r_true"] for r in rows)
    table = (out / "table.md").read_text()
    assert "ppo-shared vs tabular-q" in table and "| all | tabular-q |" in table
    for fig in ("bars", "profiles", "cells", "return_vs_rmse"):
        assert (out / f"{fig}_default_uncertain-dynamics__plant__horizon_2_0.png").stat().st_size > 1000
    assert (out / "learning_curves.png").stat().st_size > 1000
    agg = {(a["tuner"], a["condition"]): a for a in summary["aggregate"]}
    a = agg[("tabular-q", "all")]
    assert a["n"] == 6 and a["rmse_15_50_pen_iqm_lo"] <= a["rmse_15_50_pen_iqm"] <= a["rmse_15_50_pen_iqm_hi"]
    saved = json.loads((out / "summary.json").read_text())
    assert saved["best_cells"] and saved["improvement"]


@pytest.mark.slow
def test_quick_trains_both_learners_and_compares_them(tmp_path: Path) -> None:
    args = EvaluateArgs(
        quick=True, quick_timesteps=3000, runs_dir=str(tmp_path / "runs"), seeds=2, scan_seeds=1,
        n_boot=100, out=str(tmp_path / "eval"), progress_bar=False,
    )  # fmt: skip
    summary = run_evaluate(args)
    assert set(summary["runs"]) == {"ppo-shared", "tabular-q"}
    assert {"ppo-shared", "tabular-q"} <= set(summary["quick"]["runs"])
    for t in summary["quick"]["runs"].values():
        assert 0.0 < t["env_share_of_learn"] < 1.0
    assert any(p["x"] == "ppo-shared" and p["y"] == "tabular-q" for p in summary["improvement"])
