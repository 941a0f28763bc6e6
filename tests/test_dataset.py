"""Trajectory datasets: export, round trip, schema, contents."""

from __future__ import annotations

import numpy as np
import pytest
from mas_rukf_env.train.cli import main

import mas_rukf_env as mre
from mas_rukf_env.dataset import SCHEMA, export_dataset, load_dataset


def test_round_trip_schema_and_contents(tmp_path):
    cfg = mre.get_scenario("default/comm-delay", plant__horizon=3.0, measurement__dropout_prob=0.2)
    mre.register_scenario(cfg, "test/dataset-delay")
    path = tmp_path / "d.npz"
    export_dataset(str(path), ["test/dataset-delay"], [0, 1])
    d = load_dataset(str(path))
    assert set(SCHEMA) <= set(d)
    E, N, A = d["x"].shape[:3]
    assert (E, N, A) == (2, 300, 6) and d["length"].tolist() == [300, 300]
    # the states are those of simulate() with the same tuner and seed
    ref = mre.simulate(cfg, "rukf", seed=1)
    np.testing.assert_array_equal(d["x"][1], ref.x)
    np.testing.assert_array_equal(d["x_hat"][1], ref.x_hat)
    # measurements: position + noise of the episode's R_true; about 20 % dropped
    resid = (d["y"] - d["x"][..., :2]).reshape(-1, 2)
    np.testing.assert_allclose(np.cov(resid.T), d["R_true"][0], rtol=0.1, atol=2e-4)
    assert 0.15 < 1 - d["y_mask"].mean() < 0.25
    # the delay column: tau_i(t) = |0.4 sin(t - 5)| for agent 0
    np.testing.assert_allclose(d["tau"][0, :, 0], np.abs(0.4 * np.sin(d["t"] - 5.0)), rtol=1e-12)
    assert np.all(d["delta"] == 0)
    assert d["P_hat"].shape == (2, 30, 6, 4, 4) and np.all(np.linalg.eigvalsh(d["P_hat"][0]) > 0)
    assert d["header"]["scenario"] == "test/dataset-delay"


def test_diverged_episodes_are_padded(tmp_path):
    path = tmp_path / "nom.npz"
    cfg = mre.get_scenario("default/uncertain-dynamics", plant__horizon=12.0)
    mre.register_scenario(cfg, "test/dataset-short")
    export_dataset(
        str(path), ["test/dataset-short"], [0], estimator="fixed:0,3"
    )  # a cell that loses the plant
    d = load_dataset(str(path))
    n = int(d["length"][0])
    assert 500 < n < 1200
    assert np.all(np.isnan(d["x"][0, n:])) and np.all(np.isfinite(d["x"][0, :n]))


def test_bad_files_are_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="no such"):
        load_dataset(str(tmp_path / "missing.npz"))
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a readable"):
        load_dataset(str(bad))
    with pytest.raises(ValueError, match="estimator"):
        export_dataset(str(tmp_path / "x.npz"), ["default/uncertain-dynamics"], [0], estimator="aukf")


def test_cli_dataset(tmp_path, capsys):
    out = tmp_path / "cli.npz"
    mre.register_scenario(
        mre.get_scenario("default/uncertain-dynamics", plant__horizon=1.0), "test/dataset-1s"
    )
    assert main(["dataset", "--scenarios", "test/dataset-1s", "--seeds", "3", "--out", str(out)]) == 0
    assert "1 episodes x 100 steps x 6 agents" in capsys.readouterr().out
