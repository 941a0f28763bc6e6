"""mas-rukf train: smoke runs through the CLI, determinism, resume, atomic checkpoints."""

from __future__ import annotations

import json
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from mas_rukf_env.agents import SB3PolicyTuner, TabularQTuner, load_q_tables
from mas_rukf_env.train.cli import main
from mas_rukf_env.train.learn.train import (
    TrainArgs,
    latest_checkpoint,
    load_run,
    load_vecnormalize,
    resolve_args,
    state_classes,
)

import mas_rukf_env as mre
from mas_rukf_env.atomic import load_state, sha256_file

ROOT = Path(__file__).resolve().parents[2]
SHORT = ["--overrides", "plant__horizon=2.0"]  # 20 decision periods per episode
# one scenario copy = 6 sub-envs; PPO rollouts of 32 steps = 192 timesteps
TINY = ["--num-envs", "1", "--no-progress-bar", "--eval-episodes", "1", *SHORT]


def _train(tmp_path: Path, *extra: str) -> Path:
    before = set(tmp_path.glob("*"))
    assert main(["train", "--runs-dir", str(tmp_path), *TINY, *extra]) == 0
    (run,) = set(tmp_path.glob("*")) - before
    return run


def rewind(run: Path, t: int) -> None:
    """The run folder as it was right after its checkpoint at timestep ``t`` (later checkpoint
    files and manifests removed, ``latest.json`` = that checkpoint's manifest)."""
    ck = run / "checkpoints"
    for f in ck.iterdir():
        m = re.match(r"^[a-z_]+_(\d+)\.", f.name)
        if m and int(m.group(1)) > t:
            f.unlink()
    (ck / "latest.json").write_text((ck / f"manifest_{t}.json").read_text())
    for f in ("final_model.zip", "final_q_tables.npz", "final.json"):
        if (run / f).exists():
            (run / f).unlink()


def _params(run: Path) -> dict[str, torch.Tensor]:
    r = load_run(str(run))
    r.make_tuner()
    return r._model.policy.state_dict()


def _same(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_ppo_shared_run_folder(tmp_path: Path) -> None:
    run = _train(
        tmp_path, "--algo", "ppo", "--total-timesteps", "576", "--n-steps", "32",
        "--eval-freq", "192", "--checkpoint-freq", "192",
    )  # fmt: skip
    assert re.fullmatch(r"default_uncertain-dynamics__ppo__0__\d{8}-\d{6}", run.name)
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["args"]["algo"] == "ppo" and cfg["args"]["sharing"] == "shared"
    assert cfg["args"]["action_mode"] == "move" and cfg["args"]["n_steps"] == 32
    assert cfg["scenario_config"]["plant"]["horizon"] == 2.0
    assert cfg["scenario_config"]["randomization"] == {
        **cfg["scenario_config"]["randomization"],
        "enabled": True,
        "split": "train",
    }
    for f in ("final_model.zip", "final_vecnormalize.npz", "final.json", "evaluations.npz", "timing.json"):
        assert (run / f).is_file(), f
    assert list((run / "tb").glob("ppo_1/events.out.tfevents.*"))
    rows = (run / "monitor" / "train.monitor.csv").read_text().splitlines()
    assert rows[0].startswith("#{") and rows[1] == "r,l,t" and len(rows) - 2 == 576 // 20 // 6 * 6
    ck = latest_checkpoint(str(run))
    assert ck is not None and ck["timesteps"] == 576
    assert set(ck["files"]) == {"model", "vecnormalize", "state"}
    assert len(list((run / "checkpoints").glob("model_*.zip"))) == 2  # keep_checkpoints
    with np.load(run / "evaluations.npz") as z:
        assert z["timesteps"].tolist() == [192, 384, 576]
        assert z["results"].shape == z["rmse"].shape == z["survived"].shape == (3, 1)
    timing = json.loads((run / "timing.json").read_text())
    assert 0.0 < timing["env_share_of_learn"] < 1.0 and timing["timesteps"] == 576
    # the adapter runs the trained model through simulate() like any tuner
    tuner = load_run(str(run)).make_tuner()
    assert isinstance(tuner, SB3PolicyTuner) and tuner.obs_normalizer is not None
    res = mre.simulate(mre.get_scenario("default/uncertain-dynamics", plant__horizon=2.0), tuner, seed=3)
    assert res.cells.shape == (20, 6, 2) and np.isfinite(res.rmse).all()


def test_tabular_q_run_folder_and_resume(tmp_path: Path) -> None:
    run = _train(tmp_path, "--algo", "tabular-q", "--total-timesteps", "480", "--checkpoint-freq", "240")
    tables = load_q_tables(str(run / "final_q_tables.npz"))
    assert isinstance(tables, TabularQTuner) and tables.tables.shape == (1, 4, 4, 5)
    assert np.abs(tables.tables).sum() > 0  # it learned
    ck = latest_checkpoint(str(run))
    assert ck is not None and ck["timesteps"] == 480 and set(ck["files"]) == {"q_tables", "state"}
    # resume from the first checkpoint gives the uninterrupted run's tables
    copy = tmp_path / "copy"
    shutil.copytree(run, copy)
    rewind(copy, 240)
    assert main(["train", "--resume", str(copy), "--no-progress-bar"]) == 0
    np.testing.assert_array_equal(load_q_tables(str(copy / "final_q_tables.npz")).tables, tables.tables)
    assert (copy / "monitor" / "train.monitor.csv").read_text().splitlines()[2:] != []


def test_tabular_q_training_learns_from_each_episodes_last_period(tmp_path: Path, monkeypatch) -> None:
    """Training calls the tuner's finish() once per episode, as the benchmark's online evaluation
    does, so the last period's Q update is not skipped."""
    calls: list[int] = []
    orig = TabularQTuner.finish

    def finish(self, infos):
        calls.append(len(infos))
        orig(self, infos)

    monkeypatch.setattr(TabularQTuner, "finish", finish)
    _train(tmp_path, "--algo", "tabular-q", "--total-timesteps", "480", "--eval-episodes", "0")
    assert len(calls) == 480 // 120 and all(n == 6 for n in calls)


def test_tabular_q_bar_ends_at_its_last_episode_and_tb_gets_the_evaluations(tmp_path: Path, capsys) -> None:
    """300 asked, episodes of 120 timesteps (20 periods x 6 agents): the run says it ends after 3
    episodes at 360, its bar ends there at 100%, and TensorBoard gets eval/rmse, eval/survival
    and eval/return at each evaluation's timestep, with the HParams."""
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    from tensorboard.plugins.hparams import plugin_data_pb2

    run = _train(
        tmp_path, "--algo", "tabular-q", "--total-timesteps", "300", "--eval-freq", "200", "--progress-bar"
    )
    err = capsys.readouterr().err
    assert (
        "tabular-q: 300 timesteps asked; tabular Q learns in whole episodes of 120 timesteps "
        "(20 decision periods x 6 agents), so the run ends after 3 episodes, at timestep 360" in err
    )
    last = [x for x in re.split(r"[\r\n]", err) if x.startswith("tabular-q:") and "|" in x][-1]
    assert re.search(r"100%\|.*\| 360/360 ", last), last
    assert json.loads((run / "timing.json").read_text())["timesteps"] == 360
    with np.load(run / "evaluations.npz") as z:
        steps, rmse, surv, ret = z["timesteps"], z["rmse"], z["survived"], z["results"]
    assert steps.tolist() == [240, 360]  # the first episode end past 200, and the end
    (events,) = (run / "tb").rglob("events.out.tfevents.*")
    acc = EventAccumulator(str(events))
    acc.Reload()
    for tag, want in (("eval/rmse", rmse), ("eval/survival", surv), ("eval/return", ret)):
        got = acc.Scalars(tag)
        assert [e.step for e in got] == steps.tolist(), tag
        np.testing.assert_allclose([e.value for e in got], want.mean(axis=1), rtol=1e-5)
    content = acc.PluginTagToContent("hparams")
    start = plugin_data_pb2.HParamsPluginData.FromString(content["_hparams_/session_start_info"])
    hp = start.session_start_info.hparams
    assert hp["algo"].string_value == "tabular-q" and hp["alpha"].number_value == pytest.approx(0.2)
    exp = plugin_data_pb2.HParamsPluginData.FromString(content["_hparams_/experiment"]).experiment
    assert {m.name.tag for m in exp.metric_infos} == {"eval/rmse", "eval/survival", "eval/return"}


def test_ppo_centralised_runs(tmp_path: Path) -> None:
    run = _train(
        tmp_path, "--algo", "ppo", "--sharing", "centralised", "--action-mode", "cell",
        "--total-timesteps", "64", "--n-steps", "32", "--num-envs", "2", "--eval-freq", "64",
    )  # fmt: skip
    tuner = load_run(str(run)).make_tuner()
    assert tuner.sharing == "centralised" and tuner.action_mode == "cell"
    res = mre.simulate(mre.get_scenario("default/uncertain-dynamics", plant__horizon=2.0), tuner, seed=0)
    assert res.cells.shape == (20, 6, 2)


def test_same_seed_same_result(tmp_path: Path) -> None:
    args = ("--algo", "ppo", "--total-timesteps", "1536", "--n-steps", "64", "--eval-freq", "768")
    a = _train(tmp_path, *args, "--run-name", "a")
    b = _train(tmp_path, *args, "--run-name", "b")
    with np.load(a / "evaluations.npz") as za, np.load(b / "evaluations.npz") as zb:
        for k in ("timesteps", "results", "rmse", "survived"):
            np.testing.assert_array_equal(za[k], zb[k])
    assert _same(_params(a), _params(b))
    c = _train(tmp_path, *args, "--run-name", "c", "--seed", "1")
    assert not _same(_params(a), _params(c))


def test_resume_continues_like_an_uninterrupted_run(tmp_path: Path) -> None:
    run = _train(
        tmp_path, "--algo", "ppo", "--total-timesteps", "768", "--n-steps", "32", "--eval-freq", "256",
        "--checkpoint-freq", "192", "--keep-checkpoints", "10",
    )  # fmt: skip
    # interrupted after the checkpoint at 384: a copy of the folder as it was then
    copy = tmp_path / "interrupted"
    shutil.copytree(run, copy)
    rewind(copy, 384)
    before = load_run(str(copy))
    before.make_tuner()
    p384 = {k: v.clone() for k, v in before._model.policy.state_dict().items()}
    assert before._model.num_timesteps == 384
    assert main(["train", "--resume", str(copy), "--no-progress-bar"]) == 0
    after = load_run(str(copy))
    after.make_tuner()
    assert after.complete and after._model.num_timesteps == 768  # timesteps continue
    assert not _same(p384, after._model.policy.state_dict())  # it kept learning
    assert _same(_params(run), after._model.policy.state_dict())  # exactly as without interruption
    with np.load(run / "evaluations.npz") as za, np.load(copy / "evaluations.npz") as zb:
        assert (
            za["timesteps"].tolist() == zb["timesteps"].tolist() == [258, 516, 768]
        )  # the first step at or after each 256
        np.testing.assert_array_equal(za["rmse"], zb["rmse"])
    strip = lambda p: [r.rsplit(",", 1)[0] for r in p.read_text().splitlines()[2:]]  # noqa: E731
    assert strip(run / "monitor" / "train.monitor.csv") == strip(copy / "monitor" / "train.monitor.csv")


def test_sigkill_leaves_the_last_checkpoint_loadable(tmp_path: Path) -> None:
    cmd = [
        sys.executable, "-c", "import sys; from mas_rukf_env.train.cli import main; sys.exit(main(sys.argv[1:]))",
        "train", "--algo", "ppo", "--runs-dir", str(tmp_path), "--run-name", "killed", *TINY,
        "--total-timesteps", "1000000", "--n-steps", "32", "--checkpoint-freq", "192", "--eval-freq", "100000000",
    ]  # fmt: skip
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    latest = tmp_path / "killed" / "checkpoints" / "latest.json"
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and proc.poll() is None:
            if latest.exists() and json.loads(latest.read_text())["timesteps"] >= 3 * 192:
                break
            time.sleep(0.05)
        assert proc.poll() is None, "the training process ended early"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    run = tmp_path / "killed"
    ck = latest_checkpoint(str(run))
    assert ck is not None and ck["timesteps"] >= 3 * 192
    from stable_baselines3 import PPO

    d = run / "checkpoints"
    model = PPO.load(d / ck["files"]["model"], device="cpu")
    assert model.num_timesteps == ck["timesteps"]
    assert (
        load_state(str(d / ck["files"]["state"]), state_classes(), "sb3-checkpoint")["timesteps"]
        == ck["timesteps"]
    )
    assert load_vecnormalize(str(d / ck["files"]["vecnormalize"])).obs_rms.count > 1
    # and the run resumes from it (a smaller budget would be ignored: finish a few more steps)
    cfg = json.loads((run / "config.json").read_text())
    cfg["args"]["total_timesteps"] = ck["timesteps"] + 192
    (run / "config.json").write_text(json.dumps(cfg))
    # the manifests record the config's digest (resume refuses an unrecorded edit): stamp the new one
    for m in [d / "latest.json", *d.glob("manifest_*.json")]:
        doc = json.loads(m.read_text())
        m.write_text(json.dumps({**doc, "config_sha256": sha256_file(str(run / "config.json"))}))
    assert main(["train", "--resume", str(run), "--no-progress-bar"]) == 0
    assert load_run(str(run)).complete and not list(d.glob(".*.tmp"))


def test_argument_validation() -> None:
    assert resolve_args(TrainArgs(algo="sac")).action_mode == "continuous"
    assert resolve_args(TrainArgs(algo="dqn", sharing="centralised")).action_mode == "joint-cell"
    for bad in (
        {"algo": "dqn", "action_mode": "continuous"},
        {"algo": "sac", "action_mode": "move"},
        {"algo": "tabular-q", "sharing": "centralised"},
        {"algo": "ppo", "sharing": "per-agent"},
        {"algo": "ppo", "action_mode": "joint-cell"},
        {"algo": "nope"},
        {"algo": "ppo", "hyperparams": "[1]"},
    ):
        with pytest.raises(ValueError):
            resolve_args(TrainArgs(**bad))  # type: ignore[arg-type]
    assert main(["train", "--algo", "sac", "--action-mode", "move", "--no-progress-bar"]) == 2


@pytest.mark.slow
@pytest.mark.parametrize(
    "extra",
    [
        ("--algo", "a2c"),
        ("--algo", "a2c", "--sharing", "centralised"),
        ("--algo", "dqn", "--learning-starts", "100"),
        ("--algo", "dqn", "--action-mode", "cell", "--learning-starts", "100"),
        ("--algo", "dqn", "--sharing", "centralised", "--learning-starts", "100"),
        ("--algo", "sac", "--learning-starts", "100"),
        ("--algo", "ppo", "--action-mode", "continuous"),
        ("--algo", "ppo", "--sharing", "centralised", "--action-mode", "joint-cell"),
        ("--algo", "tabular-q", "--sharing", "per-agent"),
        ("--algo", "recurrent-ppo", "--sharing", "centralised", "--action-mode", "cell"),
        ("--algo", "recurrent-ppo", "--action-mode", "continuous", "--obs-history", "2"),
        ("--algo", "sac", "--learning-starts", "100", "--obs-history", "3"),
    ],
)
def test_every_algorithm_trains_resumes_and_evaluates(tmp_path: Path, extra: tuple[str, ...]) -> None:
    run = _train(tmp_path, *extra, "--total-timesteps", "768", "--checkpoint-freq", "192", "--eval-freq", "384",
                 "--keep-checkpoints", "10")  # fmt: skip
    r = load_run(str(run))
    assert r.complete
    res = mre.simulate(
        mre.get_scenario("default/uncertain-dynamics", plant__horizon=2.0), r.make_tuner(), seed=0
    )
    assert res.cells.shape[1:] == (6, 2)
    if r.args.algo == "tabular-q":
        return
    ck = latest_checkpoint(str(run))
    assert ck is not None
    if r.args.algo in ("dqn", "sac"):
        assert "replay_buffer" in ck["files"]
    # resume from the first checkpoint reproduces the uninterrupted parameters
    copy = tmp_path / "copy"
    shutil.copytree(run, copy)
    d = copy / "checkpoints"
    steps = sorted(int(m.group(1)) for f in d.iterdir() if (m := re.match(r"^manifest_(\d+)\.json$", f.name)))
    rewind(copy, steps[0])
    assert main(["train", "--resume", str(copy), "--no-progress-bar"]) == 0
    assert _same(_params(run), _params(copy))


@pytest.mark.parametrize(
    "scenario, algo, want",
    [
        ("default/sensor-degradation", "ppo", 4),
        ("default/measurement-outliers", "dqn", 4),
        ("default/process-bursts", "sac", 4),
        ("default/uncertain-dynamics", "ppo", 1),
        ("paper/comm-delay", "ppo", 1),
        ("default/sensor-degradation", "tabular-q", 1),
    ],
)
def test_obs_history_defaults_to_4_on_event_scenarios(scenario, algo, want):
    from mas_rukf_env.train.learn.train import TrainArgs, resolve_args

    args = resolve_args(TrainArgs(scenario=scenario, algo=algo))
    assert args.obs_history == want
    assert resolve_args(TrainArgs(scenario=scenario, algo=algo, obs_history=1)).obs_history == 1  # kept
    if algo != "tabular-q":
        assert resolve_args(TrainArgs(scenario=scenario, algo=algo, obs_history=2)).obs_history == 2


def test_obs_history_default_follows_overrides_that_switch_events_off():
    from mas_rukf_env.train.learn.train import TrainArgs, resolve_args

    args = TrainArgs(scenario="default/sensor-degradation", overrides=("events__degradation_windows=0",))
    assert resolve_args(args).obs_history == 1
    # the run's env spec is the one check (TuningSpec), with its message
    with pytest.raises(
        ValueError, match=r"^obs_history=0: must be an integer >= 1 \(1: the last period only\)$"
    ):
        resolve_args(TrainArgs(obs_history=0))


def test_a_registered_reward_mode_is_a_valid_training_reward():
    """check_args takes the reward modes of the registry (built-in, registered, entry points)."""
    import numpy as np
    from mas_rukf_env.train.learn.train import TrainArgs, check_args

    from mas_rukf_env.reward_modes import _REGISTERED, register_reward_mode

    with pytest.raises(ValueError, match=r"reward_mode='mine': must be one of \[.*'energy'"):
        check_args(TrainArgs(reward_mode="mine"))
    register_reward_mode("mine", lambda out, cfg, adv: -np.asarray(out.nis)[..., 0])
    try:
        check_args(TrainArgs(reward_mode="mine"))
    finally:
        _REGISTERED.pop("mine", None)


def test_progress_bar_ends_at_the_timestep_the_run_ends_at(tmp_path: Path, capsys) -> None:
    """500 asked, PPO learns in whole rollouts of 192 (32 steps x 6 sub-envs): the run says it
    ends at 576, and the bar ends there at 100%."""
    run = _train(
        tmp_path, "--algo", "ppo", "--total-timesteps", "500", "--n-steps", "32",
        "--eval-freq", "192", "--progress-bar",
    )  # fmt: skip
    err = capsys.readouterr().err
    assert (
        "500 timesteps asked; PPO learns in whole rollouts of 192 timesteps (n_steps 32 x 6 sub-envs)" in err
    )
    assert "the run ends at timestep 576" in err
    last = [x for x in re.split(r"[\r\n]", err) if x.startswith("ppo-shared:") and "|" in x][-1]
    assert re.search(r"100%\|.*\| 576/576 ", last), last
    assert json.loads((run / "timing.json").read_text())["timesteps"] == 576


def test_planned_timesteps_counts_whole_chunks() -> None:
    from mas_rukf_env.train.learn.sb3_loop import planned_timesteps
    from stable_baselines3 import DQN, PPO

    from mas_rukf_env.envs.sb3 import make_sb3_env

    env = make_sb3_env(mre.get_scenario("default/uncertain-dynamics", plant__horizon=2.0), num_envs=1)
    ppo = PPO("MlpPolicy", env, n_steps=32, batch_size=64, device="cpu")
    assert planned_timesteps(ppo, 500) == (576, 192) and planned_timesteps(ppo, 384) == (384, 192)
    ppo.num_timesteps = 192  # resumed: whole rollouts from there
    assert planned_timesteps(ppo, 500) == (576, 192)
    dqn = DQN("MlpPolicy", env, train_freq=4, device="cpu")
    assert planned_timesteps(dqn, 50) == (72, 24)  # 4 steps of each of the 6 sub-envs
    dqn = DQN("MlpPolicy", env, train_freq=(1, "episode"), device="cpu")
    assert planned_timesteps(dqn, 50) == (50, None)  # not known in advance: the bar grows if needed
    env.close()


def test_held_out_evaluation_reaches_tensorboard_and_the_csv(tmp_path: Path) -> None:
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    from tensorboard.plugins.hparams import plugin_data_pb2

    run = _train(
        tmp_path, "--algo", "ppo", "--total-timesteps", "576", "--n-steps", "32", "--eval-freq", "100"
    )
    with np.load(run / "evaluations.npz") as z:
        steps, rmse, surv, ret = z["timesteps"], z["rmse"], z["survived"], z["results"]
    assert steps.tolist() == [102, 204, 300, 402, 504, 576]  # mid-rollout evaluations and the final one
    rows = (run / "evaluations.csv").read_text().splitlines()
    assert rows[0] == "timesteps,episodes,rmse_m,survival,return" and len(rows) == 1 + len(steps)
    for row, t, r, s, g in zip(rows[1:], steps, rmse, surv, ret):
        vals = row.split(",")
        assert int(vals[0]) == t and int(vals[1]) == 1
        np.testing.assert_allclose([float(v) for v in vals[2:]], [r.mean(), s.mean(), g.mean()], rtol=1e-5)
    (events,) = (run / "tb" / "ppo_1").glob("events.out.tfevents.*")
    acc = EventAccumulator(str(events))
    acc.Reload()
    for tag, want in (("eval/rmse", rmse), ("eval/survival", surv), ("eval/return", ret)):
        got = acc.Scalars(tag)
        assert [e.step for e in got] == steps.tolist(), tag  # each at its own timestep
        np.testing.assert_allclose([e.value for e in got], want.mean(axis=1), rtol=1e-5)
    content = acc.PluginTagToContent("hparams")
    start = plugin_data_pb2.HParamsPluginData.FromString(content["_hparams_/session_start_info"])
    hp = start.session_start_info.hparams
    assert hp["algo"].string_value == "ppo" and hp["n_steps"].number_value == 32
    assert hp["batch_size"].number_value == 512 and hp["learning_rate"].number_value == pytest.approx(3e-4)
    exp = plugin_data_pb2.HParamsPluginData.FromString(content["_hparams_/experiment"]).experiment
    assert {m.name.tag for m in exp.metric_infos} == {"eval/rmse", "eval/survival", "eval/return"}
