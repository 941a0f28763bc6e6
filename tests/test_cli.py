"""The `mas-rukf` command line: help, simulate, bench, clear errors."""

from __future__ import annotations

import json

import pytest
from mas_rukf_env.train.cli import main


def test_help_lists_commands(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    for cmd in ("simulate", "bench", "reproduce"):
        assert cmd in out


def test_simulate_prints_and_writes_json(tmp_path, capsys):
    path = tmp_path / "sim.json"
    assert (
        main(
            [
                "simulate",
                "--scenario",
                "default/uncertain-dynamics",
                "--estimator",
                "fixed:2,1",
                "--seed",
                "1",
                "--json-out",
                str(path),
            ]
        )
        == 0
    )
    data = json.loads(path.read_text())
    assert data["diverged"] is False
    assert 0.0 < data["rmse_15_50"] < 0.1
    assert len(data["t"]) == 5000
    assert "rmse_15_50" in capsys.readouterr().out


def test_simulate_bad_estimator_is_a_clear_error(capsys):
    assert main(["simulate", "--estimator", "fixed:9,9"]) == 2
    assert "outside the 4x4 grid" in capsys.readouterr().err
    assert main(["simulate", "--scenario", "paper/uncertain-dynamic"]) == 2
    assert "did you mean" in capsys.readouterr().err


def test_bench_prints_figures(tmp_path, capsys):
    path = tmp_path / "bench.json"
    assert (
        main(
            [
                "bench",
                "--repeats",
                "1",
                "--no-startup",
                "--estimators",
                "fixed:1,1",
                "--scenarios",
                "default/uncertain-dynamics",
                "--json-out",
                str(path),
            ]
        )
        == 0
    )
    data = json.loads(path.read_text())
    ep = data["episodes"]["default/uncertain-dynamics|fixed:1,1"]
    assert ep["median_s"] > 0 and ep["us_per_filter_step"] > 0 and ep["median_steps"] == 5000
    assert "us/filter-step" in capsys.readouterr().out


def test_warmup_reports_the_cache(capsys):
    import mas_rukf_env as mre
    from mas_rukf_env.core import episode, kernel

    assert main(["warmup", "--info"]) == 0
    out = capsys.readouterr().out
    loc = mre.cache_info()
    assert out.startswith("numba cache: ") and (loc.path is None or loc.path in out)
    assert main(["warmup", "--jobs", "1"]) == 0
    out, err = capsys.readouterr()
    assert "warmed up in" in out and "signatures compiled" in out
    # progress on stderr: each stage as it ends, with its count and time; no more by default
    stages = ["the whole-episode kernel", "the per-period kernel", "a batched step"]
    for k, stage in enumerate(stages):
        assert f"[{k + 1}/3] {stage}: " in err and f"[{k + 1}/3] {stage}\n" not in err
    assert len((out + err).splitlines()) <= 10
    assert main(["warmup", "--jobs", "1", "--verbose"]) == 0  # and as each starts
    err = capsys.readouterr().err
    for k, stage in enumerate(stages):
        assert f"[{k + 1}/3] {stage}\n" in err and f"[{k + 1}/3] {stage}: " in err
    # what warmup promises: the compiled episode, the per-period kernel and the draws' refill
    # are ready
    from mas_rukf_env.core import drawahead

    assert episode.run_episode.signatures and kernel.run_scenarios.signatures
    assert drawahead.fill_blocks.signatures


def test_warmup_jobs_runs_the_stages_in_two_workers(capsys):
    """--jobs 2: two worker processes run the stages (filling the same cache), then every stage
    runs here and loads; their progress comes through with the worker's number."""
    from mas_rukf_env.warmup import STAGES, warmup

    lines: list[str] = []
    out = warmup(progress=lines.append, jobs=2, verbose=True)
    if out["path"] is None or not out["writable"]:
        assert out["workers"] == []  # no cache to fill: everything runs here
        return
    names = [name for name, _ in STAGES]
    assert [len(w["stages"]) for w in out["workers"]] == [1, 2]
    # worker 1: the whole episode; worker 2: the per-period kernel, then the batched step
    assert [st[0] for w in out["workers"] for st in w["stages"]] == names
    assert any(line.startswith("  worker 1: [1/1] the whole-episode") for line in lines)
    assert any(line.startswith("  worker 2: [1/2] the per-period kernel") for line in lines)
    assert [st[0] for st in out["stages"]] == names  # here: every stage again (loads)
    assert out["compiled"] >= sum(w["compiled"] for w in out["workers"])
    assert main(["warmup", "--jobs", "0"]) == 2
    assert "--jobs 0: must be at least 1" in capsys.readouterr().err


def test_the_removed_helpers_names_warn_and_do_nothing():
    """warmup_helpers.pkl is gone: its names stay for one release as no-ops that warn."""
    from mas_rukf_env import warmup as W

    for name in ("compile_helpers", "record_helpers"):
        with pytest.warns(DeprecationWarning, match=f"warmup.{name} is deprecated"):
            assert getattr(W, name)() == 0
    with pytest.warns(DeprecationWarning, match="HELPERS_FILE is deprecated"):
        assert not W.HELPERS_FILE.exists()
    with pytest.raises(AttributeError):
        _ = W.no_such_name
    assert set(W.__all__) == {"STAGES", "warmup"}


def test_warmup_without_a_cache_runs_no_workers(monkeypatch):
    """jobs=2 with no cache (or a read-only one): the workers' work would be lost, so none run."""
    from mas_rukf_env import warmup as W
    from mas_rukf_env.core import _jit

    monkeypatch.setattr(W, "cache_info", lambda: _jit.CacheLocation(None, "off", "k", False))
    monkeypatch.setattr(W, "_workers", lambda say: pytest.fail("workers started without a cache"))
    assert W.warmup(jobs=2)["workers"] == []


@pytest.mark.slow
def test_warmup_fills_an_empty_cache_for_the_next_process(tmp_path):
    import os
    import subprocess
    import sys

    env = {**os.environ, "MAS_RUKF_CACHE_DIR": str(tmp_path)}
    cmd = [sys.executable, "-m", "mas_rukf_env.train.cli", "warmup"]
    run = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=900, check=True)
    first = run.stdout
    assert str(tmp_path) in first and " 0 signatures compiled" not in first
    assert len((run.stdout + run.stderr).splitlines()) <= 10, run.stderr  # the default: short
    assert "compiling run_episode(" not in run.stderr
    second = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=900, check=True).stdout
    assert " 0 signatures compiled" in second


COMMANDS = (
    "simulate",
    "bench",
    "train",
    "evaluate",
    "alignment",
    "headroom",
    "reproduce",
    "dataset",
    "sweep",
    "warmup",
)


@pytest.mark.parametrize("cmd", COMMANDS)
def test_help_is_plain_text_with_each_default_once(cmd, capsys):
    import re

    with pytest.raises(SystemExit) as e:
        main([cmd, "--help"])
    assert e.value.code == 0
    out = " ".join(capsys.readouterr().out.split())
    assert out.startswith(f"usage: mas-rukf {cmd}")
    assert "``" not in out and ":func:" not in out and ":class:" not in out
    assert not re.search(r"\(default[^()]*\) \(default", out), out
    assert "(default: ())" not in out and "(default: None)" not in out


def test_top_level_help_is_plain_text(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    assert "``" not in out and "mas-rukf: the package's command line" in out


def test_plain_drops_bold_stars_but_keeps_powers():
    from mas_rukf_env.train.args import plain

    assert plain("seeds (0..2**32-1)") == "seeds (0..2**32-1)"
    assert plain("**not** below 2**31 or 2**32, ``x``") == "not below 2**31 or 2**32, x"


def test_seed_help_shows_the_power(capsys):
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "(0..2**32-1)" in out and "232-1" not in out


def _help(cmd, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "1000")  # no line breaks at the hyphens of the choices
    with pytest.raises(SystemExit) as e:
        main([cmd, "--help"])
    assert e.value.code == 0
    return " ".join(capsys.readouterr().out.split())


def test_options_with_fixed_values_list_them_and_refuse_others(capsys, monkeypatch):
    from mas_rukf_env.train.study.evaluate import BASELINES
    from mas_rukf_env.train.study.reproduce import ESTIMATORS

    from mas_rukf_env.core.rewards import REWARD_MODES

    out = _help("reproduce", capsys, monkeypatch)
    assert "--fig-format {png,pdf,svg}" in out
    assert "one or more of: " + ", ".join(ESTIMATORS) in out
    assert "one or more of: paper, default" in out and "one or more of: position, range-bearing" in out
    out = _help("evaluate", capsys, monkeypatch)
    assert "--reward-mode {" + ",".join(REWARD_MODES) + "}" in out
    assert "one or more of: " + ", ".join(BASELINES) in out
    assert "--backend {local,ray}" in _help("sweep", capsys, monkeypatch)
    for argv, opt in (
        (["reproduce", "--estimators", "rukf", "bogus"], "--estimators"),
        (["reproduce", "--fig-format", "jpg"], "--fig-format"),
        (["evaluate", "--reward-mode", "bogus"], "--reward-mode"),
    ):
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == 2
        assert f"argument {opt}: invalid choice: " in capsys.readouterr().err


def test_reproduce_takes_simulates_name_rukf_and_the_old_rukf_safe():
    import argparse

    from mas_rukf_env.train.args import add_dataclass_args, from_namespace
    from mas_rukf_env.train.study.reproduce import ESTIMATORS, ReproduceArgs, estimator_setup

    assert "rukf" in ESTIMATORS and "rukf-safe" not in ESTIMATORS
    parser = argparse.ArgumentParser()
    add_dataclass_args(parser, ReproduceArgs)
    args = from_namespace(ReproduceArgs, parser.parse_args(["--estimators", "aukf", "rukf-safe", "rukf"]))
    assert args.estimators == ("aukf", "rukf")  # the alias becomes its name, once
    assert ReproduceArgs(estimators=("rukf-safe",)).estimators == ("rukf",)
    import mas_rukf_env as mre

    cfg = mre.get_scenario("paper/uncertain-dynamics")
    assert estimator_setup("rukf-safe", cfg, None) == estimator_setup("rukf", cfg, None)
    # on default/* reproduce's rukf is simulate's rukf: the preset's own tuning settings
    d = mre.get_scenario("default/uncertain-dynamics")
    assert estimator_setup("rukf", d, None) == (d, "rukf")


def test_unknown_flag_prints_the_subcommand_usage(capsys):
    with pytest.raises(SystemExit) as e:
        main(["simulate", "--bogus", "1"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("usage: mas-rukf simulate ")
    assert "mas-rukf simulate: error: unrecognized arguments: --bogus 1" in err


@pytest.mark.parametrize(
    ("cmd", "extra"), [("train", "rl"), ("evaluate", "rl,plots"), ("reproduce", "plots")]
)
def test_missing_extra_is_a_clear_error(cmd, extra, monkeypatch, capsys):
    import sys

    for mod in ("stable_baselines3", "matplotlib"):
        monkeypatch.setitem(sys.modules, mod, None)  # as if not installed
    assert main([cmd]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"mas-rukf {cmd}: error: mas-rukf {cmd} needs ")
    assert f"pip install 'mas-rukf-env[{extra}]'" in err


def test_training_without_tensorboard_logs_the_rest(monkeypatch, capsys):
    import sys

    from mas_rukf_env.train.learn.run_folder import has_tensorboard

    monkeypatch.setitem(sys.modules, "tensorboard", None)  # [rl] without [tensorboard]
    assert has_tensorboard() is False
    assert "pip install 'mas-rukf-env[tensorboard]'" in capsys.readouterr().out


def test_warmup_cache_dir_points_the_cache_at_a_folder(tmp_path, capsys):
    """--cache-dir: the folder a container image or a cluster shares (--info compiles nothing)."""
    from mas_rukf_env.train.cli import main

    folder = tmp_path / "shared cache"
    assert main(["warmup", "--cache-dir", str(folder), "--info"]) == 0
    out = capsys.readouterr().out
    assert f"numba cache: {folder}/0.1.0-" in out or f"numba cache: {folder}/" in out
    assert "(from MAS_RUKF_CACHE_DIR, writable)" in out and folder.is_dir()
    (tmp_path / "file").write_text("")
    assert main(["warmup", "--cache-dir", str(tmp_path / "file"), "--info"]) == 2
    assert "--cache-dir" in capsys.readouterr().err
