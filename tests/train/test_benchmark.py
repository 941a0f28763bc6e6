"""The benchmark v2: the score against closed-form cases, the tuner specs and the tuner view,
open-loop schedules, the reference's safety, and the shipped reference itself."""

from __future__ import annotations

import hashlib
import math
import os
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from mas_rukf_env.agents import EventOracleTuner, widened_grid_config
from mas_rukf_env.train import benchmark as B

from mas_rukf_env.envs.base import make_config
from mas_rukf_env.envs.parallel import MasRukfParallelEnv
from mas_rukf_env.envs.view import PeekError

TASK = B.TASKS[0]
CELL = (1, 1)


def _rows(tuner, rmse, survived=None, family="baseline", task=TASK, condition="train", train_seed=-1):
    """Rows of one run: episode e has RMSE ``rmse[e]`` (nan: lost)."""
    rmse = np.asarray(rmse, dtype=float)
    surv = np.isfinite(rmse) if survived is None else np.asarray(survived, dtype=bool)
    return [
        {
            "task": task,
            "condition": condition,
            "seed": 50000 + e,
            "tuner": tuner,
            "family": family,
            "train_seed": train_seed,
            "rmse": float(v) if s else float("nan"),
            "rmse_event": float("nan"),
            "survived": float(s),
            "t_div": float("inf") if s else 10.0 + e,
        }
        for e, (v, s) in enumerate(zip(rmse, surv, strict=True))
    ]


def _cells(base: np.ndarray, condition: str = "train") -> list[dict]:
    """Every cell of the 4x4 grid: (1, 1) is ``base``, the others 10-40 % worse; (0, 0) is
    better on the first episode only (the hindsight-best cell differs per episode)."""
    out = []
    for i in range(4):
        for j in range(4):
            v = base * (1.0 + 0.1 * (abs(i - 1) + abs(j - 1)))
            if (i, j) == (0, 0):
                v = v.copy()
                v[0] = base[0] * 0.8
            out += _rows(f"fixed:{i},{j}", v, family="constant", condition=condition)
    return out


def _world(E: int = 12) -> list[dict]:
    rng = np.random.default_rng(0)
    base = rng.uniform(0.1, 0.2, E)
    return (
        _cells(base)
        + _rows(B.EVENT_ORACLE, base * 0.7, family="ceiling (privileged)")
        + _rows(B.RUKF, base * 1.05)
    )


def test_gain_is_0_at_the_best_constant_and_the_geometric_mean_ratio_elsewhere() -> None:
    rows = _world()
    board = B.scores(rows, {TASK: CELL}, (TASK,), ("train",), n_boot=200)
    t = board["tuners"]
    g = lambda n: t[n]["conditions"]["train"]["tasks"][TASK]["gain"]  # noqa: E731
    assert g(B.BEST)[0] == pytest.approx(0.0, abs=1e-12)
    assert g(B.RUKF)[0] == pytest.approx(-5.0)  # every episode 5 % above: the CI is the point
    assert g(B.RUKF)[1] == pytest.approx(-5.0) and g(B.RUKF)[2] == pytest.approx(-5.0)
    assert g(B.EVENT_ORACLE)[0] == pytest.approx(30.0)
    assert g(B.CEILING)[0] == pytest.approx(30.0)  # the event oracle is better on every episode
    assert board["tasks"][TASK]["train"]["ceiling_gain"] == pytest.approx(30.0)
    hs = g(B.HINDSIGHT)[0]  # (0, 0) on episode 0 only: 20 % there, 0 elsewhere
    assert hs == pytest.approx(100 * (1 - math.exp(math.log(0.8) / 12)))
    rk = t[B.RUKF]["conditions"]["train"]["tasks"][TASK]
    assert rk["share_of_ceiling"] == pytest.approx(math.log(1.05) / math.log(0.7))
    assert rk["vs"][B.BEST]["win_share"] == 0.0
    assert t[B.RUKF]["conditions"]["train"]["aggregate"]["vs"][B.BEST]["p_improve"][0] == 0.0


def test_a_lost_episode_counts_in_survival_not_in_accuracy() -> None:
    """A tuner 10 % better where it keeps the plant, lost on 3 of 12: gain 10 %, survival 9/12
    with its Wilson interval; v1's penalised score is dominated by the losses instead."""
    rows = _world()
    base = np.array([r["rmse"] for r in rows if r["tuner"] == "fixed:1,1"])
    v = base * 0.9
    v[:3] = np.nan
    rows += _rows("lossy", v)
    board = B.scores(rows, {TASK: CELL}, (TASK,), ("train",), n_boot=200)
    e = board["tuners"]["lossy"]["conditions"]["train"]["tasks"][TASK]
    assert e["gain"][0] == pytest.approx(10.0)
    assert e["survival"][:2] == (9, 12) and e["joint_episodes"] == 9
    lo, hi = B.wilson(9, 12)
    assert e["survival"][2:] == (lo, hi) and lo == pytest.approx(0.4677, abs=1e-3)
    assert B.wilson(0, 10)[1] == pytest.approx(0.2775, abs=1e-3)
    v1 = B.penalised(rows, {TASK: CELL}, 10.0, (TASK,), ("train",))
    assert v1["lossy"]["train"] < -50  # three 10 m episodes against a 0.3 mm-scale headroom
    warn = B.board.warnings_of(board, threshold=0.2)
    assert any(w.startswith("lossy lost most episodes on sensor-degradation train (3/12)") for w in warn)


def test_run_level_probability_of_improvement_is_rliable_s() -> None:
    """Five runs, three 10 % better and two 10 % worse than the best constant on every episode:
    P(X > best constant) = 3/5; against runs that are all worse, 1."""
    rows = _world()
    base = np.array([r["rmse"] for r in rows if r["tuner"] == "fixed:1,1"])
    for s, f in enumerate((0.9, 0.9, 0.9, 1.1, 1.1)):
        rows += _rows("learner", base * f, family="learner", train_seed=s)
    board = B.scores(rows, {TASK: CELL}, (TASK,), ("train",), n_boot=300)
    ag = board["tuners"]["learner"]["conditions"]["train"]["aggregate"]
    assert ag["vs"][B.BEST]["p_improve"][0] == pytest.approx(0.6)
    assert ag["vs"][B.RUKF]["p_improve"][0] == pytest.approx(0.6)
    e = board["tuners"]["learner"]["conditions"]["train"]["tasks"][TASK]
    assert e["train_seeds"] == 5 and len(e["per_seed_gain"]) == 5
    lo, hi = ag["vs"][B.BEST]["p_improve"][1:]
    assert 0.0 <= lo <= 0.6 <= hi <= 1.0 and hi - lo > 0.2  # an interval over the runs


def test_aggregate_weighs_tasks_equally_whatever_their_scale() -> None:
    """A task of mm-scale errors and one of dm-scale: the same 10 % gain on both is 10 %."""
    other = B.TASKS[3]
    rows = []
    for task, scale in ((TASK, 0.3), (other, 0.003)):
        base = np.full(6, scale)
        rows += [dict(r, task=task) for r in _cells(base)]
        rows += _rows("x", base * 0.9, task=task)
    board = B.scores(rows, {TASK: CELL, other: CELL}, (TASK, other), ("train",), n_boot=100)
    ag = board["tuners"]["x"]["conditions"]["train"]["aggregate"]
    assert ag["tasks"] == 2 and ag["gain"][0] == pytest.approx(10.0)
    assert ag["iqm_gain"][0] == pytest.approx(10.0)


def test_stability_and_best_cell_of_a_scan() -> None:
    """A scan where (1, 1) is best on 70 % of the episodes and (2, 2) on the rest."""
    rng = np.random.default_rng(1)
    scan = []
    for s in range(60):
        good = (1, 1) if rng.random() < 0.7 else (2, 2)
        for i in range(4):
            for j in range(4):
                r = 0.2 if (i, j) == good else (0.21 if (i, j) in ((1, 1), (2, 2)) else 0.5)
                scan.append({"seed": s, "cell": (i, j), "rmse": r, "survived": 1.0, "t_div": float("inf")})
    assert B.best_cell(scan, (4, 4), 50.0) == (1, 1)
    st = B.stability(scan, (4, 4), 50.0, n=100)
    assert st["cell"] == [1, 1] and 0.8 < st["share"] <= 1.0
    # survival first: a cell that loses an episode is never the best constant
    scan += [{"seed": 99, "cell": (i, j), "rmse": 0.1, "survived": float((i, j) != (1, 1)), "t_div": 5.0}
             for i in range(4) for j in range(4)]  # fmt: skip
    assert B.best_cell(scan, (4, 4), 50.0) == (2, 2)


def test_fit_clock_takes_the_best_cell_per_window_and_skips_cells_that_lose() -> None:
    rows = []
    for s in range(3):
        for c, wins in (((1, 1), [0.1, 0.3]), ((2, 1), [0.2, 0.2]), ((0, 0), [0.05, 0.05])):
            rows.append(
                {"seed": s, "cell": c, "survived": float(c != (0, 0)), "win_0": wins[0], "win_1": wins[1]}
            )
    assert B.fit_clock(rows, 10.0, 5.0) == ((0.0, (1, 1)), (5.0, (2, 1)))


def test_schedule_tuner_counts_its_own_decisions() -> None:
    t = B.ScheduleTuner(B.V1_SCHEDULE)
    assert [t.cell_at(x) for x in (0.0, 4.9, 5.0, 9.99, 10.0, 40.0)] == [(1, 1)] * 2 + [(2, 1)] * 2 + [
        (1, 1)
    ] * 2
    with pytest.raises(ValueError, match="first at 0"):
        B.ScheduleTuner([(1.0, (1, 1))])


def test_batched_schedule_episodes_equal_run_policy_one_by_one() -> None:
    from mas_rukf_env.train.benchmark.episodes import batched_schedule_rows

    from mas_rukf_env.policy_runner import run_policy

    cfg = make_config(TASK, True, "train", plant__horizon=6.0)
    tuner = B.ScheduleTuner([(0.0, (1, 1)), (2.0, (3, 0)), (4.0, (0, 2))])
    seeds = [50001, 50002]
    got = batched_schedule_rows(tuner, cfg, seeds)
    for s, row in zip(seeds, got, strict=True):
        np.testing.assert_equal(row, B.episode_row(run_policy(cfg, tuner, s, view=True), cfg))


PEEKERS = """
class ReadsTheState:
    action_mode = "cell"

    def reset(self, env):
        self.v = env.core.state.vscale  # the true noise factors

    def act(self, observations, infos):
        return {a: 5 for a in observations}


class ReadsTheError(ReadsTheState):
    def reset(self, env):
        pass

    def act(self, observations, infos):
        return {a: (5 if infos[a]["rmse"] < 1 else 6) for a in observations}


class Declared(ReadsTheState):
    privileged = True


class SlowDecision(ReadsTheError):
    def act(self, observations, infos):
        import time
        time.sleep(0.2)
        return {a: 5 for a in observations}


class Broken:
    def __init__(self):
        raise RuntimeError("no such weights file")
"""


@pytest.fixture
def peekers(tmp_path, monkeypatch):
    (tmp_path / "peekers.py").write_text(PEEKERS)
    monkeypatch.syspath_prepend(str(tmp_path))
    yield "peekers"
    sys.modules.pop("peekers", None)


def test_a_peeking_tuner_is_refused_and_a_declared_one_ranks_with_the_ceilings(peekers) -> None:
    cfg = make_config(TASK, True, "train", plant__horizon=2.0)
    (state,) = B.resolve_tuners([f"{peekers}:ReadsTheState"])
    with pytest.raises(PeekError, match=r"^tuner 'peekers:ReadsTheState': core.state: not deployable"):
        B.benchmark_episode(state, cfg, 50000, CELL)
    (err,) = B.resolve_tuners([f"{peekers}:ReadsTheError"])
    with pytest.raises(KeyError, match="rmse"):
        B.benchmark_episode(err, cfg, 50000, CELL)
    (dec,) = B.resolve_tuners([f"{peekers}:Declared"])
    assert dec.privileged and dec.family == "user (privileged)"
    assert B.benchmark_episode(dec, cfg, 50000, CELL)["survived"] == 1.0


def test_a_peeking_tuner_is_one_line_at_the_command_line(peekers, tmp_path, capsys) -> None:
    from mas_rukf_env.train.cli import main

    argv = ["benchmark", f"{peekers}:ReadsTheState", "--tasks", TASK, "--conditions", "train",
            "--seeds", "2", "--workers", "1", "--no-progress-bar", "--out", str(tmp_path / "o")]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith(
        "mas-rukf benchmark: error: tuner 'peekers:ReadsTheState': core.state: not deployable"
    )
    assert not any("Traceback" in line for line in err)


def test_a_slow_decision_and_a_failing_factory_are_one_line_errors(peekers) -> None:
    from mas_rukf_env.train.benchmark.episodes import DecisionTimeout

    cfg = make_config(TASK, True, "train", plant__horizon=1.0)
    (slow,) = B.resolve_tuners([f"{peekers}:SlowDecision"])
    with pytest.raises(DecisionTimeout, match=r"SlowDecision'.*act\(\) took .* over the per-decision limit"):
        B.benchmark_episode(slow, cfg, 50000, CELL, decision_limit=0.05)
    with pytest.raises(
        ValueError, match=r"^tuner 'peekers:Broken': its factory raised RuntimeError: no such weights file$"
    ):
        B.resolve_tuners([f"{peekers}:Broken"])


def _digest(folder: str) -> dict[str, str]:
    return {
        n: hashlib.sha256(open(os.path.join(folder, n), "rb").read()).hexdigest()
        for n in sorted(os.listdir(folder))
        if os.path.isfile(os.path.join(folder, n))
    }


def test_update_reference_writes_a_user_folder_never_the_installed_package(tmp_path, monkeypatch) -> None:
    before = _digest(B.REFERENCE)
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "data"))
    monkeypatch.delenv("MAS_RUKF_REFERENCE", raising=False)
    with pytest.raises(ValueError, match="shipped inside the package"):
        B.run_benchmark(B.BenchmarkArgs(tuners=("fixed:2,2",), reference=B.REFERENCE, update_reference=True,
                                        out=str(tmp_path / "o"), progress_bar=False))  # fmt: skip
    board = B.run_benchmark(
        B.BenchmarkArgs(tuners=("fixed:2,2",), tasks=(B.TASKS[3],), conditions=("train",), seeds=2,
                        update_reference=True, out=str(tmp_path / "o"), progress_bar=False, n_boot=20, workers=1)
    )  # fmt: skip
    user = B.user_reference()
    assert user.startswith(str(tmp_path / "data"))
    rows, meta = B.load_reference(user)
    assert any(r["tuner"] == "fixed:2,2" for r in rows) and meta["version"] == 2
    assert "fixed:2,2" in board["tuners"]
    assert _digest(B.REFERENCE) == before


def test_a_reference_whose_files_do_not_belong_together_is_refused(tmp_path) -> None:
    rows = _world(4)
    B.write_reference(str(tmp_path), rows, [], {"best_cells": {TASK: [1, 1]}})
    back, meta = B.load_reference(str(tmp_path))
    assert len(back) == len(rows) and meta["best_cells"] == {TASK: [1, 1]}
    B.write_reference(str(tmp_path / "b"), rows[:-1], [], {})
    os.replace(tmp_path / "b" / "rows.csv.gz", tmp_path / "rows.csv.gz")
    with pytest.raises(ValueError, match="SHA-256 differs"):
        B.load_reference(str(tmp_path))


def test_rebuilding_one_task_keeps_the_others_whole(tmp_path, capsys) -> None:
    """``--build-reference --tasks T`` into a folder that holds a reference: the other tasks'
    rows, scan and settings stay; T's rows (its learners' too) and settings go, to be rebuilt."""
    from mas_rukf_env.train.benchmark.command import _kept_by_rebuild

    a, b = B.TASKS[0], B.TASKS[3]
    rows = [r for t in (a, b) for r in _rows(B.RUKF, [0.1, 0.2], task=t)]
    rows += [r for t in (a, b) for r in _rows("ppo", [0.1, 0.1], family="learner", task=t, train_seed=0)]
    scan = [{"task": t, "seed": 30000, "cell": (1, 1), "rmse": 0.1, "survived": 1.0, "t_div": math.inf}
            for t in (a, b)]  # fmt: skip
    per_task = {t: [1, 1] for t in (a, b)}
    meta = {"best_cells": per_task, "stability": per_task, "clock": per_task, "scan_seeds": 2, "seeds": 2}
    B.write_reference(str(tmp_path), rows, scan, meta)
    args = B.BenchmarkArgs(tasks=(b,), scan_seeds=2, seeds=2, reference=str(tmp_path), progress_bar=False)
    kept, got = _kept_by_rebuild(str(tmp_path), args)
    assert {r["task"] for r in kept} == {a} and len(kept) == 4
    assert {r["task"] for r in got["scan"]} == {a}
    assert all(set(got[k]) == {a} for k in ("best_cells", "stability", "clock"))
    assert "learner rows are dropped (ppo)" in capsys.readouterr().err
    # built on other seed counts: nothing is kept, and it says so
    other = B.BenchmarkArgs(tasks=(b,), scan_seeds=100, seeds=2, reference=str(tmp_path), progress_bar=False)
    assert _kept_by_rebuild(str(tmp_path), other) == ([], {})
    assert "rebuilding every task" in capsys.readouterr().err
    assert _kept_by_rebuild(str(tmp_path / "empty"), args) == ([], {})


def test_tuner_specs_resolve() -> None:
    got = B.resolve_tuners(
        ["rukf", "fixed:1,2", "heuristic", "event-oracle", "v1-schedule", "clock-schedule"]
    )
    assert [e.kind for e in got] == ["simulate", "simulate", "policy", "event", "schedule", "schedule"]
    assert got[3].privileged and got[3].family.startswith("ceiling")
    assert not got[2].privileged
    (oracle,) = B.resolve_tuners(["nearest-oracle"])
    assert oracle.privileged
    with pytest.raises(ValueError, match="computed from the reference"):
        B.resolve_tuners([B.BEST])


def test_bad_arguments_are_refused() -> None:
    with pytest.raises(ValueError, match="tasks"):
        B.BenchmarkArgs(tasks=("default/comm-delay",))
    with pytest.raises(ValueError, match="seeds"):
        B.BenchmarkArgs(seeds=1)
    with pytest.raises(ValueError, match="decision_limit"):
        B.BenchmarkArgs(decision_limit=-1)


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


def test_cli_help() -> None:
    out = subprocess.run(
        [sys.executable, "-c", "from mas_rukf_env.train.cli import main; main(['benchmark', '--help'])"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "module:callable" in out and "--runs-dir" in out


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
        np.testing.assert_equal(row, want)  # bit for bit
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
    got = B.benchmark_episode(entry, cfg, 50000, None)
    want = B.episode_row(mre.simulate(cfg, "fixed:1,1", seed=50000, record=True), cfg)
    assert got == pytest.approx(want, rel=1e-9, nan_ok=True)


def test_the_sweep_resumes_from_what_the_reference_holds() -> None:
    """benchmarks/suite_remaining.py: a job is done when the reference has its label, task, seed."""
    import importlib.util
    import json

    from mas_rukf_env.train import sweep

    path = Path(__file__).resolve().parents[2] / "benchmarks" / "suite_remaining.py"
    spec = importlib.util.spec_from_file_location("suite_remaining", path)
    assert spec is not None and spec.loader is not None
    R = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(R)

    config = sweep.load_config(os.path.join(R.HERE, "suite-v2-sweep.json"))
    jobs = sweep.expand(config)
    assert len(jobs) == 40
    row = {"task": "bench/sensor-degradation", "train_seed": 3}
    rows = [
        {**row, "tuner": "ppo-shared-h4"},
        {**row, "tuner": "tabular-q (frozen)"},  # tabular Q is done with both of its labels only
        {**row, "tuner": "ppo-shared-h4", "task": "default/comm-delay"},
    ]
    todo, summary = R.remaining(config, rows)
    assert len(todo) == 39
    assert summary[("ppo-shared-h4", "bench/sensor-degradation")] == {"have": [3], "missing": [0, 1, 2, 4]}
    assert summary[("tabular-q (frozen)", "bench/sensor-degradation")]["have"] == []
    rest = sweep.expand(json.loads(json.dumps(R.remaining_config(config, todo, "suite-v2-sweep.json"))))
    by_name = {j.name: j for j in jobs}
    assert len(rest) == 39 and all(by_name[j.name].args == j.args for j in rest)  # same names, options


def _shipped_rows(label: str, task: str, train_seed: int, condition: str, seeds: list[int]) -> list[dict]:
    rows, _ = B.load_reference()
    got = {
        r["seed"]: r
        for r in rows
        if r["tuner"] == label
        and r["task"] == task
        and r["train_seed"] == train_seed
        and r["condition"] == condition
    }
    return [got[s] for s in seeds]


def test_every_learner_of_the_reference_ships_as_an_agent() -> None:
    from mas_rukf_env.train.benchmark.agents import load_agent, shipped_agents

    rows, _ = B.load_reference()
    learners = {(r["tuner"], r["task"], r["train_seed"]) for r in rows if r["family"].startswith("learner")}
    have = set()
    for d in shipped_agents():
        a = load_agent(d)
        labels = [f"{a.label} (frozen)", f"{a.label} (online)"] if a.args.algo == "tabular-q" else [a.label]
        have |= {(lab, a.args.scenario, a.args.seed) for lab in labels}
    assert learners and learners <= have


@pytest.mark.parametrize("which", [0, -1])
def test_shipped_agents_rescore_to_their_rows(which: int) -> None:
    """Two shipped learners, three episodes per condition, on today's code: the same rows as
    the reference (6 significant digits), so a change that moves them is caught here."""
    from mas_rukf_env.train.benchmark import episodes as EP
    from mas_rukf_env.train.benchmark.agents import shipped_agents

    agents = shipped_agents()
    assert agents, "no shipped agents"
    folder = agents[which]
    _, meta = B.load_reference()
    seeds = [B.EVAL_SEED0 + k for k in range(3)]
    rows, _ = B.load_reference()
    shipped = {r["tuner"] for r in rows}
    entries = [e for e in B.resolve_tuners([folder]) if e.label in shipped]  # (tabular Q: online only)
    assert entries
    for entry in entries:
        for cond in B.CONDITIONS:
            got = EP.job({"entry": entry, "task": entry.task, "condition": cond, "seeds": seeds,
                          "best": meta["best_cells"][entry.task]})  # fmt: skip
            want = _shipped_rows(entry.label, entry.task, entry.train_seed, cond, seeds)
            for g, w in zip(got, want, strict=True):
                assert g["survived"] == w["survived"], (entry.label, cond, g["seed"])
                np.testing.assert_allclose(g["rmse"], w["rmse"], rtol=5e-6, equal_nan=True)


def test_a_tampered_agent_is_refused(tmp_path) -> None:
    import shutil

    from mas_rukf_env.train.benchmark.agents import load_agent, shipped_agents

    src = shipped_agents()[0]
    dst = tmp_path / "agent"
    shutil.copytree(src, dst)
    load_agent(str(dst))
    target = "policy.npz" if (dst / "policy.npz").exists() else "q_tables.npz"
    data = bytearray((dst / target).read_bytes())
    data[-10] ^= 0xFF
    (dst / target).write_bytes(bytes(data))
    with pytest.raises(ValueError, match="SHA-256 differs"):
        load_agent(str(dst))


def test_open_loop_schedules_score_near_zero_on_every_task_and_condition() -> None:
    """The shipped reference: neither v1's schedule nor the best clock schedule fitted on the
    scan beats the best constant by more than 2 % on any task and condition (their timing is
    random; on the stationary control the switches are spread over the whole horizon, without
    which the clock kept +4.4 % there: docs/benchmark.md), and neither's run-level
    P(X > best constant) is above 0.5 on any condition."""
    rows, meta = B.load_reference()
    board = B.scores(rows, meta["best_cells"], n_boot=200)
    for name in (B.V1, B.CLOCK):
        for cond in B.CONDITIONS:
            c = board["tuners"][name]["conditions"][cond]
            assert len(c["tasks"]) == len(B.TASKS)
            for task, e in c["tasks"].items():
                assert e["gain"][0] < 2.0, (name, cond, task, e["gain"])
            assert c["aggregate"]["gain"][0] < 0.0, (name, cond)
            assert c["aggregate"]["vs"][B.BEST]["p_improve"][0] <= 0.5, (name, cond)


def test_the_shipped_reference_covers_the_suite() -> None:
    rows, meta = B.load_reference()
    assert meta["version"] == 2 and meta["tasks"] == list(B.TASKS)
    assert set(meta["best_cells"]) == set(B.TASKS)
    assert meta["scan_seeds"] >= 100 and meta["seeds"] >= 100
    for task in B.TASKS:
        assert 0 < meta["stability"][task]["share"] <= 1
        for t in (*B.REFERENCE_BASELINES, "fixed:0,0", "fixed:3,3"):
            n = sum(1 for r in rows if r["tuner"] == t and r["task"] == task)
            assert n == meta["seeds"] * len(B.CONDITIONS), (t, task)
    learners = [r for r in rows if r["family"] == "learner"]
    for (tuner, task), k in Counter((r["tuner"], r["task"]) for r in learners).items():
        seeds = {r["train_seed"] for r in learners if r["tuner"] == tuner and r["task"] == task}
        assert len(seeds) >= 5 and k >= 50 * len(B.CONDITIONS) * len(seeds), (tuner, task)


def test_a_learner_on_a_subset_of_the_episodes_is_scored_on_those_paired(monkeypatch) -> None:
    """A tuner run on the first 8 of 12 episodes is scored there (against the best constant's
    same 8); below MIN_EPISODES it gets no score."""
    from mas_rukf_env.train.benchmark import score

    rows = _world()
    base = np.array([r["rmse"] for r in rows if r["tuner"] == "fixed:1,1"])
    v = base * 0.9
    v[8:] *= 10  # (dropped below: the score must not see these)
    rows += [r for r in _rows("part", v) if r["seed"] < 50008]
    board = B.scores(rows, {TASK: CELL}, (TASK,), ("train",), n_boot=100)
    assert "train" not in board["tuners"]["part"]["conditions"]  # 8 < min(50, 12)
    monkeypatch.setattr(score, "MIN_EPISODES", 8)
    board = B.scores(rows, {TASK: CELL}, (TASK,), ("train",), n_boot=100)
    e = board["tuners"]["part"]["conditions"]["train"]["tasks"][TASK]
    assert e["gain"][0] == pytest.approx(10.0) and e["survival"][:2] == (8, 8)
    assert e["vs"][B.RUKF]["paired_gain"][0] == pytest.approx(100 * (1 - 0.9 / 1.05))
