"""History-aware learners: ``--algo recurrent-ppo`` (LSTM) and ``--obs-history K``.

RecurrentPPO trains a few hundred steps, checkpoints, resumes to the uninterrupted parameters
(which needs the checkpointed LSTM states) and loads as a tuner; the tuner keeps the LSTM state
across periods and resets it at an episode start; ``--obs-history`` is stored in the run folder
and loading rebuilds the same env.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mas_rukf_env.agents import SB3PolicyTuner
from mas_rukf_env.train.cli import main
from mas_rukf_env.train.learn.train import TrainArgs, latest_checkpoint, load_run, resolve_args
from mas_rukf_env.train.learn.train_base import is_deep_rl, run_label
from mas_rukf_env.train.study.evaluate import parse_learner

import mas_rukf_env as mre
from mas_rukf_env.atomic import load_state
from mas_rukf_env.envs import OBS_DIM

from .test_train import TINY, _params, _same, rewind

CFG = mre.get_scenario("default/uncertain-dynamics", plant__horizon=2.0)


def _train(tmp_path: Path, *extra: str) -> Path:
    before = set(tmp_path.glob("*"))
    assert main(["train", "--runs-dir", str(tmp_path), *TINY, *extra]) == 0
    (run,) = set(tmp_path.glob("*")) - before
    return run


def test_recurrent_ppo_trains_checkpoints_resumes_and_loads(tmp_path: Path) -> None:
    run = _train(
        tmp_path, "--algo", "recurrent-ppo", "--total-timesteps", "768", "--n-steps", "32",
        "--checkpoint-freq", "192", "--eval-freq", "384", "--keep-checkpoints", "10",
    )  # fmt: skip
    cfg = json.loads((run / "config.json").read_text())["args"]
    assert cfg["algo"] == "recurrent-ppo" and cfg["batch_size"] >= 32 * 6  # the whole rollout
    r = load_run(str(run))
    assert r.complete and r.label == "recurrent-ppo-shared"
    tuner = r.make_tuner()
    assert type(r._model).__name__ == "RecurrentPPO" and r._model.num_timesteps == 768
    lstm = r._model.policy.lstm_actor
    assert lstm.hidden_size == 64
    # the checkpoint holds the LSTM states of the last step: (layers, 6 sub-envs, hidden)
    ck = latest_checkpoint(str(run))
    assert ck is not None
    from mas_rukf_env.train.learn.checkpoints import state_classes

    st = load_state(str(run / "checkpoints" / ck["files"]["state"]), state_classes(), "sb3-checkpoint")
    h, c = st["sb3"]["lstm"]["pi"]
    assert h.shape == c.shape == (1, 6, 64) and np.abs(h).sum() > 0
    res = mre.simulate(CFG, tuner, seed=0)
    assert res.cells.shape == (20, 6, 2) and np.isfinite(res.rmse).all()
    assert tuner.state is not None and tuner.state[0].shape == (1, 6, 64)
    # resume from the first checkpoint reproduces the uninterrupted parameters; with zero LSTM
    # states at the resumed rollout it would not (the rollouts would differ)
    copy = tmp_path / "copy"
    shutil.copytree(run, copy)
    steps = sorted(
        int(m.group(1))
        for f in (copy / "checkpoints").iterdir()
        if (m := re.match(r"^manifest_(\d+)\.json$", f.name))
    )
    rewind(copy, steps[0])
    assert main(["train", "--resume", str(copy), "--no-progress-bar"]) == 0
    assert _same(_params(run), _params(copy))


def test_resume_refuses_a_recurrent_checkpoint_without_lstm_states(tmp_path: Path) -> None:
    from mas_rukf_env.train.learn.checkpoints import restore_sb3_extra

    run = _train(tmp_path, "--algo", "recurrent-ppo", "--total-timesteps", "192", "--n-steps", "32")
    r = load_run(str(run))
    r.make_tuner()
    with pytest.raises(ValueError, match="LSTM"):
        restore_sb3_extra(r._model, {})
    bad = {"lstm": {"pi": [np.zeros((1, 2, 64))] * 2, "vf": [np.zeros((1, 2, 64))] * 2}}
    with pytest.raises(ValueError, match="shape"):
        restore_sb3_extra(r._model, bad)


class _CountingModel:
    """A recurrent model stand-in: its state counts the calls since the last episode start, and
    the action is that count (mod 5), so the actions show whether the state was carried."""

    def __init__(self) -> None:
        from gymnasium import spaces

        self.action_space = spaces.Discrete(5)
        self.calls: list[tuple[Any, bool]] = []

    def predict(
        self, obs: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = False
    ) -> tuple[np.ndarray, Any]:
        start = bool(np.all(episode_start))
        assert np.all(np.asarray(episode_start) == start)
        self.calls.append((state, start))
        n = 0 if state is None or start else int(state[0][0, 0, 0])
        nxt = np.full((1, obs.shape[0], 1), n + 1.0)
        return np.full(obs.shape[0], n % 5), (nxt, nxt)


def test_tuner_carries_the_lstm_state_within_an_episode_and_resets_it() -> None:
    model = _CountingModel()
    tuner = SB3PolicyTuner(model, action_mode="move")
    for seed in (0, 1):
        model.calls.clear()
        res = mre.simulate(CFG, tuner, seed=seed)
        assert res.cells.shape[0] == 20
        starts = [s for _, s in model.calls]
        assert starts == [True] + [False] * 19  # the first period of each episode only
        assert model.calls[0][0] is None  # reset() dropped the last episode's state
        counts = [int(st[0][0, 0, 0]) for st, _ in model.calls[1:]]
        assert counts == list(range(1, 20))  # each period gets the previous period's state


def test_obs_history_run_folder_loads_the_same_env(tmp_path: Path) -> None:
    run = _train(
        tmp_path, "--algo", "ppo", "--obs-history", "3", "--total-timesteps", "192", "--n-steps", "32"
    )
    assert json.loads((run / "config.json").read_text())["args"]["obs_history"] == 3
    r = load_run(str(run))
    assert r.label == "ppo-shared-h3"
    tuner = r.make_tuner()
    assert tuner.obs_history == 3 and r._model.observation_space.shape == (3 * OBS_DIM,)
    assert r._norm.obs_rms.mean.shape == (3 * OBS_DIM,)
    res = mre.simulate(CFG, tuner, seed=0)  # run_policy builds the env with the tuner's history
    assert res.cells.shape == (20, 6, 2)
    env = mre.parallel_env(scenario=CFG)  # the wrong history is refused, not silently misread
    env.reset(seed=0)
    with pytest.raises(ValueError, match="obs_history=3"):
        tuner.reset(env)


def test_obs_history_centralised_and_dqn(tmp_path: Path) -> None:
    run = _train(
        tmp_path, "--algo", "ppo", "--sharing", "centralised", "--obs-history", "2",
        "--total-timesteps", "64", "--n-steps", "32", "--num-envs", "2",
    )  # fmt: skip
    r = load_run(str(run))
    r.make_tuner()
    assert r._model.observation_space.shape == (6 * 2 * OBS_DIM,)
    assert mre.simulate(CFG, r.make_tuner(), seed=0).cells.shape == (20, 6, 2)
    run = _train(
        tmp_path, "--algo", "dqn", "--obs-history", "2", "--total-timesteps", "192", "--learning-starts", "50",
    )  # fmt: skip
    r = load_run(str(run))
    assert mre.simulate(CFG, r.make_tuner(), seed=0).cells.shape == (20, 6, 2)
    assert r._model.observation_space.shape == (2 * OBS_DIM,)


def test_arguments_labels_and_learner_specs() -> None:
    assert resolve_args(TrainArgs(algo="recurrent-ppo")).action_mode == "move"
    with pytest.raises(ValueError, match="obs_history"):
        resolve_args(TrainArgs(obs_history=0))
    with pytest.raises(ValueError, match="tabular-q"):
        resolve_args(TrainArgs(algo="tabular-q", obs_history=2))
    assert run_label(TrainArgs(algo="ppo", obs_history=4)) == "ppo-shared-h4"
    assert run_label(TrainArgs(algo="recurrent-ppo")) == "recurrent-ppo-shared"
    assert is_deep_rl("recurrent-ppo-shared") and is_deep_rl("ppo-shared-h4") and not is_deep_rl("rukf")
    assert parse_learner("ppo:shared:h4") == ("ppo", "shared", 4)
    assert parse_learner("recurrent-ppo") == ("recurrent-ppo", "shared", 1)
    with pytest.raises(ValueError, match="hK"):
        parse_learner("ppo:shared:4")


def test_a_config_without_obs_history_loads_with_one_period(tmp_path: Path) -> None:
    """A run folder written before obs_history existed (no such key in config.json) loads as
    obs_history=1."""
    run = _train(tmp_path, "--algo", "ppo", "--total-timesteps", "192", "--n-steps", "32")
    p = run / "config.json"
    doc = json.loads(p.read_text())
    del doc["args"]["obs_history"]
    p.write_text(json.dumps(doc))
    fin = json.loads((run / "final.json").read_text())
    del fin["config_sha256"]  # nor did those versions record the config's digest
    (run / "final.json").write_text(json.dumps(fin))
    r = load_run(str(run))
    assert r.args.obs_history == 1 and r.label == "ppo-shared"
    assert mre.simulate(CFG, r.make_tuner(), seed=0).cells.shape == (20, 6, 2)


def test_an_old_config_without_obs_history_takes_the_models_saved_observation_shape(tmp_path: Path) -> None:
    """A run folder of a version before obs_history (no key in config.json) gets its history
    from the observation shape its model saved, not from its name nor from today's default:
    a run on an event scenario (default 4) trained with 2 periods, named without -h2, loads
    with 2; its args then round-trip through config.json as written by today's version."""
    from mas_rukf_env.train.learn.run_args import args_from_config

    run = _train(
        tmp_path, "--algo", "ppo", "--obs-history", "2", "--total-timesteps", "64", "--n-steps", "32",
        "--run-name", "plain-name", "--scenario", "default/sensor-degradation",
    )  # fmt: skip
    assert args_from_config(str(run)).obs_history == 2  # from config.json
    p = run / "config.json"
    doc = json.loads(p.read_text())
    del doc["args"]["obs_history"]
    p.write_text(json.dumps(doc))
    assert resolve_args(TrainArgs(scenario="default/sensor-degradation")).obs_history == 4  # not this
    assert args_from_config(str(run)).obs_history == 2
    (run / "final_model.zip").rename(run / "elsewhere.bin")
    shutil.rmtree(run / "checkpoints")
    assert args_from_config(str(run)).obs_history == 1  # no model left: those versions' only history


def test_evaluate_takes_obs_history_from_the_config_not_the_run_name(tmp_path: Path, monkeypatch) -> None:
    """A run named without ``-h4`` whose config.json says obs_history=4 evaluates on an env of
    four periods: nothing reads the history from the folder's name."""
    from mas_rukf_env.agents.base import core_of
    from mas_rukf_env.train.study import evaluate

    run = _train(
        tmp_path, "--algo", "ppo", "--obs-history", "4", "--total-timesteps", "64", "--n-steps", "32",
        "--run-name", "plain-name",
    )  # fmt: skip
    assert (
        run.name == "plain-name" and json.loads((run / "config.json").read_text())["args"]["obs_history"] == 4
    )
    seen: list[int] = []
    reset = SB3PolicyTuner.reset
    monkeypatch.setattr(
        SB3PolicyTuner,
        "reset",
        lambda self, env: (seen.append(core_of(env).obs_history), reset(self, env))[1],
    )
    job = {"kind": "run", "run_dir": str(run), "scenario": "default/uncertain-dynamics",
           "overrides": {"plant__horizon": 2.0}, "condition": "test", "group": "g", "tuner": "t",
           "family": "learner", "seed": 0, "penalty": 10.0}  # fmt: skip
    row = evaluate.episode_job(job)
    assert seen == [4] and row["tuner"] == "t"


def test_run_policy_takes_the_history_it_is_given_and_checks_it() -> None:
    """``run_policy(obs_history=k)`` builds the env with k periods whatever the policy says;
    a bad k is refused by the one check (envs.base.check_obs_history)."""
    from mas_rukf_env.policy_runner import run_policy

    class Stay:
        obs_history = 1

        def reset(self, env: Any) -> None:
            self.k = env.core.obs_history

        def act(self, obs: dict[str, Any], infos: dict[str, Any]) -> dict[str, int]:
            assert all(np.shape(o) == (self.k * OBS_DIM,) for o in obs.values())
            return {a: 4 for a in obs}

    p = Stay()
    run_policy(CFG, p, 0, obs_history=3)
    assert p.k == 3
    run_policy(CFG, p, 0)
    assert p.k == 1
    with pytest.raises(ValueError, match="obs_history=0: must be an integer >= 1"):
        run_policy(CFG, p, 0, obs_history=0)
    with pytest.raises(ValueError, match="learners: 'ppo:shared:h0': obs_history=0"):
        parse_learner("ppo:shared:h0")
