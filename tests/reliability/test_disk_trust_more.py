"""Trust nothing on disk, items 5-10 of issue 25 (docs/reliability.md, "Trust nothing on disk");
items 1-4 are in test_disk_trust.py. Each test asserts the specific error, or that nothing was
computed or written before it."""

from __future__ import annotations

import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
SHORT = ["--overrides", "plant__horizon=2.0"]
TINY = ["--num-envs", "1", "--no-progress-bar", "--eval-episodes", "1", *SHORT]
PPO = ["--algo", "ppo", "--n-steps", "32", "--checkpoint-freq", "192", "--eval-freq", "384"]
ENV_ID = "mas_rukf_env/CovarianceTuning-v0"


# -- 5. obs_history in the memory estimate of every env kind -------------------------------------

ADVICE = "or raise the limit with max_memory_gb=... or $MAS_RUKF_MAX_ENV_MEMORY_GB"


def _every_env_kind() -> dict[str, object]:
    import gymnasium as gym

    import mas_rukf_env as mre
    from mas_rukf_env import mas_rukf_v0
    from mas_rukf_env.envs.sb3 import make_sb3_env

    return {
        "make_vec": lambda **kw: gym.make_vec(ENV_ID, vectorization_mode="vector_entry_point", **kw),
        "make_sb3_env": make_sb3_env,
        "parallel_env": lambda num_envs=1, **kw: mre.parallel_env(**kw),
        "aec env": lambda num_envs=1, **kw: mas_rukf_v0.env(**kw),
        "gym.make": lambda num_envs=1, **kw: gym.make(ENV_ID, **kw),
    }


@pytest.mark.parametrize(
    ("kind", "num_envs", "k", "what"),
    [
        ("make_vec", 64, 200_000, "num_envs=64, obs_history=200000: needs an estimated 28.05 GiB"),
        ("make_sb3_env", 2, 10**8, "num_envs=2, obs_history=100000000: needs an estimated 438.09 GiB"),
        ("parallel_env", 1, 10**9, "obs_history=1000000000: needs an estimated 2190.47 GiB"),
        ("aec env", 1, 10**9, "obs_history=1000000000: needs an estimated 2190.47 GiB"),
        ("gym.make", 1, 10**9, "obs_history=1000000000: needs an estimated 2190.47 GiB"),
    ],
)
def test_a_long_obs_history_is_refused_by_every_env_kind_before_allocating(
    kind, num_envs, k, what, monkeypatch
):
    monkeypatch.delenv("MAS_RUKF_MAX_ENV_MEMORY_GB", raising=False)
    make = _every_env_kind()[kind]
    t0 = time.perf_counter()
    with pytest.raises(ValueError) as e:
        make(num_envs=num_envs, obs_history=k)  # type: ignore[operator]
    assert time.perf_counter() - t0 < 5.0  # refused before anything is allocated
    msg = str(e.value)
    assert msg.startswith(what) and ADVICE in msg, msg
    fewer = "use fewer copies or a shorter obs_history," if num_envs > 1 else "use a shorter obs_history,"
    assert fewer in msg, msg
    # the limit is the caller's to raise (a tiny one refuses a short history too)
    with pytest.raises(ValueError, match=r"above the limit of 0\.00 GiB"):
        make(num_envs=num_envs, obs_history=2, max_memory_gb=1e-6)  # type: ignore[operator]


def test_the_obs_history_estimate_matches_what_the_envs_allocate():
    """The estimate against the tracemalloc peak of building, resetting and stepping an env
    whose observation history dominates its memory, within 30 %."""
    import mas_rukf_env as mre
    from mas_rukf_env.envs.sb3 import make_sb3_env
    from mas_rukf_env.envs.vector import CovarianceTuningVectorEnv, estimate_memory

    cfg = mre.get_scenario("default/uncertain-dynamics")
    warm = CovarianceTuningVectorEnv(num_envs=2, obs_history=3)
    warm.reset(seed=0)
    warm.step(np.full((2, 6), 4))  # compiled
    del warm

    def vec(n: int, k: int) -> None:
        env = CovarianceTuningVectorEnv(num_envs=n, obs_history=k)
        env.reset(seed=0)
        env.step(np.full((n, 6), 4))

    def sb3(n: int, k: int) -> None:
        env = make_sb3_env(num_envs=n, obs_history=k)
        env.reset()
        env.step(np.full(n * 6, 4))

    def par(n: int, k: int) -> None:
        env = mre.parallel_env(obs_history=k)
        env.reset(seed=0)
        env.step({a: 4 for a in env.agents})

    for run, n, k in ((vec, 4, 2000), (sb3, 4, 2000), (par, 1, 4000)):
        tracemalloc.start()
        try:
            run(n, k)
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        est = estimate_memory(cfg, n, k)
        assert 0.7 < est / peak < 1.3, (run.__name__, est, peak)
    # each period of history adds the same to every copy
    assert estimate_memory(cfg, 3, 11) - estimate_memory(cfg, 3, 10) == 3 * 7 * 4 * 6 * 14


def test_train_counts_obs_history_in_its_memory_check(tmp_path, capsys):
    from mas_rukf_env.train.cli import main

    runs = tmp_path / "runs"
    argv = ["train", "--runs-dir", str(runs), *TINY, *PPO, "--total-timesteps", "192"]
    assert main([*argv, "--obs-history", "2000000"]) == 2
    err = capsys.readouterr().err
    assert "num_envs=1, n_steps=32, obs_history=2000000: needs an estimated" in err, err
    assert "use fewer copies or a shorter obs_history, or raise the limit with --max-env-memory-gb" in err
    assert not runs.exists() or list(runs.iterdir()) == []
