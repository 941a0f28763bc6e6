"""The tuner registry: every name builds and runs, bad names are clear errors, and the commands
that take a tuner by name (dataset, evaluate, reproduce) run the same tuner as before."""

from __future__ import annotations

import numpy as np
import pytest
from mas_rukf_env.agents import (
    TUNER_NAMES,
    FixedCellTuner,
    NearestOracleTuner,
    NisBandTuner,
    RandomTuner,
    TabularQTuner,
    make_tuner,
)

import mas_rukf_env as mre
from mas_rukf_env.policy_runner import run_policy

SHORT = {"plant__horizon": 0.5}  # five decision periods

EXPECTED = {
    "rukf": (TabularQTuner, "move"),
    "tabular-q": (TabularQTuner, "move"),
    "heuristic": (NisBandTuner, "move"),
    "fixed:2,1": (FixedCellTuner, "cell"),
    "random": (RandomTuner, "move"),
    "nearest-oracle": (NearestOracleTuner, "cell"),
}


def test_the_names_are_the_documented_ones():
    assert set(TUNER_NAMES) == {n for n in EXPECTED if n != "fixed:2,1"} | {"fixed:i,j"}


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_every_name_builds_a_fresh_tuner_that_runs_in_its_mode(name):
    cls, mode = EXPECTED[name]
    tuner, got = make_tuner(name)
    assert type(tuner) is cls and got == mode
    assert make_tuner(name)[0] is not tuner  # fresh every call: no state shared between episodes
    res = run_policy(mre.get_scenario("default/uncertain-dynamics", **SHORT), tuner, seed=1, action_mode=got)
    assert res.cells.shape == (5, 6, 2) and np.all(res.cells >= 0)
    if name.startswith("fixed:"):
        assert tuner.cell == (2, 1) and np.all(res.cells == (2, 1))


@pytest.mark.parametrize("bad", ["aukf", "nominal", "Heuristic", "fixed", "", "ppo"])
def test_a_bad_name_lists_the_valid_names(bad):
    with pytest.raises(ValueError) as e:
        make_tuner(bad)
    msg = str(e.value)
    assert msg.startswith(f"name={bad!r}")
    for name in TUNER_NAMES:
        assert name in msg


def test_the_error_names_the_callers_argument():
    with pytest.raises(ValueError, match=r"^estimator='aukf': not a tuner name; must be one of rukf, "):
        make_tuner("aukf", "estimator")
    with pytest.raises(ValueError, match=r"estimator='fixed:a,1': expected 'fixed:i,j' with integers"):
        make_tuner("fixed:a,1", "estimator")
    # the cell is checked against the env's grid when the tuner starts
    tuner, mode = make_tuner("fixed:9,0")
    with pytest.raises(ValueError, match=r"cell=\(9, 0\): outside the 4x4 grid"):
        run_policy(mre.get_scenario("default/uncertain-dynamics", **SHORT), tuner, action_mode=mode)


def test_the_registry_tuners_equal_the_ones_built_by_hand():
    cfg = mre.get_scenario("default/comm-delay", plant__horizon=1.0)
    for name, by_hand, mode in (
        ("rukf", TabularQTuner(), "move"),
        ("heuristic", NisBandTuner(), "move"),
        ("random", RandomTuner(), "move"),
        ("nearest-oracle", NearestOracleTuner(), "cell"),
        ("fixed:1,3", FixedCellTuner((1, 3)), "cell"),
    ):
        tuner, got = make_tuner(name)
        a = run_policy(cfg, tuner, seed=2, action_mode=got)
        b = run_policy(cfg, by_hand, seed=2, action_mode=mode)
        np.testing.assert_array_equal(a.x_hat, b.x_hat, err_msg=name)
        np.testing.assert_array_equal(a.cells, b.cells, err_msg=name)


def test_evaluate_and_reproduce_run_the_heuristic_as_before():
    """The heuristic of ``mas-rukf evaluate`` and ``mas-rukf reproduce`` is the NIS-band tuner
    with its defaults in "move" mode, as it was when both built it by hand."""
    from mas_rukf_env.train.study.evaluate import episode_job, episode_metrics
    from mas_rukf_env.train.study.reproduce import estimator_setup, reproduce_episode, summarise

    sc = "default/uncertain-dynamics"
    overrides = {"plant__horizon": 6.0}
    job = {"group": sc, "scenario": sc, "overrides": overrides, "condition": "test", "tuner": "heuristic",
           "family": "baseline", "seed": 3, "penalty": 10.0, "kind": "heuristic"}  # fmt: skip
    row = episode_job(job)
    from mas_rukf_env.train.study.evaluate import condition_config

    cfg = condition_config(sc, overrides, "test")
    ref = episode_metrics(run_policy(cfg, NisBandTuner(), 3), cfg, 10.0, True)
    for k in ("rmse_0_50", "rmse_5_15", "aem_true_peak", "return", "cell_mode", "t_div", "survived"):
        np.testing.assert_array_equal(row[k], ref[k], err_msg=k)

    base = mre.get_scenario(sc)
    cfg_e, est = estimator_setup("heuristic", base, None)
    assert cfg_e is base and est == "heuristic"  # simulate runs the registry's tuner by name
    rep = reproduce_episode({"scenario": sc, "estimator": "heuristic", "seed": 4})
    ref2 = summarise(mre.simulate(base, NisBandTuner(), seed=4), base.plant.horizon)
    for k in ("rmse_0_50", "rmse_5_15", "aem_true_peak", "aem_50", "survived"):
        np.testing.assert_array_equal(rep[k], ref2[k], err_msg=k)


def test_the_library_imports_no_agent_module():
    """The arrow runs agents -> library only: no import statement of ``mas_rukf_env/`` (module
    level, TYPE_CHECKING or inside a function) names ``mas_rukf_env.agents``; the registry
    holds the built-in tuners as ``module:attr`` paths, and each path names its class."""
    import ast
    import importlib
    from pathlib import Path

    from mas_rukf_env import tuners

    root = Path(tuners.__file__).parent
    found = []
    for p in sorted(root.rglob("*.py")):
        for node in ast.walk(ast.parse(p.read_text())):
            names = (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else [("." * node.level) + (node.module or "")]
                if isinstance(node, ast.ImportFrom)
                else []
            )
            top = p.parent == root
            found += [
                f"{p.relative_to(root)}:{node.lineno}"
                for n in names
                if n.startswith("mas_rukf_env.agents") or (top and n.startswith(".agents"))
            ]
    assert found == []
    mod, _, attr = tuners.FIXED_CELL_TUNER.partition(":")
    assert getattr(importlib.import_module(mod), attr) is FixedCellTuner
    tuner, mode = make_tuner("fixed:0,1")
    assert isinstance(tuner, FixedCellTuner) and tuner.cell == (0, 1) and mode == "cell"
