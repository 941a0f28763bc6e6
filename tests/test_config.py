"""Configuration validation, presets and overrides."""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest

import mas_rukf_env as mre
from mas_rukf_env.config import (
    AUKFConfig,
    ControllerConfig,
    FaultConfig,
    FilterConfig,
    GraphConfig,
    GridConfig,
    MeasurementConfig,
    PlantConfig,
    RandomizationConfig,
    ScenarioConfig,
    TuningConfig,
    as_array,
)
from mas_rukf_env.scenarios import get_scenario, list_scenarios

NOT_PSD4 = ((1.0, 2.0, 0, 0), (2.0, 1.0, 0, 0), (0, 0, 1.0, 0), (0, 0, 0, 1.0))  # eigenvalues 3, -1
ASYM4 = ((1.0, 0.1, 0, 0), (0.0, 1.0, 0, 0), (0, 0, 1.0, 0), (0, 0, 0, 1.0))
# two components {0, 1} and {2, 3}
DISCONNECTED = ((0, 1, 0, 0), (1, 0, 0, 0), (0, 0, 0, 1), (0, 0, 1, 0))
PATH4 = ((0, 1, 0, 0), (1, 0, 1, 0), (0, 1, 0, 1), (0, 0, 1, 0))

BAD = [
    # PlantConfig
    (PlantConfig, {"dt": -0.01}, "dt"),
    (PlantConfig, {"dt": 0.0}, "dt"),
    (PlantConfig, {"horizon": 50.005}, "horizon"),
    (PlantConfig, {"horizon": float("inf")}, "horizon"),
    (PlantConfig, {"x_init": ((0.0, 0.0, 0.0),)}, "x_init"),
    (PlantConfig, {"x_init": ((0.0, np.nan, 0.0, 0.0),)}, "x_init"),
    (PlantConfig, {"h1": (0.1,) * 5}, "h1"),
    (PlantConfig, {"h2": (0.1,) * 7}, "h2"),
    (PlantConfig, {"switch_times": (10.0, 5.0, 15.0)}, "switch_times"),
    (PlantConfig, {"switch_times": (-1.0, 5.0, 15.0)}, "switch_times"),
    (PlantConfig, {"switch_times": (5.0, 10.0)}, "switch_times"),
    (PlantConfig, {"f_gains": ((1.0, 2.0),) * 3}, "f_gains"),
    (PlantConfig, {"disturbance_amp": -0.1}, "disturbance_amp"),
    (PlantConfig, {"Q_true": (-1e-6, 1e-6, 1e-4, 1e-4)}, "Q_true"),
    (PlantConfig, {"Q_true": NOT_PSD4}, "Q_true"),
    (PlantConfig, {"Q_true": ASYM4}, "Q_true"),
    (PlantConfig, {"Q_true": (1e-6, 1e-6, 1e-4)}, "Q_true"),
    (PlantConfig, {"Q_true": ((1.0, 0.0, 0.0, 0.0), (0.0, 1.0, 0.0, 0.0))}, "Q_true"),
    (PlantConfig, {"filter_model": "linear"}, "filter_model"),
    (PlantConfig, {"divergence_bound": 0.0}, "divergence_bound"),
    # MeasurementConfig
    (MeasurementConfig, {"model": "gps"}, "model"),
    (MeasurementConfig, {"R_true": (-1e-2, 1e-2)}, "R_true"),
    (MeasurementConfig, {"R_true": (0.0, 1e-2)}, "R_true"),  # must be definite
    (MeasurementConfig, {"R_true": ((1.0, 2.0), (2.0, 1.0))}, "R_true"),
    (MeasurementConfig, {"R_true": (1.0, 1.0, 1.0)}, "R_true"),
    (MeasurementConfig, {"dropout_prob": 1.5}, "dropout_prob"),
    (MeasurementConfig, {"dropout_prob": -0.1}, "dropout_prob"),
    # GraphConfig
    (GraphConfig, {"adjacency": DISCONNECTED, "leader_gains": (1.0, 0.0, 1.0, 0.0)}, "adjacency"),
    (GraphConfig, {"adjacency": PATH4, "leader_gains": (0.0, 0.0, 0.0, 0.0)}, "leader_gains"),
    (GraphConfig, {"adjacency": PATH4, "leader_gains": (1.0, -0.5, 0.0, 0.0)}, "leader_gains"),
    (GraphConfig, {"adjacency": PATH4, "leader_gains": (1.0, 0.0, 0.0)}, "leader_gains"),
    (GraphConfig, {"adjacency": ((0, 1, 0), (0, 0, 1), (0, 1, 0)), "leader_gains": (1.0, 0, 0)}, "adjacency"),
    (GraphConfig, {"adjacency": ((0, -1), (-1, 0)), "leader_gains": (1.0, 0.0)}, "adjacency"),
    (GraphConfig, {"adjacency": ((1, 1), (1, 0)), "leader_gains": (1.0, 0.0)}, "adjacency"),
    (GraphConfig, {"adjacency": ((0, 1, 0), (1, 0, 1)), "leader_gains": (1.0, 0.0)}, "adjacency"),
    # FaultConfig
    (FaultConfig, {"mode": "jitter"}, "mode"),
    (FaultConfig, {"uncertainty": ((0.1, 1.0),) * 6}, "uncertainty"),
    (FaultConfig, {"delay": ((-0.1, 1.0, 0.0),) * 6}, "delay"),
    (FaultConfig, {"scale": -1.0}, "scale"),
    (FaultConfig, {"link_dropout_prob": 2.0}, "link_dropout_prob"),
    # ControllerConfig
    (ControllerConfig, {"p": 5.0, "q": 3.0}, "p"),
    (ControllerConfig, {"p": 0.0}, "p"),
    (ControllerConfig, {"sigma1": 0.0}, "sigma1"),
    (ControllerConfig, {"sigma2": -0.1}, "sigma2"),
    (ControllerConfig, {"mu": -0.01}, "mu"),
    (ControllerConfig, {"eps": 0.0}, "eps"),
    (ControllerConfig, {"delta": -1.0}, "delta"),
    (ControllerConfig, {"K1": (1.0,)}, "K1"),
    (ControllerConfig, {"K1": (0.0, 1.0)}, "K1"),
    (ControllerConfig, {"K2": (1.0, 2.0, 3.0)}, "K2"),
    (ControllerConfig, {"cnn_order": 0}, "cnn_order"),
    (ControllerConfig, {"cnn_order": 9}, "cnn_order"),
    (ControllerConfig, {"cnn_order": 2.5}, "cnn_order"),
    (ControllerConfig, {"W_min": 1.0, "W_max": 0.0}, "W_min"),
    (ControllerConfig, {"feedback": "oracle"}, "feedback"),
    # FilterConfig
    (FilterConfig, {"alpha": 0.0}, "alpha"),
    (FilterConfig, {"beta": -1.0}, "beta"),
    (FilterConfig, {"kappa": -5.0}, "kappa"),
    (FilterConfig, {"P0": (1.0, 1.0, 1.0, 0.0)}, "P0"),
    (FilterConfig, {"P0": NOT_PSD4}, "P0"),
    (FilterConfig, {"Q_nominal": (-1e-7, 1e-7, 1e-5, 1e-5)}, "Q_nominal"),
    (FilterConfig, {"R_nominal": (1.0, 1.0, 1.0)}, "R_nominal"),
    (FilterConfig, {"R_nominal": (-1.0, 1.0)}, "R_nominal"),
    (FilterConfig, {"init_error": "random"}, "init_error"),
    (FilterConfig, {"consensus_gain": -0.1}, "consensus_gain"),
    (FilterConfig, {"jitter": 0.0}, "jitter"),
    # GridConfig
    (GridConfig, {"q_values": (1e-2, 1e-3)}, "q_values"),
    (GridConfig, {"q_values": (1e-3, 1e-3)}, "q_values"),
    (GridConfig, {"r_values": (0.0, 1.0)}, "r_values"),
    (GridConfig, {"r_values": ()}, "r_values"),
    (GridConfig, {"Q_shape": NOT_PSD4}, "Q_shape"),
    (GridConfig, {"R_shape": (1.0,)}, "R_shape"),
    (GridConfig, {"init_cell": (4, 0)}, "init_cell"),
    (GridConfig, {"init_cell": (0, -1)}, "init_cell"),
    # TuningConfig
    (TuningConfig, {"mode": "greedy"}, "mode"),
    (TuningConfig, {"period": 0}, "period"),
    (TuningConfig, {"period": 2.5}, "period"),
    (TuningConfig, {"reward": "nis"}, "reward"),
    (TuningConfig, {"probe": "all"}, "probe"),
    (TuningConfig, {"alpha": -0.1}, "alpha"),
    (TuningConfig, {"gamma": 1.5}, "gamma"),
    (TuningConfig, {"epsilon": 1.5}, "epsilon"),
    # AUKFConfig
    (AUKFConfig, {"window": 1}, "window"),
    (AUKFConfig, {"threshold": 0.0}, "threshold"),
    (AUKFConfig, {"fading_max": 0.5}, "fading_max"),
    # RandomizationConfig
    (RandomizationConfig, {"split": "val"}, "split"),
    (RandomizationConfig, {"log10_r_train": (0.0, -1.0)}, "log10_r_train"),
    (RandomizationConfig, {"log10_qv_test": (0.0, 1.0, 2.0)}, "log10_qv_test"),
    (RandomizationConfig, {"fault_scale_test": (-1.0, 1.0)}, "fault_scale_test"),
]


def _match(owner: str, field: str) -> str:
    return "^" + re.escape(f"{owner}.{field}=")


@pytest.mark.parametrize(
    ("cls", "kwargs", "field"), BAD, ids=[f"{c.__name__}-{f}-{i}" for i, (c, _, f) in enumerate(BAD)]
)
def test_sub_config_rejects_bad_value(cls, kwargs, field) -> None:
    with pytest.raises(ValueError, match=_match(cls.__name__, field)):
        cls(**kwargs)


@pytest.mark.parametrize(
    "cls",
    [
        PlantConfig,
        MeasurementConfig,
        GraphConfig,
        FaultConfig,
        ControllerConfig,
        FilterConfig,
        GridConfig,
        TuningConfig,
        AUKFConfig,
        RandomizationConfig,
    ],
)
def test_defaults_are_valid_frozen_and_hashable(cls) -> None:
    obj = cls()
    hash(obj)
    fld = dataclasses.fields(obj)[0].name
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(obj, fld, getattr(obj, fld))
    assert cls(**{f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}) == obj


def test_bad_value_appears_in_message() -> None:
    with pytest.raises(ValueError, match=r"MeasurementConfig\.dropout_prob=1\.5: "):
        MeasurementConfig(dropout_prob=1.5)


def test_diagonal_shorthand_and_normalisation() -> None:
    p = PlantConfig(Q_true=[1e-6, 2e-6, 1e-4, 0.0])  # PSD: a noise-free component is allowed
    np.testing.assert_array_equal(as_array(p.Q_true), np.diag([1e-6, 2e-6, 1e-4, 0.0]))
    assert isinstance(p.Q_true, tuple) and isinstance(p.Q_true[0], tuple)
    m = MeasurementConfig(R_true=np.array([[2.0, 0.5], [0.5, 1.0]]))
    assert m.R_true == ((2.0, 0.5), (0.5, 1.0))
    hash(m)
    g = GraphConfig(adjacency=PATH4, leader_gains=[1, 0, 0, 0])
    assert g.n_agents == 4 and g.leader_gains == (1.0, 0.0, 0.0, 0.0)


def test_scenario_cross_checks() -> None:
    with pytest.raises(ValueError, match=_match("ScenarioConfig", "tuning.period")):
        ScenarioConfig(tuning=TuningConfig(period=7))  # 5000 steps
    ScenarioConfig(tuning=TuningConfig(period=8))  # divides 5000
    small = GraphConfig(adjacency=PATH4, leader_gains=(1.0, 0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match=_match("ScenarioConfig", "graph.adjacency")):
        ScenarioConfig(graph=small)
    with pytest.raises(ValueError, match=_match("ScenarioConfig", "fault.uncertainty")):
        ScenarioConfig(fault=FaultConfig(mode="uncertainty", uncertainty=((0.1, 1.0, 0.0),) * 3))
    with pytest.raises(ValueError, match=_match("ScenarioConfig", "plant")):
        ScenarioConfig(plant="paper")
    # a consistent 4-agent scenario is fine
    plant = PlantConfig(x_init=((1.0, 0, 0, 0),) * 4, h1=(0.1,) * 4, h2=(0.1,) * 4)
    cfg = ScenarioConfig(plant=plant, graph=small)
    assert cfg.n_agents == 4 and cfg.n_periods == 500


# --------------------------------------------------------------------------------------------
# presets and overrides
# --------------------------------------------------------------------------------------------

FAMILIES = ("paper", "default")
FAULTS = ("uncertain-dynamics", "comm-uncertainty", "comm-delay")


def test_list_scenarios_has_presets_and_range_bearing_variants() -> None:
    names = list_scenarios()
    assert names == sorted(names)
    assert mre.list_scenarios() == names
    for fam in FAMILIES:
        for fault in FAULTS:
            base = f"{fam}/{fault}"
            assert base in names
            assert base + "+range-bearing" in names
            cfg = get_scenario(base)
            rb = get_scenario(base + "+range-bearing")
            assert cfg.name == base
            assert cfg.measurement.model == "position"
            assert rb.measurement.model == "range-bearing"
            assert rb.fault == cfg.fault and rb.plant == cfg.plant
            assert (
                cfg.fault.mode
                == {"uncertain-dynamics": "none", "comm-uncertainty": "uncertainty", "comm-delay": "delay"}[
                    fault
                ]
            )


def test_paper_and_default_presets_differ_as_documented() -> None:
    paper = get_scenario("paper/uncertain-dynamics")
    default = get_scenario("default/uncertain-dynamics")
    np.testing.assert_allclose(paper.grid.q_values, np.logspace(-5, 2, 4))
    np.testing.assert_allclose(paper.grid.r_values, np.logspace(-5, 2, 4))
    assert paper.tuning.mode == "literal" and default.tuning.mode == "safe"
    np.testing.assert_allclose(default.grid.q_values, [1e-4, 1e-3, 1e-2, 1e-1])
    np.testing.assert_allclose(default.grid.r_values, np.logspace(-3, -1.5, 4))
    np.testing.assert_allclose(np.diag(as_array(default.grid.Q_shape)), [1e-2, 1e-2, 1, 1])
    assert default.tuning.period == 10 and default.tuning.reward == "log-ratio"
    # the paper's system (Tables 1-3, Eq. 26)
    assert paper.plant.dt == 0.01 and paper.plant.horizon == 50.0
    assert paper.plant.x_init[4] == (-4.6, 1.8, 0.0, 0.0)
    assert paper.plant.h1 == (0.6, -0.2, 0.4, -0.3, 0.5, 0.5)
    assert paper.graph.leader_gains == (0.8, 0.0, 0.0, 0.0, 0.0, 0.9)
    assert paper.graph.adjacency[3][4] == 0.8


def test_unknown_scenario_suggests() -> None:
    with pytest.raises(KeyError, match=re.escape("paper/uncertain-dynamics")) as ei:
        get_scenario("paper/uncertain-dynamic")
    assert "did you mean" in str(ei.value)
    with pytest.raises(KeyError):
        get_scenario("zzzz")


def test_overrides_section_field() -> None:
    base = get_scenario("default/uncertain-dynamics")
    cfg = get_scenario(
        "default/uncertain-dynamics",
        tuning__period=20,
        measurement__dropout_prob=0.2,
        plant__Q_true=[1e-6, 1e-6, 1e-3, 1e-3],
        controller__feedback="true",
    )
    assert cfg.tuning.period == 20
    assert cfg.measurement.dropout_prob == 0.2
    assert as_array(cfg.plant.Q_true)[2, 2] == 1e-3
    assert cfg.controller.feedback == "true"
    # everything else is untouched, and the preset itself is unchanged
    assert cfg.grid == base.grid and cfg.tuning.mode == base.tuning.mode
    assert cfg.measurement.model == base.measurement.model
    assert get_scenario("default/uncertain-dynamics") == base
    assert base.tuning.period == 10


def test_overrides_whole_section_and_config_object() -> None:
    grid = GridConfig(q_values=(1e-3, 1e-2), r_values=(1e-2,))
    cfg = get_scenario("paper/comm-delay", grid=grid)
    assert cfg.grid == grid and cfg.fault.mode == "delay"
    # a section and a field of it together: the field applies on top of the section
    cfg = get_scenario("paper/comm-delay", grid=grid, grid__init_cell=(1, 0))
    assert cfg.grid.q_values == grid.q_values and cfg.grid.init_cell == (1, 0)
    # a ScenarioConfig instead of a name
    cfg2 = get_scenario(cfg, tuning__epsilon=0.5)
    assert cfg2.tuning.epsilon == 0.5 and cfg2.grid == cfg.grid


@pytest.mark.parametrize(
    ("key", "match"),
    [
        ("nosection__x", "unknown section"),
        ("tuning__nofield", "has no field"),
        ("name__x", "unknown section"),
        ("period", "section__field"),
    ],
)
def test_bad_override_keys(key: str, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        get_scenario("default/uncertain-dynamics", **{key: 1})


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"tuning__period": 7}, r"ScenarioConfig\.tuning\.period="),
        ({"measurement__dropout_prob": -1}, r"MeasurementConfig\.dropout_prob="),
        ({"plant__Q_true": [1e2, 1e2, -1.0, 1.0]}, r"PlantConfig\.Q_true="),
        ({"fault__mode": "sometimes"}, r"FaultConfig\.mode="),
    ],
)
def test_bad_override_values_are_validated(overrides, match) -> None:
    with pytest.raises(ValueError, match=match):
        get_scenario("default/uncertain-dynamics", **overrides)


def test_register_scenario() -> None:
    cfg = get_scenario("default/uncertain-dynamics", tuning__period=20)
    mre.register_scenario(cfg, "test/custom-period-20")
    try:
        assert "test/custom-period-20" in list_scenarios()
        got = get_scenario("test/custom-period-20")
        assert got.tuning.period == 20 and got.name == "test/custom-period-20"
    finally:
        from mas_rukf_env import scenarios

        scenarios._PRESETS.pop("test/custom-period-20", None)
    with pytest.raises(ValueError, match="ScenarioConfig"):
        mre.register_scenario("not a config", "x")


def _log_ratios(cfg) -> set[float]:
    return {round(float(np.log10(q / r)), 6) for q in cfg.grid.q_values for r in cfg.grid.r_values}


def test_fine_ratio_grid_has_a_distinct_q_over_r_per_cell() -> None:
    """The default grid's 16 cells hold 10 q/r ratios ((i, j) and (i + 1, j + 2) coincide); the
    ``+fine-ratio`` presets change only r, so that every cell has its own ratio."""
    bases = [n for n in list_scenarios() if n.startswith("default/") and "+" not in n]
    assert len(bases) >= 6
    for base in bases:
        cfg, fine = get_scenario(base), get_scenario(base + "+fine-ratio")
        assert fine.name == base + "+fine-ratio"
        assert dataclasses.replace(fine, name=cfg.name, grid=cfg.grid) == cfg
        np.testing.assert_array_equal(fine.grid.q_values, cfg.grid.q_values)
        assert len(_log_ratios(cfg)) == 10
        assert len(_log_ratios(fine)) == cfg.grid.shape[0] * cfg.grid.shape[1] == 16
        # the range of r stays inside the default grid's (no new extrapolation)
        assert (
            min(cfg.grid.r_values)
            <= min(fine.grid.r_values)
            < max(fine.grid.r_values)
            <= max(cfg.grid.r_values)
        )


def test_cells_with_one_q_over_r_ratio_are_one_estimator() -> None:
    """Why the default grid is degenerate: the filter's gain depends on q/r only, so cells (1, 1)
    and (2, 3) of the default grid (same ratio) differ only in the start-up transient (P0 is not
    scaled with them): whole-episode RMSE within 0.1 %, while a cell with another ratio is 50 % off."""
    cfg = get_scenario("default/uncertain-dynamics")
    q, r = cfg.grid.q_values, cfg.grid.r_values
    assert np.isclose(q[1] / r[1], q[2] / r[3])
    a, b, c = (mre.simulate(cfg, f"fixed:{cell}", seed=3).rmse for cell in ("1,1", "2,3", "1,2"))
    half = len(a) // 2
    assert abs(a.mean() / b.mean() - 1) < 1e-3
    assert np.abs(a[half:] - b[half:]).max() < 1e-3
    assert abs(a.mean() / c.mean() - 1) > 0.3
