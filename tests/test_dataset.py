"""Trajectory datasets: export, round trip, schema, contents."""

from __future__ import annotations

import numpy as np
import pytest
from mas_rukf_env.agents import FixedCellTuner, NisBandTuner, TabularQTuner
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


def _env_loop(cfg, tuner, mode, seed):
    """The reference: the episode as a plain ParallelEnv loop, read off the env's core each period
    (the dataset runs it through ``run_policy``)."""
    from mas_rukf_env.core.layout import OUT

    env = mre.parallel_env(scenario=cfg, action_mode=mode)
    env.core.record = True
    obs, infos = env.reset(seed=seed)
    tuner.reset(env)
    steps = {k: [] for k in ("x", "y", "y_mask", "u", "x_hat")}
    periods = {k: [] for k in ("P_hat", "cells", "nis", "logdet_s", "nll")}
    while env.agents:
        obs, _, _, _, infos = env.step(tuner.act(obs, infos))
        out = env.core.last_output
        for k in steps:
            steps[k].append(getattr(out, k)[0, : int(out.steps[0])])
        periods["P_hat"].append(env.core.state.Pf[0, :, OUT].copy())
        periods["cells"].append(env.core.cells[0].copy())
        for k, v in (("nis", out.nis), ("logdet_s", out.logdet), ("nll", out.nll)):
            periods[k].append(v[0, :, OUT].copy())
    st = env.core.state
    return (
        {k: np.concatenate(v) for k, v in steps.items()},
        {k: np.array(v) for k, v in periods.items()},
        {"Q_true": st.Q_true[0], "R_true": st.R_true[0], "fault_scale": st.fault_scale[0],
         "dynamics_scale": st.dynamics_scale[0]},
    )  # fmt: skip


@pytest.mark.parametrize(
    ("estimator", "tuner", "mode", "scenario"),
    [
        ("heuristic", NisBandTuner, "move", {"measurement__dropout_prob": 0.2}),
        ("rukf", TabularQTuner, "move", {}),
        ("fixed:0,3", lambda: FixedCellTuner((0, 3)), "cell", {"plant__horizon": 12.0}),  # loses the plant
    ],
)
def test_the_dataset_holds_the_env_episode_bit_for_bit(tmp_path, estimator, tuner, mode, scenario):
    kw = {"plant__horizon": 3.0, **scenario}
    cfg = mre.get_scenario(
        "default/comm-delay" if estimator != "fixed:0,3" else "default/uncertain-dynamics", **kw
    )
    name = f"test/dataset-env-{estimator.replace(':', '_').replace(',', '_')}"
    mre.register_scenario(cfg, name)
    path = tmp_path / "d.npz"
    export_dataset(str(path), [name], [4], estimator=estimator)
    d = load_dataset(str(path))
    steps, periods, consts = _env_loop(cfg, tuner(), mode, 4)
    n, P = int(d["length"][0]), periods["cells"].shape[0]
    assert n == steps["x"].shape[0] and (n < cfg.plant.n_steps) == (estimator == "fixed:0,3")
    for k, v in steps.items():
        np.testing.assert_array_equal(d[k][0, :n], v, err_msg=k)
    for k, v in periods.items():
        np.testing.assert_array_equal(d[k][0, :P], v, err_msg=k)
    assert np.all(np.isnan(d["P_hat"][0, P:])) and np.all(d["cells"][0, P:] == -1)
    for k, v in consts.items():
        np.testing.assert_array_equal(d[k][0], v, err_msg=k)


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


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    mre.register_scenario(
        mre.get_scenario("default/uncertain-dynamics", plant__horizon=1.0), "test/dataset-c"
    )
    path = tmp_path_factory.mktemp("ds") / "good.npz"
    export_dataset(str(path), ["test/dataset-c"], [0, 1])
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _tampered(tmp_path, good, **changes):
    data = {**good, **changes}
    path = tmp_path / "bad.npz"
    np.savez(path, **data)
    return str(path)


def _with(good, key, fn):
    a = good[key].copy()
    fn(a)
    return a


@pytest.mark.parametrize(
    ("change", "match"),
    [
        (lambda g: {"length": np.array([10**9, 100])}, r"length\[0\]=1000000000 outside \[0, 100\]"),
        (lambda g: {"length": np.array([-5, 100])}, r"length\[0\]=-5 outside"),
        (
            lambda g: {"x": _with(g, "x", lambda a: a.__setitem__((0, 5, 0, 0), np.inf))},
            "'x' has NaN or inf in the valid part",
        ),
        (lambda g: {"y": _with(g, "y", lambda a: a.__setitem__((1, 0, 2, 1), np.nan))}, "'y' has NaN or inf"),
        (
            lambda g: {"Q_true": _with(g, "Q_true", lambda a: a.__setitem__((0, 0, 0), np.nan))},
            "'Q_true' must be finite",
        ),
        (
            lambda g: {"R_true": _with(g, "R_true", lambda a: a.__setitem__((0, 0, 0), -1.0))},
            "'R_true' holds a covariance that is not positive semi-definite",
        ),
        (
            lambda g: {"P_hat": _with(g, "P_hat", lambda a: a.__setitem__((0, 0, 0, 0, 1), 5.0))},
            "'P_hat' holds a covariance that is not symmetric",
        ),
        (lambda g: {"t": g["t"][::-1].copy()}, "'t' must be finite, positive and strictly increasing"),
        (lambda g: {"tau": _with(g, "tau", lambda a: a.__setitem__((0, 0, 0), -0.1))}, "'tau'"),
        (lambda g: {"seed": np.array([-1, 1])}, "'seed' must be >= 0"),
        (lambda g: {"x": np.zeros(3)}, "array 'x' has 1 dimensions, expected 4"),
        (lambda g: {"P_hat": np.zeros((2, 3))}, "array 'P_hat' has 2 dimensions, expected 5"),
        (lambda g: {"header": np.array("[1, 2]")}, "the header must be a JSON object"),
        (lambda g: {"header": np.arange(3)}, "the header must be a JSON object"),
    ],
)
def test_contents_are_checked(tmp_path, good, change, match):
    path = _tampered(tmp_path, good, **change(good))
    with pytest.raises(ValueError, match=match) as e:
        load_dataset(path)
    assert str(e.value).startswith(path)


def test_padding_may_hold_nan_but_the_valid_part_may_not(tmp_path, good):
    # an episode that ended early: NaN after its length is padding, not an error
    x = good["x"].copy()
    x[1, 60:] = np.nan
    d = load_dataset(_tampered(tmp_path, good, x=x, length=np.array([100, 60])))
    assert d["length"].tolist() == [100, 60]
    with pytest.raises(ValueError, match="'x' has NaN or inf"):
        load_dataset(_tampered(tmp_path, good, x=x, length=np.array([100, 61])))


def test_noise_events_are_recorded(tmp_path):
    cfg = mre.get_scenario(
        "default/sensor-degradation",
        plant__horizon=3.0,
        events__event_earliest=0.5,
        events__degradation_duration=(0.5, 1.0),
        events__burst_windows=1,
        events__burst_duration=(0.3, 0.6),
    )
    mre.register_scenario(cfg, "test/dataset-events")
    path = tmp_path / "ev.npz"
    export_dataset(str(path), ["test/dataset-events"], [4], estimator="fixed:1,1")
    d = load_dataset(str(path))
    ref = mre.simulate(cfg, "fixed:1,1", seed=4)
    np.testing.assert_array_equal(d["v_scale"][0], ref.extra["vscale"])
    np.testing.assert_array_equal(d["w_scale"][0], ref.extra["wscale"])
    np.testing.assert_array_equal(d["event"][0], ref.event_flags())
    assert d["event"].any() and not d["event"].all()
    assert d["header"]["events"]["degradation_windows"] == 2
    # inside a degradation window the measurement residual is that much larger
    resid = d["y"][0] - d["x"][0, ..., :2]
    big = d["v_scale"][0] > 1.0
    ratio = np.sqrt((resid[big] ** 2).mean() / (resid[~big] ** 2).mean())
    assert 2.0 < ratio < 12.0
    # a dataset without events: multipliers 1, no flags
    plain = tmp_path / "plain.npz"
    mre.register_scenario(mre.get_scenario("default/comm-delay", plant__horizon=1.0), "test/dataset-plain")
    export_dataset(str(plain), ["test/dataset-plain"], [0])
    p = load_dataset(str(plain))
    assert np.all(p["v_scale"] == 1.0) and np.all(p["w_scale"] == 1.0) and not p["event"].any()


def test_event_flags_must_match_the_multipliers(tmp_path):
    import json

    mre.register_scenario(
        mre.get_scenario("default/process-bursts", plant__horizon=1.0, events__event_earliest=0.2),
        "test/ds-ev2",
    )
    path = tmp_path / "e.npz"
    export_dataset(str(path), ["test/ds-ev2"], [0], estimator="fixed:1,1")
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    data["event"] = ~data["event"]
    bad = tmp_path / "bad.npz"
    np.savez(bad, **data)
    with pytest.raises(ValueError, match="'event' must be set exactly"):
        load_dataset(str(bad))
    # a file of format version 2 (before the events) still loads, with no events
    header = json.loads(str(data["header"]))
    header["format_version"] = 2
    old = {k: v for k, v in data.items() if k not in ("v_scale", "w_scale", "event")}
    old["header"] = np.array(json.dumps(header))
    legacy = tmp_path / "v2.npz"
    np.savez(legacy, **old)
    d = load_dataset(str(legacy))
    assert np.all(d["v_scale"] == 1.0) and not d["event"].any()
