"""mas-rukf alignment: the rank statistic, the per-episode rewards (the env's own), the table."""

from __future__ import annotations

import numpy as np
import pytest
from mas_rukf_env.train.study.alignment import AlignmentArgs, alignment_episode, run_alignment, spearman


def test_spearman_known_values_and_ties() -> None:
    assert spearman(np.array([1, 2, 3, 4]), np.array([1, 3, 2, 4])) == pytest.approx(0.8)
    assert spearman(np.array([1, 2, 3, 4]), np.array([40, 30, 20, 10])) == pytest.approx(-1.0)
    # ties take their average rank: ranks (0, 1.5, 1.5, 3) against (0, 1, 2, 3)
    r = np.array([0, 1.5, 1.5, 3.0]) - 1.5
    s = np.arange(4.0) - 1.5
    want = float((r * s).sum() / np.sqrt((r * r).sum() * (s * s).sum()))
    assert spearman(np.array([1, 2, 2, 3]), np.arange(4)) == pytest.approx(want)
    assert np.isnan(spearman(np.ones(4), np.arange(4)))


@pytest.mark.parametrize("mode", ["energy", "nll", "innovation"])
def test_episode_rewards_are_the_envs(mode: str) -> None:
    import mas_rukf_env as mre

    job = {
        "scenario": "default/uncertain-dynamics",
        "setting": "fixed",
        "cell": (2, 1),
        "seed": 3,
        "t_end": 2.0,
        "penalty": 10.0,
    }
    row = alignment_episode(job)
    cfg = mre.get_scenario("default/uncertain-dynamics", plant__horizon=2.0)
    env = mre.parallel_env(scenario=cfg, action_mode="cell", reward_mode=mode)
    env.reset(seed=3)
    rewards = []
    while env.agents:
        _, rew, _, _, _ = env.step({a: 2 * 4 + 1 for a in env.agents})
        rewards.append(np.mean(list(rew.values())))
    assert row["decisions"] == len(rewards)
    assert row[f"reward_{mode}"] == pytest.approx(float(np.mean(rewards)), rel=1e-12)


def test_alignment_table_end_to_end(tmp_path) -> None:
    args = AlignmentArgs(
        scenarios=("default/uncertain-dynamics",), fixed_seeds=1, settings=("fixed",),
        out=str(tmp_path), workers=1, progress_bar=False,
    )  # fmt: skip
    res = run_alignment(args)
    by_mode = {s["mode"]: s for s in res["summary"]}
    assert set(by_mode) == {"energy", "nll", "innovation", "nis", "error"}
    assert res["episodes"] == 16
    # the privileged error reward orders the cells by error (up to the per-period weighting)
    assert by_mode["error"]["spearman"] > 0.8
    for s in by_mode.values():
        assert s["best_survival"] >= s["argmax_survival"]
        assert not np.isfinite(s["rel"]) or s["rel"] >= 0.0  # no cell beats the best one
    text = (tmp_path / "table.md").read_text()
    assert "`energy`" in text and "default/uncertain-dynamics" in text


def test_schedule_study_prints_every_late_cell(capsys) -> None:
    from mas_rukf_env.train.study.schedule_study import LATE_CELLS, late_switch, main

    main(["--seeds", "1"])
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if line.startswith("| ") and line[2].isdigit()]
    assert [r.split(" | ")[0][2:] for r in rows] == [f"{c[0]},{c[1]}" for c in LATE_CELLS]
    ep = late_switch(20_000, (3, 3), (1, 3))
    # 30 s of 0.1 s periods for 6 agents after the switch, all finite; error is minus the RMSE
    assert ep["rewards"]["energy"].shape == (300 * 6,) and np.all(np.isfinite(ep["rewards"]["energy"]))
    assert np.all(ep["rewards"]["error"] <= 0.0) and 0.0 < ep["rmse"] < 1.0
