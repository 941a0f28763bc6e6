"""The `mas-rukf` command line: help, simulate, bench, clear errors."""

from __future__ import annotations

import json

import pytest

from train.cli import main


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

    assert main(["warmup", "--info"]) == 0
    out = capsys.readouterr().out
    loc = mre.cache_info()
    assert out.startswith("numba cache: ") and (loc.path is None or loc.path in out)
    assert main(["warmup"]) == 0
    out = capsys.readouterr().out
    # the compiled episode, the per-period kernel and their helpers: compiled now or loaded
    n = [int(w) for w in out.split("warmed up in")[1].replace(",", " ").split() if w.isdigit()]
    assert len(n) == 2 and sum(n) >= 3, out
