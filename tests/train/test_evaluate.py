"""mas-rukf evaluate: episode metrics, best-cell selection, paired comparisons, the whole pipeline
(and the --protocol driver) on tiny runs."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from mas_rukf_env.train.cli import main
from mas_rukf_env.train.study import selection
from mas_rukf_env.train.study.evaluate import (
    EvaluateArgs,
    comparisons,
    condition_config,
    episode_metrics,
    group_key,
    hindsight_best,
    improvement,
    nearest_true_cell,
    run_evaluate,
    split_description,
)
from mas_rukf_env.train.study.stats import wilson_interval

import mas_rukf_env as mre

SHORT = ["--overrides", "plant__horizon=2.0"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("runs")
    common = ["--runs-dir", str(d), "--num-envs", "1", "--no-progress-bar", "--eval-episodes", "1", *SHORT]
    for seed in ("0", "1"):  # one tuner over two training seeds
        ppo = ["train", "--algo", "ppo", "--total-timesteps", "384", "--n-steps", "32", "--seed", seed]
        assert main([*ppo, *common]) == 0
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
    # the fault window of a 2 s episode is 0.2-0.6 s; the peak AEM_true is the series' maximum
    assert m["rmse_5_15"] == pytest.approx(res.window_rms("rmse", 0.2, 0.6))
    assert m["aem_true_peak"] == pytest.approx(res.aem_true.max())
    assert m["aem_true_peak_fault"] == pytest.approx(res.aem_true[res.t >= 0.2 - 1e-9].max())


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


def _scan_row(cell: tuple[int, int], surv: float, r0: float, r15: float = 0.1, t_div: float = 8.0) -> dict:
    return {
        "cell": cell,
        "survived": surv,
        "t_div": np.nan if surv else t_div,
        "rmse_0_50": r0 if surv else np.nan,
        "rmse_15_50": r15 if surv else np.nan,
    }


def test_best_fixed_cell_ranks_on_the_whole_episode_not_after_settling() -> None:
    # cell (0, 1) is better after settling but bad during the fault: the 0-50 s RMSE decides
    rows = [
        _scan_row((0, 0), 1.0, r0=0.05, r15=0.04),
        _scan_row((0, 1), 1.0, r0=0.09, r15=0.03),
        _scan_row((1, 0), 1.0, r0=0.20, r15=0.05),
        _scan_row((1, 1), 1.0, r0=0.30, r15=0.06),
    ]
    by_late = min(rows, key=lambda r: r["rmse_15_50"])["cell"]
    assert by_late == (0, 1)
    assert selection.best_fixed_cell(rows, (2, 2), 50.0) == (0, 0)
    # survival first: a cell that lost the plant once loses to any full survivor
    rows[0] = _scan_row((0, 0), 1.0, r0=0.01)
    rows.append(_scan_row((0, 0), 0.0, r0=np.nan, t_div=40.0))
    assert selection.best_fixed_cell(rows, (2, 2), 50.0) == (0, 1)
    scores = {s.cell: s for s in selection.cell_scores(rows, (2, 2), 50.0)}
    assert scores[(0, 0)].survival == 0.5 and scores[(0, 0)].tdiv_loss == pytest.approx(5.0)
    assert scores[(0, 0)].rmse_0_50 == pytest.approx(0.01)  # over the survivors


def test_best_fixed_cell_where_nothing_survives_and_ties() -> None:
    # nothing survives: the cell that holds on longest (least time lost) wins
    rows = [_scan_row((i, j), 0.0, np.nan, t_div=5.0 + i + 2 * j) for i in range(2) for j in range(2)]
    assert selection.best_fixed_cell(rows, (2, 2), 50.0) == (1, 1)
    # a full tie: the lower cell index
    rows = [_scan_row((i, j), 1.0, 0.1) for i in range(2) for j in range(2)]
    assert selection.best_fixed_cell(rows, (2, 2), 50.0) == (0, 0)
    with pytest.raises(ValueError):
        selection.best_fixed_cell(rows[:3], (2, 2), 50.0)  # cell (1, 1) was not scanned


def test_evaluate_and_reproduce_share_the_rule() -> None:
    import mas_rukf_env.train.study.evaluate as ev
    import mas_rukf_env.train.study.reproduce as rp

    assert rp.best_fixed_cell is selection.best_fixed_cell
    rows = [_scan_row((0, 0), 1.0, 0.3, r15=0.01), _scan_row((0, 1), 1.0, 0.1, r15=0.2)]
    assert ev.best_fixed_cell(rows, (1, 2), 50.0) == rp.best_fixed_cell(rows, (1, 2), 50.0) == (0, 1)


def test_hindsight_best_is_the_best_cell_of_the_episode() -> None:
    cfg = condition_config("default/uncertain-dynamics", {"plant__horizon": 2.0}, "train")
    res, cell = hindsight_best(cfg, 20_000, 10.0)
    best = res.window_rms("rmse", 0.0, 2.0)
    C, D = cfg.grid.shape
    others = [
        mre.simulate(cfg, f"fixed:{i},{j}", seed=20_000).window_rms("rmse", 0.0, 2.0)
        for i in range(C)
        for j in range(D)
    ]
    assert best == pytest.approx(min(others)) and others.index(min(others)) == cell[0] * D + cell[1]


def test_paired_improvement_counts_wins_per_seed() -> None:
    rows = []
    for c in ("train", "test"):
        for s in range(5):
            rows.append(
                {"scenario": "s", "tuner": "ppo", "condition": c, "seed": s, "rmse_0_50_pen": 1.0 + s}
            )
            rows.append(
                {"scenario": "s", "tuner": "tab", "condition": c, "seed": s, "rmse_0_50_pen": 1.5 + s}
            )
    out = {r["condition"]: r for r in improvement(rows, "ppo", "tab", ("train", "test"), n_boot=200)}
    assert set(out) == {"train", "test", "all"}
    assert out["all"]["win"] == 1.0 and out["all"]["diff"] == pytest.approx(-0.5)
    # 10 wins of 10 pairs: a Wilson interval, not the bootstrap's [1, 1]
    assert (out["all"]["win_lo"], out["all"]["win_hi"]) == pytest.approx(wilson_interval(10, 10)[1:])
    assert out["all"]["win_lo"] < 0.75 and out["all"]["n_pairs"] == 10
    # unpaired: P(X < Y) over all 25 pairs: 15 wins, no ties
    assert out["train"]["p"] == pytest.approx(15 / 25)


def test_paired_improvement_over_training_seeds() -> None:
    """A learner over 3 training seeds against a deterministic baseline: every (training seed,
    evaluation seed) pair counts; one bad training seed widens the interval of the difference."""
    rng = np.random.default_rng(0)
    base = rng.uniform(0.1, 0.2, 8)
    offsets = {0: -0.02, 1: -0.01, 2: 0.05}  # training seed 2 learnt something worse
    rows = [
        {"scenario": "s", "tuner": "b", "condition": "train", "seed": k, "rmse_0_50_pen": base[k],
         "train_seed": None} for k in range(8)
    ]  # fmt: skip
    for ts, off in offsets.items():
        for k in range(8):
            v = base[k] + off + rng.normal(0, 0.002)
            rows.append({"scenario": "s", "tuner": "x", "condition": "train", "seed": k,
                         "rmse_0_50_pen": v, "train_seed": ts})  # fmt: skip
    (r,) = improvement(rows, "x", "b", ("train",), n_boot=1000)
    assert r["n_pairs"] == 24 and r["train_seeds"] == 3
    assert r["diff"] == pytest.approx(np.mean(list(offsets.values())), abs=0.002)
    assert r["win"] == pytest.approx(16 / 24)
    assert r["diff_lo"] < 0.0 < r["diff_hi"]  # the seeds disagree: no clear difference
    # treated as 24 independent episodes the interval would exclude 0 (too narrow)
    flat = [
        dict(q, train_seed=None, seed=q["seed"] + 100 * (q["train_seed"] or 0))
        for q in rows
        if q["tuner"] == "x"
    ]
    flat_b = [dict(q, seed=q["seed"] + 100 * t) for t in offsets for q in rows if q["tuner"] == "b"]
    (f,) = improvement(flat + flat_b, "x", "b", ("train",), n_boot=1000)
    assert f["diff_hi"] - f["diff_lo"] < 0.7 * (r["diff_hi"] - r["diff_lo"])


def test_comparisons_only_on_like_rewards() -> None:
    def a(t: str, fam: str, rm: str) -> dict:
        return {"tuner": t, "family": fam, "reward_mode": rm, "condition": "all"}

    aggs = [a("tabular-q (frozen)", "learner", "innovation"), a("ppo-shared", "learner", "innovation"),
            a("ppo-shared (reward=error)", "learner", "error"), a("nominal", "baseline", "")]  # fmt: skip
    pairs = comparisons(aggs)
    assert ("ppo-shared", "tabular-q (frozen)") in pairs
    assert not any({x, y} == {"ppo-shared (reward=error)", "tabular-q (frozen)"} for x, y in pairs)
    assert not any({x, y} == {"ppo-shared (reward=error)", "ppo-shared"} for x, y in pairs)
    assert sum(y == "nominal" for _, y in pairs) == 3  # baselines: always


def test_split_description_names_what_the_test_split_shifts() -> None:
    cfg = condition_config("default/uncertain-dynamics", {}, "test")
    text = split_description(cfg)
    assert "log10 r [-3.5, -0.5] instead of [-3, -1]" in text
    if getattr(cfg.randomization, "dynamics_scale_test", None) is not None:
        assert "dynamics" in text
    else:
        assert "noise levels and communication fault scale only" in text


def test_evaluate_pipeline(runs: Path, tmp_path: Path) -> None:
    out = tmp_path / "eval"
    args = EvaluateArgs(
        runs_dir=str(runs), seeds=3, scan_seeds=1, n_boot=200, out=str(out), workers=1, progress_bar=False
    )
    summary = run_evaluate(args)
    tuners = {
        "ppo-shared", "tabular-q (frozen)", "tabular-q (online)", "rukf (untrained, online)",
        "hindsight-best fixed (ceiling)", "heuristic", "nominal", "oracle", "aukf", "sage-husa", "vb-akf",
    }  # fmt: skip
    with open(out / "episodes.csv") as f:
        rows = list(csv.DictReader(f))
    names = {r["tuner"] for r in rows}
    assert tuners <= names and any(n.startswith("best-fixed ") for n in names) and len(names) == 12
    # ppo: 2 training seeds; tabular frozen and online; 9 baselines; 2 conditions x 3 seeds
    assert len(rows) == (2 + 1 + 1 + 9) * 2 * 3
    assert {r["train_seed"] for r in rows if r["tuner"] == "ppo-shared"} == {"0", "1"}
    assert {r["condition"] for r in rows} == {"train", "test"}
    assert {int(r["seed"]) for r in rows} == {20_000, 20_001, 20_002}
    # every tuner saw the same episode noise for a seed
    by_seed = {(r["condition"], r["seed"]): r["log10_r_true"] for r in rows if r["tuner"] == "nominal"}
    assert all(by_seed[(r["condition"], r["seed"])] == r["log10_r_true"] for r in rows)
    # the hindsight-best cell is never worse than the best fixed cell on an episode
    key = {(r["tuner"], r["condition"], r["seed"]): float(r["rmse_0_50_pen"]) for r in rows}
    bf = next(n for n in names if n.startswith("best-fixed "))
    for c, s in by_seed:
        assert key[("hindsight-best fixed (ceiling)", c, s)] <= key[(bf, c, s)] + 1e-12
    table = (out / "table.md").read_text()
    assert "ppo-shared vs tabular-q (frozen)" in table and "| all | tabular-q (online) |" in table
    # the windows of the 2 s horizon (selection.window_labels), not the 50 s ones
    assert "RMSE 0.2-0.6 s IQM" in table and "peak AEM_true" in table and "test split shifts" in table
    header = next(ln for ln in table.splitlines() if ln.startswith("| condition |"))
    assert header.index("RMSE 0-2 s") < header.index("RMSE 0.2-0.6 s") < header.index("RMSE 0.6-2 s")
    assert "15-50" not in table and "0-50 s" not in table
    assert "ppo-shared vs rukf (untrained, online)" in table
    for fig in ("bars", "profiles", "cells", "return_vs_rmse"):
        assert (out / f"{fig}_default_uncertain-dynamics__plant__horizon_2_0.png").stat().st_size > 1000
    assert (out / "learning_curves.png").stat().st_size > 1000
    agg = {(a["tuner"], a["condition"]): a for a in summary["aggregate"]}
    a = agg[("tabular-q (frozen)", "all")]
    assert a["n"] == 6 and a["rmse_0_50_pen_iqm_lo"] <= a["rmse_0_50_pen_iqm"] <= a["rmse_0_50_pen_iqm_hi"]
    p = agg[("ppo-shared", "all")]
    assert p["n"] == 12 and p["train_seeds"] == 2 and p["reward_mode"] == a["reward_mode"] != ""
    assert p["rmse_0_50_pen_seed_min"] <= p["rmse_0_50_pen_mean"] <= p["rmse_0_50_pen_seed_max"]
    saved = json.loads((out / "summary.json").read_text())
    assert saved["best_cells"] and saved["improvement"] and saved["primary_metric"] == "rmse_0_50_pen"
    assert len(saved["runs"]["ppo-shared"]) == 2
    imp = {(p["x"], p["y"], p["condition"]): p for p in saved["improvement"]}
    q = imp[("ppo-shared", "nominal", "all")]
    assert (
        q["n_pairs"] == 12 and q["train_seeds"] == 2 and 0.0 <= q["win_lo"] <= q["win"] <= q["win_hi"] <= 1.0
    )


def test_protocol_trains_every_learner_on_every_seed(tmp_path: Path) -> None:
    args = EvaluateArgs(
        protocol=True, learners=("ppo:shared", "tabular-q"), train_seeds=2, budget=240,
        train_overrides=("plant__horizon=2.0",), train_options='{"num_envs": 1, "n_steps": 32, "eval_episodes": 1}',
        runs_dir=str(tmp_path / "runs"), seeds=2, scan_seeds=1, n_boot=100, out=str(tmp_path / "eval"),
        baselines=("best-fixed", "nominal"), conditions=("test",), progress_bar=False,
    )  # fmt: skip
    summary = run_evaluate(args)
    tr = summary["training"]
    assert tr["budget"] == 240 and tr["train_seeds"] == 2 and tr["train_wall_s"] > 0.0
    assert set(tr["runs"]) == {"ppo-shared@0", "ppo-shared@1", "tabular-q@0", "tabular-q@1"}
    assert all(t["wall_s"] > 0.0 and t["timesteps"] >= 240 for t in tr["runs"].values())
    assert {k: len(v) for k, v in summary["runs"].items()} == {"ppo-shared": 2, "tabular-q": 2}
    agg = {(a["tuner"], a["condition"]): a for a in summary["aggregate"]}
    assert agg[("tabular-q (online)", "test")]["train_seeds"] == 2
    assert agg[("ppo-shared", "test")]["n"] == 4
    saved = json.loads((tmp_path / "eval" / "summary.json").read_text())
    assert saved["training"]["budget"] == 240


@pytest.mark.slow
def test_quick_trains_both_learners_and_compares_them(tmp_path: Path) -> None:
    args = EvaluateArgs(
        quick=True, quick_timesteps=3000, runs_dir=str(tmp_path / "runs"), seeds=2, scan_seeds=1,
        n_boot=100, out=str(tmp_path / "eval"), progress_bar=False,
    )  # fmt: skip
    summary = run_evaluate(args)
    assert set(summary["runs"]) == {"ppo-shared", "tabular-q"}
    assert {"ppo-shared@0", "tabular-q@0"} <= set(summary["quick"]["runs"])
    for t in summary["quick"]["runs"].values():
        assert 0.0 < t["env_share_of_learn"] < 1.0
    assert any(p["x"] == "ppo-shared" and p["y"] == "tabular-q (frozen)" for p in summary["improvement"])


def test_evaluate_takes_a_list_of_scenarios(tmp_path: Path) -> None:
    """--scenario A B: each preset is reported on its own (here on its baselines only)."""
    out = tmp_path / "eval"
    (tmp_path / "none").mkdir()
    code = main(
        ["evaluate", "--scenario", "default/sensor-degradation", "default/comm-delay", "--baselines", "nominal",
         "--conditions", "train", "--seeds", "1", "--n-boot", "50", "--runs-dir", str(tmp_path / "none"),
         "--out", str(out), "--workers", "1", "--no-progress-bar"]
    )  # fmt: skip
    assert code == 0
    with open(out / "episodes.csv") as f:
        rows = list(csv.DictReader(f))
    assert {r["scenario"] for r in rows} == {"default/sensor-degradation", "default/comm-delay"}
    saved = json.loads((out / "summary.json").read_text())
    assert {a["scenario"] for a in saved["aggregate"]} == {"default/sensor-degradation", "default/comm-delay"}
    assert EvaluateArgs(scenario="default/comm-delay").scenario == (
        "default/comm-delay",
    )  # one name still works
