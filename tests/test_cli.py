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
    assert main(["warmup"]) == 0
    out = capsys.readouterr().out
    assert "warmed up in" in out and "signatures compiled" in out
    # what warmup promises: the compiled episode and the per-period kernel (serial, and the
    # parallel one of a vector env when numba has threads) are ready
    assert episode.run_episode.signatures and kernel.run_scenarios.signatures
    import numba

    assert kernel.run_period_parallel.signatures or numba.get_num_threads() == 1


@pytest.mark.slow
def test_warmup_fills_an_empty_cache_for_the_next_process(tmp_path):
    import os
    import subprocess
    import sys

    env = {**os.environ, "MAS_RUKF_CACHE_DIR": str(tmp_path)}
    cmd = [sys.executable, "-m", "mas_rukf_env.train.cli", "warmup"]
    first = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=900, check=True).stdout
    assert str(tmp_path) in first and " 0 signatures compiled" not in first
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

    from mas_rukf_env.train.train import _has_tensorboard

    monkeypatch.setitem(sys.modules, "tensorboard", None)  # [rl] without [tensorboard]
    assert _has_tensorboard() is False
    assert "pip install 'mas-rukf-env[tensorboard]'" in capsys.readouterr().out
