"""The one resolver (mas_rukf_env.resolver): every name form, its errors, the rukf rule, the
deprecated helpers it replaced, and the commands that run a name as they did before."""

from __future__ import annotations

import importlib
import re
import warnings
from dataclasses import replace

import numpy as np
import pytest
from tuner_helpers import StayInCell

import mas_rukf_env as mre
from mas_rukf_env import modes, resolver, tuners
from mas_rukf_env.resolver import TUNER, is_registry_tuner, lookup, make_tuner, resolve

SHORT = {"plant__horizon": 1.0}  # ten decision periods


@pytest.fixture
def cfg():
    return mre.get_scenario("default/uncertain-dynamics", **SHORT)


@pytest.mark.parametrize(
    "name, kind, cell, row",
    [
        ("nominal", "nominal", None, "nominal"),
        ("oracle", "oracle", None, "oracle"),
        ("rukf", "rukf", None, "rukf"),
        ("aukf", "aukf", None, "aukf"),
        ("sage-husa", "sage-husa", None, "sage-husa"),
        ("vb-akf", "vb-akf", None, "vb-akf"),
        ("imm", "imm", None, "imm"),
        ("mmae", "mmae", None, "mmae"),
        ("fixed:1,2", "fixed", (1, 2), "fixed:i,j"),
        ("huber:3,0", "huber", (3, 0), "huber:i,j"),
        ("aukf@2,0", "aukf", (2, 0), "aukf@i,j"),
        ("sage-husa@0,3", "sage-husa", (0, 3), "sage-husa@i,j"),
        ("vb-akf@2,1", "vb-akf", (2, 1), "vb-akf@i,j"),
    ],
)
def test_every_compiled_form_resolves_to_its_row(cfg, name, kind, cell, row):
    found = resolve(name, cfg)
    assert found.compiled and found.name == name
    assert (found.kind, found.cell) == (kind, cell)
    assert found.estimator is modes.ESTIMATORS[row]
    assert found == resolve(name)  # frozen, and equal however often it is read


def test_every_row_of_the_table_is_reached():
    reached = {resolve(m.name.replace("i,j", "1,1")).estimator.name for m in modes.ESTIMATORS}
    assert reached == set(modes.ESTIMATORS.names)


@pytest.mark.parametrize(
    "name, mode, family",
    [
        ("tabular-q", "move", "baseline"),
        ("heuristic", "move", "baseline"),
        ("random", "move", "baseline"),
        ("nearest-oracle", "cell", "baseline (privileged)"),
    ],
)
def test_the_registry_tuners_resolve_as_tuners(name, mode, family):
    found = resolve(name)
    assert not found.compiled and found.kind == TUNER and found.cell is None and found.estimator is None
    assert found.tuner is tuners.BUILTIN[name]
    assert (found.action_mode, found.family) == (mode, family)
    tuner, got = found.make_tuner()
    assert got == mode and hasattr(tuner, "act")


def test_rukf_is_the_compiled_estimator_and_its_twin_the_tabular_tuner(cfg):
    from mas_rukf_env.agents import FixedCellTuner, TabularQTuner

    found = resolve("rukf")
    assert found.compiled and found.kind == "rukf"
    assert found.tuner is tuners.BUILTIN["rukf"]
    tuner, mode = make_tuner("rukf")
    assert type(tuner) is TabularQTuner and mode == "move"
    tuner, mode = make_tuner("fixed:2,1")
    assert type(tuner) is FixedCellTuner and tuner.cell == (2, 1) and mode == "cell"
    # the twin is the same algorithm: the env-run learner (tabular-q) equals compiled rukf
    a = mre.simulate(cfg, "rukf", seed=2)
    b = mre.simulate(cfg, "tabular-q", seed=2)
    assert (a.estimator, b.estimator) == ("rukf", "tabular-q")
    np.testing.assert_array_equal(a.q_table, b.q_table)
    np.testing.assert_array_equal(a.x_hat, b.x_hat)
    np.testing.assert_array_equal(a.cells, b.cells)
    # a compiled estimator without a twin is no tuner object
    with pytest.raises(ValueError, match=r"^estimator='aukf': not a tuner name; must be one of rukf, "):
        make_tuner("aukf", "estimator")
    assert not is_registry_tuner("rukf") and is_registry_tuner("tabular-q")
    assert "rukf" in tuners.RESERVED  # a plugin cannot take it either


@pytest.mark.parametrize("bad", ["no-such", "Heuristic", "fixed", "", "best-constant", "rukf-safe"])
def test_an_unknown_name_lists_what_is_valid(bad):
    assert lookup(bad) is None
    with pytest.raises(ValueError) as e:
        resolve(bad, arg="estimator")
    msg = str(e.value)
    assert msg.startswith(f"estimator={bad!r}: must be a compiled estimator (")
    for name in (*modes.ESTIMATORS.names, "tabular-q", "heuristic", "random", "nearest-oracle"):
        assert name in msg
    assert "policy" in msg
    with pytest.raises(ValueError, match=re.escape(f"estimator={bad!r}: must be")):
        mre.simulate(mre.get_scenario("default/uncertain-dynamics"), bad)


@pytest.mark.parametrize("name", ["fixed:4,0", "huber:0,4", "aukf@9,9", "sage-husa@4,4", "vb-akf@0,7"])
def test_a_cell_outside_the_grid(cfg, name):
    assert resolve(name).cell is not None  # no grid without a config
    with pytest.raises(ValueError, match=re.escape(f"estimator={name!r}: cell outside the 4x4 grid")):
        resolve(name, cfg)
    with pytest.raises(ValueError, match="outside the 4x4 grid"):
        mre.simulate(cfg, name)
    fine = mre.get_scenario("default/uncertain-dynamics+fine-ratio")
    C, D = fine.grid.shape
    i, j = resolve(name).cell
    if i < C and j < D:  # a larger grid takes it
        assert resolve(name, fine).cell == (i, j)


@pytest.mark.parametrize(
    "name, form",
    [
        ("fixed:a,1", "fixed:i,j"),
        ("fixed:1", "fixed:i,j"),
        ("fixed:i,j", "fixed:i,j"),  # the pattern itself is no cell (it used to run the nominal UKF)
        ("huber:1,2,3", "huber:i,j"),
        ("aukf@x", "aukf@i,j"),
        ("vb-akf@", "vb-akf@i,j"),
    ],
)
def test_a_malformed_cell_form_is_an_error_never_a_tuner(name, form):
    with pytest.raises(ValueError, match=re.escape(f"tuner={name!r}: expected {form!r} with integers")):
        resolve(name, arg="tuner")
    assert not is_registry_tuner(name)
    with pytest.raises(ValueError, match="expected"):
        mre.simulate(mre.get_scenario("default/uncertain-dynamics"), name)


def test_a_negative_cell_is_refused_without_a_grid():
    with pytest.raises(ValueError, match=r"estimator='fixed:-1,0': a grid cell's indices are >= 0"):
        resolve("fixed:-1,0")


def test_a_registered_tuner_resolves_as_a_tuner(clean_registries, cfg):
    assert lookup("stay-in-cell") is None
    entry = mre.register_tuner("stay-in-cell", StayInCell, family="mine")
    found = resolve("stay-in-cell", cfg)
    assert not found.compiled and found.kind == TUNER and found.tuner is entry
    assert found.family == "mine" and found.action_mode is None  # the tuner's own attribute
    tuner, mode = found.make_tuner()
    assert isinstance(tuner, StayInCell) and mode == "cell"
    assert is_registry_tuner("stay-in-cell")
    assert "stay-in-cell" in resolver.estimator_names()[1]
    res = mre.simulate(cfg, "stay-in-cell", seed=1)
    assert res.estimator == "stay-in-cell" and np.all(res.cells == (1, 1))
    for taken in ("rukf", "v1-schedule"):
        with pytest.raises(ValueError, match="built-in name"):
            mre.register_tuner(taken, StayInCell)


def test_the_deprecated_helpers_warn_and_answer_as_before(cfg):
    S = importlib.import_module("mas_rukf_env.simulate")  # mas_rukf_env.simulate is the function

    with pytest.warns(DeprecationWarning, match="use mas_rukf_env.resolve"):
        assert S.parse_estimator("huber:2,1", cfg) == ("huber", (2, 1))
    with pytest.warns(DeprecationWarning, match="resolve"):
        assert S.parse_estimator("aukf", cfg) == ("aukf", None)
    with pytest.warns(DeprecationWarning), pytest.raises(ValueError, match="outside the 4x4 grid"):
        S.parse_estimator("fixed:9,0", cfg)
    with pytest.warns(DeprecationWarning), pytest.raises(ValueError, match="a tuner, not a compiled"):
        S.parse_estimator("heuristic", cfg)
    with pytest.warns(DeprecationWarning, match="resolve"):
        assert [S.runs_as_tuner(n) for n in ("heuristic", "rukf", "fixed:1,1", "fixed:i,j", "nope", 3)] == [
            True,
            False,
            False,
            False,
            False,
            False,
        ]
    for fixed_cell in (S.fixed_cell, tuners.fixed_cell):
        with pytest.warns(DeprecationWarning, match=r"resolve\(name\)\.cell"):
            assert fixed_cell("fixed:2,3") == (2, 3) and fixed_cell("aukf") is None
    with pytest.warns(DeprecationWarning, match="resolve"):
        assert tuners.is_tuner("rukf") and tuners.is_tuner("heuristic") and not tuners.is_tuner("aukf")
    with pytest.warns(DeprecationWarning, match="resolver.make_tuner"):
        assert tuners.make_tuner("fixed:0,1")[1] == "cell"


def test_the_package_itself_calls_no_deprecated_helper(cfg):
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        for name in ("rukf", "fixed:1,1", "huber:1,1", "sage-husa@1,1", "heuristic"):
            mre.simulate_many(cfg, name, seeds=(0, 1), threads=2)
        from mas_rukf_env.train.benchmark import resolve_tuners

        resolve_tuners(["rukf", "fixed:1,2", "heuristic", "huber:1,2"])


def test_the_variants_a_name_stands_for(cfg):
    """A cell form runs the config its name stands for, bit for bit."""
    huber = mre.simulate(cfg, "huber:1,2", seed=4)
    by_hand = mre.simulate(replace(cfg, robust=replace(cfg.robust, update="huber")), "fixed:1,2", seed=4)
    np.testing.assert_array_equal(huber.x_hat, by_hand.x_hat)
    assert huber.estimator == "huber:1,2" and np.all(huber.cells == (1, 2))
    sh = mre.simulate(cfg, "sage-husa@0,3", seed=4)
    ref = mre.simulate(replace(cfg, sage_husa=replace(cfg.sage_husa, start_cell=(0, 3))), "sage-husa", seed=4)
    np.testing.assert_array_equal(sh.x_hat, ref.x_hat)
    cfg_k, kind = resolve("huber:1,2").kernel(cfg)
    assert kind == "fixed" and cfg_k.robust.update == "huber" and cfg.robust.update != "huber"
    with pytest.raises(ValueError, match="a tuner, not a compiled estimator"):
        resolve("heuristic").kernel(cfg)


def test_simulate_many_resolves_once_and_equals_simulate(cfg, monkeypatch):
    calls = []
    real = resolver.lookup

    def counting(*a, **k):
        calls.append(a[0])
        return real(*a, **k)

    monkeypatch.setattr(resolver, "lookup", counting)
    many = mre.simulate_many(cfg, "vb-akf@2,1", seeds=(1, 2, 3), threads=2)
    assert calls == ["vb-akf@2,1"]
    for s, r in zip((1, 2, 3), many):
        np.testing.assert_array_equal(r.x_hat, mre.simulate(cfg, "vb-akf@2,1", seed=s).x_hat)


def test_benchmark_evaluate_and_reproduce_classify_as_before():
    """The rows the train side builds from a name: the same as before the resolver (the
    benchmark's entries, evaluate's policy flag, reproduce's estimator per row)."""
    from mas_rukf_env.train.benchmark import resolve_tuners
    from mas_rukf_env.train.study.evaluate import episode_job
    from mas_rukf_env.train.study.reproduce import estimator_setup

    got = resolve_tuners(
        ["rukf", "tabular-q", "fixed:1,2", "huber:1,2", "heuristic", "oracle", "nearest-oracle"]
    )
    assert [(e.family, e.kind, e.privileged) for e in got] == [
        ("baseline", "simulate", False),
        ("baseline", "policy", False),
        ("baseline", "simulate", False),  # a fixed:i,j named here is on the board
        ("baseline", "simulate", False),
        ("baseline", "policy", False),
        ("ceiling (privileged)", "simulate", True),
        ("ceiling (privileged)", "policy", True),
    ]
    with pytest.raises(ValueError, match="fixed:i,j"):
        resolve_tuners(["fixed:x"])
    sc = "default/uncertain-dynamics"
    for kind, policy in (("heuristic", True), ("fixed:1,2", False)):
        job = {"group": sc, "scenario": sc, "overrides": {"plant__horizon": 2.0}, "condition": "test",
               "tuner": kind, "family": "baseline", "seed": 3, "penalty": 10.0, "kind": kind}  # fmt: skip
        row = episode_job(job)
        assert np.isfinite(row["return"]) == policy, kind  # the env's return: tuners only
    base = mre.get_scenario(sc)
    assert [
        estimator_setup(n, base, (1, 2))[1] for n in ("nominal", "best-fixed", "tabular-q", "heuristic")
    ] == [
        "nominal",
        "fixed:1,2",
        "rukf",
        "heuristic",
    ]
