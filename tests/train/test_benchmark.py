"""The benchmark: normalised scores against closed-form cases, the tuner specs, the event oracle,
the shipped reference, and (slow) one whole run of a built-in tuner."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mas_rukf_env.agents import EventOracleTuner, widened_grid_config
from mas_rukf_env.train import benchmark as B

from mas_rukf_env.envs.base import make_config
from mas_rukf_env.envs.parallel import MasRukfParallelEnv

TASK = B.TASKS[0]


def _rows(tuner: str, values: np.ndarray, family: str = "baseline", task: str = TASK) -> list[dict]:
    """Rows of ``values`` ``(S, E)``: S training seeds, E episodes (half train, half test)."""
    S, E = values.shape
    out = []
    for s in range(S):
        for e in range(E):
            v = float(values[s, e])
            out.append(
                {
                    "task": task,
                    "condition": "train" if e < E // 2 else "test",
                    "seed": 20000 + e,
                    "tuner": tuner,
                    "family": family,
                    "train_seed": s if S > 1 else -1,
                    "rmse_pen": v,
                    "rmse": v,
                    "rmse_event": v,
                    "survived": float(v < B.PENALTY),
                }
            )
    return out


def _reference(E: int = 8) -> list[dict]:
    rng = np.random.default_rng(0)
    base = rng.uniform(0.1, 0.2, (1, E))
    rows = _rows(B.BEST, base) + _rows(B.HINDSIGHT, base - 0.02) + _rows(B.EVENT_ORACLE, base - 0.05)
    rows += _rows(B.RUKF, base + 0.01)
    return rows + B.ceiling_rows(rows)


def test_scores_are_0_at_the_best_constant_and_1_at_the_ceiling() -> None:
    rows = _reference()
    board = B.scores(rows, (TASK,), n_boot=200)
    t = board["tuners"]
    assert t[B.BEST]["tasks"][TASK]["score"][0] == pytest.approx(0.0, abs=1e-12)
    assert t[B.CEILING]["tasks"][TASK]["score"][0] == pytest.approx(1.0)
    # the event oracle is 0.05 below everywhere: it is the ceiling of every episode
    assert t[B.EVENT_ORACLE]["tasks"][TASK]["score"][0] == pytest.approx(1.0)
    assert t[B.HINDSIGHT]["tasks"][TASK]["score"][0] == pytest.approx(0.4)
    assert t[B.RUKF]["tasks"][TASK]["score"][0] == pytest.approx(-0.2)
    assert board["tasks"][TASK]["headroom"] > 0


def test_a_learner_s_score_per_seed_interval_and_paired_difference() -> None:
    rows = _reference()
    bc = np.array([[r["rmse_pen"] for r in rows if r["tuner"] == B.BEST]])
    # seed 0 reaches half the headroom, seed 1 is 0.01 worse than the best constant everywhere
    learner = np.vstack([bc - 0.025, bc + 0.01])
    rows += _rows("ppo", learner, family="learner")
    res = B.scores(rows, (TASK,), n_boot=500)["tuners"]["ppo"]
    v = res["tasks"][TASK]
    assert v["per_seed_score"] == pytest.approx([0.5, -0.2])
    assert v["score"][0] == pytest.approx(0.15)
    assert v["score"][1] <= 0.15 <= v["score"][2]
    assert v["seeds_beating_best_constant"] == 1 and v["train_seeds"] == 2
    assert v["diff_vs_best"][0] == pytest.approx(-0.0075)
    assert v["diff_vs_rukf"][0] == pytest.approx(-0.0175)
    assert res["aggregate"]["tasks"] == 1
    assert res["aggregate"]["mean"][0] == pytest.approx(0.15)
    # P(better than the best constant): seed 0 wins every episode, seed 1 none
    assert res["aggregate"]["poi_vs_best_constant"] == pytest.approx(0.5)


def test_a_tuner_missing_episodes_gets_no_score() -> None:
    rows = _reference()
    bc = np.array([[r["rmse_pen"] for r in rows if r["tuner"] == B.BEST]])
    rows += [r for r in _rows("partial", bc) if r["condition"] == "train"]
    assert "aggregate" not in B.scores(rows, (TASK,), n_boot=50)["tuners"]["partial"]


def test_markdown_and_figure(tmp_path) -> None:
    rows = _reference()
    board = B.by_condition(rows, (TASK,), n_boot=50)
    assert set(board["conditions"]) == set(B.CONDITIONS)
    for c in B.CONDITIONS:  # each condition alone: its own episodes only
        assert board["conditions"][c]["tasks"][TASK]["episodes"] == sum(
            1 for r in rows if r["tuner"] == B.BEST and r["condition"] == c
        )
    md = B.markdown(board, (TASK,), highlight=(B.RUKF,))
    assert "**rukf**" in md and "sensor-degradation" in md
    assert "Per task, train condition" in md and "Per task, test condition" in md
    path = B.figure(board, str(tmp_path / "s.png"))
    assert os.path.getsize(path) > 1000


def test_rows_round_trip_byte_stable(tmp_path) -> None:
    rows = _reference()
    p1, p2 = tmp_path / "a.csv.gz", tmp_path / "b.csv.gz"
    B.write_rows(str(p1), rows)
    B.write_rows(str(p2), rows)
    assert p1.read_bytes() == p2.read_bytes()
    os.makedirs(tmp_path / "ref")
    B.write_rows(str(tmp_path / "ref" / "rows.csv.gz"), rows)
    back, meta = B.load_reference(str(tmp_path / "ref"))
    assert meta == {} and len(back) == len(rows)
    assert back[0]["rmse_pen"] == pytest.approx(rows[0]["rmse_pen"], rel=1e-5)


@pytest.mark.parametrize(
    "spec, match",
    [
        ("no-such-tuner", "not a built-in name"),
        ("fixed:9,9x", "fixed"),
        ("os.path:no_such_function", "cannot import"),
        ("", "non-empty"),
    ],
)
def test_bad_tuner_specs_are_named(spec: str, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        B.resolve_tuners([spec])


def test_tuner_specs_resolve() -> None:
    got = B.resolve_tuners(
        ["rukf", "fixed:1,2", "heuristic", "event-oracle", "os.path:curdir".replace("curdir", "join")]
    )
    assert [e.kind for e in got] == ["simulate", "simulate", "policy", "event", "factory"]
    assert got[3].family.startswith("ceiling")


def test_bad_arguments_are_refused() -> None:
    with pytest.raises(ValueError, match="tasks"):
        B.BenchmarkArgs(tasks=("default/comm-delay",))
    with pytest.raises(ValueError, match="seeds"):
        B.BenchmarkArgs(seeds=1)


def test_event_oracle_holds_its_base_cell_without_events_and_scales_r_in_one() -> None:
    cfg = make_config(TASK, True, "train", plant__horizon=3.0, events__event_earliest=0.5)
    wide = widened_grid_config(cfg)
    g = cfg.grid
    lq, lr = np.log10(g.q_values[1]), np.log10(g.r_values[1])
    env = MasRukfParallelEnv(scenario=wide, action_mode="continuous")
    tuner = EventOracleTuner(lq, lr)
    obs, infos = env.reset(seed=4)
    tuner.reset(env)
    T = cfg.tuning.period
    seen_event = False
    while env.agents:
        k = int(env.core.state.k[0])
        v = np.asarray(env.core.state.vscale[0])[k : k + T]
        obs, _, _, _, infos = env.step(tuner.act(obs, infos))
        logs = env.core.log_scales[0]  # (A, 2): the output filter's log10 q, log10 r
        want_r = lr + np.log10((v**2).mean(axis=0))
        np.testing.assert_allclose(logs[:, 1], want_r, atol=1e-9)
        np.testing.assert_allclose(logs[:, 0], lq, atol=1e-9)  # no process bursts in this task
        seen_event |= bool((want_r > lr + 0.5).any())
    assert seen_event


def test_the_shipped_reference_covers_the_suite() -> None:
    rows, meta = B.load_reference()
    assert meta["tasks"] == list(B.TASKS)
    assert set(meta["best_cells"]) == set(B.TASKS)
    for task in B.TASKS:
        for t in B.REFERENCE_BASELINES:
            n = sum(1 for r in rows if r["tuner"] == t and r["task"] == task)
            assert n == meta["seeds"] * len(B.CONDITIONS), (t, task)
    board = B.scores(rows + B.ceiling_rows(rows), n_boot=50)
    assert set(board["tasks"]) == set(B.TASKS)


def test_cli_help() -> None:
    out = subprocess.run(
        [sys.executable, "-c", "from mas_rukf_env.train.cli import main; main(['benchmark', '--help'])"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "module:callable" in out and "--runs-dir" in out


@pytest.mark.slow
def test_a_run_of_rukf_on_the_whole_suite_prints_scores(tmp_path) -> None:
    board = B.run_benchmark(
        B.BenchmarkArgs(tuners=("rukf",), out=str(tmp_path), workers=2, progress_bar=False)
    )
    assert board["tuners"]["rukf"]["aggregate"]["tasks"] == len(B.TASKS)
    assert (tmp_path / "leaderboard.md").exists() and (tmp_path / "scores.png").exists()


@pytest.mark.parametrize("obs_history", [1, 3])
def test_batched_policy_episodes_equal_run_policy_one_by_one(obs_history: int) -> None:
    """An (untrained, deterministic) SB3 policy: the batched evaluator's rows are run_policy's."""
    from mas_rukf_env.agents import SB3PolicyTuner
    from stable_baselines3 import PPO

    from mas_rukf_env.envs.sb3 import make_sb3_env
    from mas_rukf_env.policy_runner import run_policy

    cfg = make_config(TASK, True, "test", plant__horizon=2.5, events__event_earliest=0.5)
    venv = make_sb3_env(cfg, num_envs=1, obs_history=obs_history)
    model = PPO("MlpPolicy", venv, seed=0, device="cpu", n_steps=8, batch_size=8)
    tuner = SB3PolicyTuner(model, True, "shared", "move", None, obs_history)
    seeds = [20001, 20002, 20003]
    got = B.batched_policy_rows(tuner, cfg, seeds)
    for s, row in zip(seeds, got, strict=True):
        want = B.episode_row(run_policy(cfg, tuner, s), cfg)
        np.testing.assert_equal(row, want)  # bit for bit (nan t_div of a surviving episode)
    assert any(np.isfinite(r["rmse_event"]) for r in got)


HOLD_CELL = """
class HoldCell:
    action_mode = "cell"

    def reset(self, env):
        pass

    def act(self, observations, infos):
        return {a: 5 for a in observations}  # cell index i * 4 + j: here (1, 1)


def make_tuner():
    return HoldCell()
"""


def test_the_docs_own_tuner_example_runs_and_holds_its_cell(tmp_path, monkeypatch) -> None:
    """docs/benchmark.md's "add your own tuner" factory: it resolves, runs, and holds (1, 1)."""
    import mas_rukf_env as mre

    docs = (Path(__file__).resolve().parents[2] / "docs" / "benchmark.md").read_text()
    assert "return {a: 5 for a in observations}" in docs and "def make_tuner():" in docs
    (tmp_path / "my_hold_cell.py").write_text(HOLD_CELL)
    monkeypatch.syspath_prepend(str(tmp_path))
    (entry,) = B.resolve_tuners(["my_hold_cell:make_tuner"])
    assert entry.kind == "factory"
    cfg = make_config(TASK, True, "train", plant__horizon=3.0)
    got = B.benchmark_episode(entry, cfg, 20000, None)
    want = B.episode_row(mre.simulate(cfg, "fixed:1,1", seed=20000, record=True), cfg)
    assert got == pytest.approx(want, rel=1e-9, nan_ok=True)


def test_the_sweep_resumes_from_what_the_reference_holds(tmp_path) -> None:
    """benchmarks/suite_remaining.py: a job is done when the reference has its label, task, seed."""
    import importlib.util
    import json

    from mas_rukf_env.train import sweep

    path = Path(__file__).resolve().parents[2] / "benchmarks" / "suite_remaining.py"
    spec = importlib.util.spec_from_file_location("suite_remaining", path)
    assert spec is not None and spec.loader is not None
    R = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(R)

    config = sweep.load_config(os.path.join(R.HERE, "suite-sweep.json"))
    jobs = sweep.expand(config)
    assert len(jobs) == 80
    row = {"task": "default/sensor-degradation", "train_seed": 3}
    rows = [
        {**row, "tuner": "ppo-shared-h4"},
        {**row, "tuner": "tabular-q (frozen)"},  # tabular Q is done with both of its labels only
        {**row, "tuner": "ppo-shared-h4", "task": "default/comm-delay"},
    ]
    todo, summary = R.remaining(config, rows)
    assert len(todo) == 79
    assert summary[("ppo-shared-h4", "default/sensor-degradation")] == {"have": [3], "missing": [0, 1, 2, 4]}
    assert summary[("tabular-q (frozen)", "default/sensor-degradation")]["have"] == []
    rest = sweep.expand(json.loads(json.dumps(R.remaining_config(config, todo, "suite-sweep.json"))))
    by_name = {j.name: j for j in jobs}
    assert len(rest) == 79 and all(by_name[j.name].args == j.args for j in rest)  # same names, options
    # the shipped reference holds all 80 runs: nothing left to write
    out = tmp_path / "rest.json"
    assert R.main(["--write", str(out)]) == 0
    assert not out.exists()
