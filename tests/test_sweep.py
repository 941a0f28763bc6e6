"""`mas-rukf sweep`: grid expansion, own folders, retries, skipping finished jobs, Ray backend."""

from __future__ import annotations

import json
import os

import pytest
from mas_rukf_env.train.cli import main
from mas_rukf_env.train.sweep import expand, load_config


def _write(tmp_path, cfg):
    p = tmp_path / "sweep.json"
    p.write_text(json.dumps(cfg))
    return str(p)


SHORT = {"scenario": "default/uncertain-dynamics"}


def test_expand_is_the_cartesian_product_with_unique_names(tmp_path):
    cfg = load_config(
        _write(
            tmp_path,
            {
                "groups": [
                    {
                        "command": "simulate",
                        "grid": {"estimator": ["rukf", "aukf"], "seed": [0, 1, 2]},
                        "args": SHORT,
                    }
                ]
            },
        )
    )
    jobs = expand(cfg)
    assert len(jobs) == 6 and len({j.name for j in jobs}) == 6
    assert "--estimator" in jobs[0].args and "--scenario" in jobs[0].args


def test_bad_configs_are_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="no such file"):
        load_config(str(tmp_path / "missing.json"))
    with pytest.raises(ValueError, match="groups"):
        load_config(_write(tmp_path, {"name": "x"}))
    with pytest.raises(ValueError, match="command"):
        expand({"groups": [{"command": "nope"}]})


def test_local_sweep_runs_retries_reports_and_skips_done(tmp_path, capsys):
    cfg = {
        "name": "t",
        "groups": [
            {
                "command": "simulate",
                "grid": {"estimator": ["fixed:2,1", "nominal"], "seed": [3]},
                "args": SHORT,
            },
            {"command": "simulate", "grid": {"estimator": ["fixed:9,9"]}},
        ],
    }
    path = _write(tmp_path, cfg)
    out = tmp_path / "out"
    assert main(["sweep", path, "--out", str(out), "--retries", "1", "--workers", "2"]) == 2
    printed = capsys.readouterr()
    assert "1 failed" in printed.out and "FAILED simulate__estimator=fixed9-9" in printed.out
    root = out / "t"
    ok = root / "simulate__estimator=fixed2-1__seed=3"
    assert (ok / "DONE.json").exists()
    assert json.loads((ok / "result.json").read_text())["diverged"] is False
    failed = root / "simulate__estimator=fixed9-9"
    assert not (failed / "DONE.json").exists()
    assert sorted(os.listdir(failed)) == ["log.0.txt", "log.1.txt"]  # first try + one retry
    # a re-run skips the finished jobs (their results are not rewritten)
    mtime = (ok / "result.json").stat().st_mtime_ns
    cfg["groups"] = cfg["groups"][:1]
    assert main(["sweep", _write(tmp_path, cfg), "--out", str(out)]) == 0
    assert "2 skipped" in capsys.readouterr().out
    assert (ok / "result.json").stat().st_mtime_ns == mtime


@pytest.mark.slow
def test_ray_backend_on_a_local_instance(tmp_path, capsys):
    pytest.importorskip("ray")
    cfg = {
        "name": "r",
        "groups": [
            {"command": "simulate", "grid": {"estimator": ["fixed:2,1"], "seed": [0, 1]}, "args": SHORT}
        ],
    }
    out = tmp_path / "out"
    assert main(["sweep", _write(tmp_path, cfg), "--out", str(out), "--backend", "ray"]) == 0
    assert "2/2 done" in capsys.readouterr().out
    summary = json.loads((out / "r" / "sweep.json").read_text())
    assert summary["backend"] == "ray" and all(j["status"] == "done" for j in summary["jobs"])
