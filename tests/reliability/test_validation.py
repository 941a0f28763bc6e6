"""Bad input gets a clear error and nothing else.

* every field of every config class rejects values of the wrong type or non-finite values with a
  ``ValueError`` that starts with ``Class.field=<value>``; semantic rules (PSD covariances,
  connected graphs with a leader link, sorted positive grids, periods dividing the horizon,
  shapes, memory limits) likewise;
* environment constructor arguments of every front end;
* bad actions, bad seeds and steps after the end raise *before* anything changes: the
  :class:`~mas_rukf_env.envs.base.TuningCore` state, its bookkeeping arrays, every noise
  stream's RNG state and gymnasium's own RNG are snapshotted before and after the failing call,
  and a twin environment that never saw the bad call stays bit-for-bit in step afterwards;
* corrupt, truncated, wrong-version and missing Q-table files: ``ValueError``, nothing half-loaded.
"""

from __future__ import annotations

import copy
import dataclasses
import io
import json
import math
import re
import zipfile
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from mas_rukf_env.agents.tabular_q import FORMAT_VERSION, TabularQTuner, load_q_tables, save_q_tables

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
)
from mas_rukf_env.core.rng import SOURCES
from mas_rukf_env.envs import CovarianceTuningEnv, CovarianceTuningVectorEnv
from mas_rukf_env.envs.sb3 import SB3ParameterSharingVecEnv

ENV_ID = "mas_rukf_env/CovarianceTuning-v0"
SHORT = {"plant__horizon": 0.3}  # 3 decision periods
NAN, INF = float("nan"), float("inf")

SUB_CONFIGS = [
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
]
ALL_CONFIGS = [*SUB_CONFIGS, ScenarioConfig]


def _prefix(owner: str, field: str) -> str:
    return "^" + re.escape(f"{owner}.{field}=")


# --------------------------------------------------------------------------------------------
# 1. every config field rejects junk of the wrong type (generic sweep)
# --------------------------------------------------------------------------------------------

JUNK: dict[str, Any] = {
    "object": object(),
    "none": None,
    "str": "garbage",
    "bool": True,
    "nan": NAN,
    "inf": INF,
    "neg-inf": -INF,
    "str-list": ["1", "2"],
    "ragged": ((1.0,), (1.0, 2.0)),
    "complex": 1 + 2j,
}


def _is_valid_junk(cls: type, field: str, label: str) -> bool:
    """The few junk values that are legitimately valid for a field."""
    default = getattr(cls(), field)
    if label == "bool" and isinstance(default, bool):
        return True
    if label == "none" and default is None:  # an optional field (e.g. start_cell: the nominal start)
        return True
    return cls is ScenarioConfig and field == "name" and label == "str"


SWEEP = [
    (cls, f.name, label)
    for cls in ALL_CONFIGS
    for f in dataclasses.fields(cls)
    for label in JUNK
    if not _is_valid_junk(cls, f.name, label)
]


@pytest.mark.parametrize(
    ("cls", "field", "label"), SWEEP, ids=[f"{c.__name__}.{f}-{lab}" for c, f, lab in SWEEP]
)
def test_every_field_rejects_junk(cls: type, field: str, label: str) -> None:
    value = JUNK[label]
    with pytest.raises(ValueError, match=_prefix(cls.__name__, field)) as ei:
        cls(**{field: value})
    assert repr(value) in str(ei.value)  # the bad value is named


def test_sweep_covers_every_field() -> None:
    swept = {(c, f) for c, f, _ in SWEEP}
    for cls in ALL_CONFIGS:
        for f in dataclasses.fields(cls):
            assert (cls, f.name) in swept


# --------------------------------------------------------------------------------------------
# 2. semantic rules, field by field
# --------------------------------------------------------------------------------------------

NOT_PSD4 = ((1.0, 2.0, 0, 0), (2.0, 1.0, 0, 0), (0, 0, 1.0, 0), (0, 0, 0, 1.0))
NEG_DEF2 = ((-1.0, 0.0), (0.0, -1.0))
PATH3 = ((0, 1, 0), (1, 0, 1), (0, 1, 0))
ISOLATED3 = ((0, 1, 0), (1, 0, 0), (0, 0, 0))  # agent 2 has no neighbour
X3 = ((1.0, 0.5, 0.0, 0.0),) * 3
PLANT3 = {"x_init": X3, "h1": (0.1,) * 3, "h2": (0.1,) * 3}

RULES: list[tuple[type, dict[str, Any], str]] = [
    # noise levels: negative, non-finite, non-PSD, non-symmetric, semi-definite where definite needed
    (PlantConfig, {"Q_true": (1e-6, 1e-6, -1e-4, 1e-4)}, "Q_true"),
    (PlantConfig, {"Q_true": (1e-6, NAN, 1e-4, 1e-4)}, "Q_true"),
    (PlantConfig, {"Q_true": (1e-6, 1e-6, INF, 1e-4)}, "Q_true"),
    (PlantConfig, {"Q_true": NOT_PSD4}, "Q_true"),
    (PlantConfig, {"Q_true": np.ones((4, 4)) - 2 * np.eye(4)}, "Q_true"),
    (MeasurementConfig, {"R_true": NEG_DEF2}, "R_true"),
    (MeasurementConfig, {"R_true": (0.0, 0.0)}, "R_true"),
    (MeasurementConfig, {"R_true": ((1.0, 0.5), (0.4, 1.0))}, "R_true"),
    (MeasurementConfig, {"R_true": (1e-2, NAN)}, "R_true"),
    (MeasurementConfig, {"dropout_prob": NAN}, "dropout_prob"),
    (MeasurementConfig, {"dropout_prob": 1.0 + 1e-12}, "dropout_prob"),
    (FaultConfig, {"link_dropout_prob": -1e-12}, "link_dropout_prob"),
    (FaultConfig, {"link_dropout_prob": INF}, "link_dropout_prob"),
    (FaultConfig, {"scale": -0.5}, "scale"),
    (FaultConfig, {"uncertainty": ((-0.1, 1.0, 0.0),) * 6}, "uncertainty"),
    (FilterConfig, {"P0": (0.1, 0.1, 0.1, 0.0)}, "P0"),
    (FilterConfig, {"P0": NOT_PSD4}, "P0"),
    (FilterConfig, {"Q_nominal": (0.0, 0.0, 0.0, 0.0)}, "Q_nominal"),
    (FilterConfig, {"R_nominal": NEG_DEF2}, "R_nominal"),
    (FilterConfig, {"kappa": -4.0}, "kappa"),
    (GridConfig, {"Q_shape": (1.0, 1.0, 1.0, -1.0)}, "Q_shape"),
    (GridConfig, {"R_shape": ((1.0, 2.0), (2.0, 1.0))}, "R_shape"),
    # graphs
    (GraphConfig, {"adjacency": ISOLATED3, "leader_gains": (1.0, 1.0, 1.0)}, "adjacency"),
    (GraphConfig, {"adjacency": PATH3, "leader_gains": (0.0, 0.0, 0.0)}, "leader_gains"),
    (GraphConfig, {"adjacency": PATH3, "leader_gains": (0.0, NAN, 0.0)}, "leader_gains"),
    (GraphConfig, {"adjacency": PATH3, "leader_gains": (1.0, 0.0)}, "leader_gains"),
    (GraphConfig, {"adjacency": ((0.0,),), "leader_gains": (0.0,)}, "leader_gains"),
    (GraphConfig, {"adjacency": ((0, 1, 0), (1, 0, 1), (0, 0.5, 0)), "leader_gains": (1, 0, 0)}, "adjacency"),
    (GraphConfig, {"adjacency": ((0, INF), (INF, 0)), "leader_gains": (1.0, 0.0)}, "adjacency"),
    (GraphConfig, {"adjacency": np.zeros((2, 2, 2)), "leader_gains": (1.0, 0.0)}, "adjacency"),
    # grids: non-positive, non-finite, unsorted, repeated, empty, not 1-D
    (GridConfig, {"q_values": (-1e-3, 1e-2)}, "q_values"),
    (GridConfig, {"q_values": (0.0, 1e-2)}, "q_values"),
    (GridConfig, {"q_values": (1e-3, INF)}, "q_values"),
    (GridConfig, {"q_values": (1e-3, 1e-1, 1e-2)}, "q_values"),
    (GridConfig, {"r_values": (1e-3, 1e-3)}, "r_values"),
    (GridConfig, {"r_values": ()}, "r_values"),
    (GridConfig, {"r_values": ((1e-3, 1e-2),)}, "r_values"),
    (GridConfig, {"init_cell": (0, 4)}, "init_cell"),
    (GridConfig, {"init_cell": (0, 0, 0)}, "init_cell"),
    (GridConfig, {"init_cell": (0.0, 1.0)}, "init_cell"),
    # shapes
    (PlantConfig, {"x_init": ((0.0, 0.0, 0.0),)}, "x_init"),
    (PlantConfig, {"x_init": (0.0, 0.0, 0.0, 0.0)}, "x_init"),
    (PlantConfig, {"x_init": np.zeros((0, 4))}, "x_init"),
    (PlantConfig, {"h1": (0.1,) * 5}, "h1"),
    (PlantConfig, {"f_gains": np.ones((4, 3))}, "f_gains"),
    (PlantConfig, {"f_gains": np.ones((3, 2))}, "f_gains"),
    (PlantConfig, {"switch_times": (5.0, 10.0, 15.0, 20.0)}, "switch_times"),
    (PlantConfig, {"dt": 0.01, "horizon": 0.015}, "horizon"),
    (ControllerConfig, {"K1": np.ones((2, 2))}, "K1"),
    (ControllerConfig, {"K2": (1.0, -1.0)}, "K2"),
    (ControllerConfig, {"p": 5.0, "q": 5.0}, "p"),
    (FaultConfig, {"delay": np.ones((6, 2))}, "delay"),
    (RandomizationConfig, {"log10_r_train": (-3.0,)}, "log10_r_train"),
    # integers given as floats, bools given as ints
    (TuningConfig, {"period": 10.0}, "period"),
    (ControllerConfig, {"cnn_order": 2.0}, "cnn_order"),
    (AUKFConfig, {"window": 50.0}, "window"),
    (ControllerConfig, {"cnn_clip": 1}, "cnn_clip"),
    (FilterConfig, {"redraw_sigma": 0}, "redraw_sigma"),
    (PlantConfig, {"filter_knows_disturbance": np.float64(1.0)}, "filter_knows_disturbance"),
    (RandomizationConfig, {"enabled": 1}, "enabled"),
    # numbers given as strings
    (PlantConfig, {"dt": "0.01"}, "dt"),
    (PlantConfig, {"h1": ("0.1",) * 6}, "h1"),
    (TuningConfig, {"alpha": "0.2"}, "alpha"),
    (GridConfig, {"q_values": ("1e-3", "1e-2")}, "q_values"),
    # choices given the wrong way
    (MeasurementConfig, {"model": "POSITION"}, "model"),
    (MeasurementConfig, {"model": ["position"]}, "model"),
    (FaultConfig, {"mode": np.array(["none", "delay"])}, "mode"),
    # memory limits (docs/reliability.md)
    (AUKFConfig, {"window": 10_001}, "window"),
    (RandomizationConfig, {"log10_r_train": (-3.0, 6.0)}, "log10_r_train"),
    (RandomizationConfig, {"log10_qv_test": (-16.0, -3.0)}, "log10_qv_test"),
    (RandomizationConfig, {"log10_r_test": (400.0, 500.0)}, "log10_r_test"),
]


@pytest.mark.parametrize(
    ("cls", "kwargs", "field"), RULES, ids=[f"{c.__name__}.{f}-{i}" for i, (c, _, f) in enumerate(RULES)]
)
def test_semantic_rules(cls: type, kwargs: dict, field: str) -> None:
    with pytest.raises(ValueError, match=_prefix(cls.__name__, field)):
        cls(**kwargs)


def _scenario(**parts: Any) -> ScenarioConfig:
    return ScenarioConfig(**parts)


CROSS: list[tuple[Callable[[], Any], str]] = [
    # periods that do not divide the horizon
    (lambda: _scenario(tuning=TuningConfig(period=7)), "tuning.period"),
    (lambda: _scenario(plant=PlantConfig(horizon=1.0), tuning=TuningConfig(period=3)), "tuning.period"),
    (lambda: _scenario(plant=PlantConfig(horizon=0.05), tuning=TuningConfig(period=10)), "tuning.period"),
    # agent counts that disagree
    (lambda: _scenario(plant=PlantConfig(**PLANT3)), "graph.adjacency"),
    (
        lambda: _scenario(
            plant=PlantConfig(**PLANT3),
            graph=GraphConfig(adjacency=PATH3, leader_gains=(1.0, 0.0, 0.0)),
            fault=FaultConfig(mode="delay"),
        ),
        "fault.uncertainty",
    ),
    # a delay buffer of more than 10,000 plant steps
    (lambda: _scenario(fault=FaultConfig(mode="delay", scale=250.0)), "fault.delay"),
    (
        lambda: _scenario(
            fault=FaultConfig(mode="delay", scale=100.0),
            randomization=RandomizationConfig(enabled=True, fault_scale_test=(0.5, 3.0)),
        ),
        "fault.delay",
    ),
    (lambda: _scenario(name=("a",)), "name"),
    (lambda: _scenario(grid={"q_values": (1.0,)}), "grid"),
]


@pytest.mark.parametrize(("make", "field"), CROSS, ids=[f"{f}-{i}" for i, (_, f) in enumerate(CROSS)])
def test_scenario_cross_field_rules(make: Callable[[], Any], field: str) -> None:
    with pytest.raises(ValueError, match=_prefix("ScenarioConfig", field)):
        make()


def test_numpy_scalars_are_accepted_and_normalised() -> None:
    """numpy numbers are fine and are stored as Python types (hashable, one kernel signature)."""
    p = PlantConfig(
        dt=np.float64(0.01),
        horizon=np.int64(1),
        disturbance_amp=np.float32(0.5),
        filter_knows_disturbance=np.bool_(True),
    )
    assert (
        type(p.dt) is float
        and type(p.disturbance_amp) is float
        and type(p.horizon) is float
        and p.filter_knows_disturbance is True
    )
    t = TuningConfig(period=np.int32(10), mode=np.str_("safe"))
    assert type(t.period) is int and type(t.mode) is str
    g = GridConfig(q_values=np.array([1e-3, 1e-2]), r_values=[1, 2], init_cell=np.array([1, 0]))
    assert g.init_cell == (1, 0) and all(type(c) is int for c in g.init_cell)
    c = ControllerConfig(cnn_order=np.int64(3), W_min=-5, W_max=np.float64(5.0))
    assert type(c.cnn_order) is int and type(c.W_min) is float
    hash(ScenarioConfig(plant=dataclasses.replace(p, horizon=50.0)))
    # a one-agent system with a leader link and a disconnected delay profile that is never used
    one = GraphConfig(adjacency=((0.0,),), leader_gains=(1.0,))
    assert one.n_agents == 1


def test_overrides_are_validated_with_field_and_value() -> None:
    with pytest.raises(ValueError, match=r"^PlantConfig\.dt='0\.01': must be a number"):
        mre.get_scenario("default/uncertain-dynamics", plant__dt="0.01")
    with pytest.raises(ValueError, match=r"^TuningConfig\.period=True"):
        mre.get_scenario("default/uncertain-dynamics", tuning__period=True)
    with pytest.raises(ValueError, match=r"^GridConfig\.q_values=\(0\.1, 0\.01\)"):
        mre.get_scenario("default/uncertain-dynamics", grid__q_values=(0.1, 0.01))
    with pytest.raises(ValueError, match=r"^ScenarioConfig\.tuning\.period=3: must divide"):
        mre.get_scenario("default/uncertain-dynamics", plant__horizon=1.0, tuning__period=3)
    with pytest.raises(ValueError, match="grid__q_valuez"):
        mre.get_scenario("default/uncertain-dynamics", grid__q_valuez=(0.1,))


@pytest.mark.parametrize("name", ["default/uncertain-dynamic", "paper/comm_delay", "Default/comm-delay"])
def test_unknown_scenario_is_a_keyerror_with_a_suggestion(name: str) -> None:
    with pytest.raises(KeyError, match="did you mean") as ei:
        mre.get_scenario(name)
    assert repr(name) in str(ei.value)
    with pytest.raises(KeyError, match="known:"):
        mre.get_scenario("zzzzzzzzzzzzzzzzzzzzzzzzzzzzzz")


# --------------------------------------------------------------------------------------------
# 3. environment constructor arguments, every front end
# --------------------------------------------------------------------------------------------

FRONT_ENDS: dict[str, Callable[..., Any]] = {
    "parallel": lambda **kw: mre.parallel_env(**kw),
    "aec": lambda **kw: mre.env(**kw),
    "gym": lambda **kw: CovarianceTuningEnv(**kw),
    "gym.make": lambda **kw: gym.make(ENV_ID, **kw),
    "vector": lambda **kw: CovarianceTuningVectorEnv(num_envs=2, **kw),
    "make_vec": lambda **kw: gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", **kw),
    "sb3": lambda **kw: SB3ParameterSharingVecEnv(num_scenarios=2, **kw),
}

BAD_KWARGS: list[tuple[dict[str, Any], type[Exception], str]] = [
    ({"scenario": "default/uncertain-dynamic"}, KeyError, "did you mean"),
    ({"scenario": 3}, ValueError, "scenario=3"),
    ({"scenario": None}, ValueError, "scenario=None"),
    ({"action_mode": "bogus"}, ValueError, "action_mode='bogus'"),
    ({"action_mode": 1}, ValueError, "action_mode=1"),
    ({"action_mode": ["move"]}, ValueError, "action_mode="),
    ({"reward_mode": "reward"}, ValueError, "reward_mode='reward'"),
    ({"reward_mode": None}, ValueError, "reward_mode=None"),
    ({"render_mode": "rgb"}, ValueError, "render_mode='rgb'"),
    ({"render_mode": 1}, ValueError, "render_mode=1"),
    ({"randomize": "yes"}, ValueError, "randomize='yes'"),
    ({"split": "val"}, ValueError, "split='val'"),
    ({"divergence_penalty": NAN}, ValueError, "divergence_penalty=nan"),
    ({"divergence_penalty": "-10"}, ValueError, "divergence_penalty='-10'"),
    ({"divergence_penalty": True}, ValueError, "divergence_penalty=True"),
    ({"nis_target": -1.0}, ValueError, "nis_target=-1.0"),
    ({"nis_target": None}, ValueError, "nis_target=None"),
    ({"max_cycles": 0}, ValueError, "max_cycles=0"),
    ({"max_cycles": True}, ValueError, "max_cycles=True"),
    ({"max_cycles": 1.5}, ValueError, "max_cycles=1.5"),
    ({"max_cylces": 5}, ValueError, "max_cylces=5"),  # a typo lands in the overrides
    ({"plant__bogus": 1}, ValueError, "has no field 'bogus'"),
    ({"bogus__x": 1}, ValueError, "unknown section 'bogus'"),
    ({"plant__dt": -0.01}, ValueError, "PlantConfig.dt=-0.01"),
    ({"plant__horizon": 1.0, "tuning__period": 3}, ValueError, "ScenarioConfig.tuning.period=3"),
    ({"measurement__dropout_prob": 2.0}, ValueError, "MeasurementConfig.dropout_prob=2.0"),
]


def _front_end_cases() -> list[tuple[str, dict, type, str]]:
    out = []
    for fe in FRONT_ENDS:
        for kw, exc, match in BAD_KWARGS:
            if fe == "sb3" and kw.get("action_mode") == ["move"]:
                continue
            if fe in ("gym.make", "make_vec") and "render_mode" in kw:
                continue  # gymnasium's own checks come first (tested on the class)
            out.append((fe, kw, exc, match))
    out += [
        ("vector", {"num_envs": 0}, ValueError, "num_envs=0"),
        ("vector", {"num_envs": True}, ValueError, "num_envs=True"),
        ("vector", {"num_envs": "2"}, ValueError, "num_envs='2'"),
        ("vector", {"autoreset_mode": "sometimes"}, ValueError, "autoreset_mode='sometimes'"),
        ("sb3", {"action_mode": "joint-cell"}, ValueError, "action_mode='joint-cell'"),
        ("sb3", {"num_scenarios": 0}, ValueError, "num_envs=0"),
    ]
    return out


@pytest.mark.parametrize(
    ("front_end", "kwargs", "exc", "match"),
    [pytest.param(*c, id=f"{c[0]}-{i}") for i, c in enumerate(_front_end_cases())],
)
def test_constructor_arguments(front_end: str, kwargs: dict, exc: type, match: str) -> None:
    kw = dict(kwargs)
    if front_end == "vector" and "num_envs" in kw:
        with pytest.raises(exc, match=re.escape(match)):
            CovarianceTuningVectorEnv(**kw)
        return
    if front_end == "sb3" and "num_scenarios" in kw:
        with pytest.raises(exc, match=re.escape(match)):
            SB3ParameterSharingVecEnv(**kw)
        return
    with pytest.raises(exc, match=re.escape(match)):
        FRONT_ENDS[front_end](**kw)


# --------------------------------------------------------------------------------------------
# 4. bad actions / seeds / steps after the end change nothing
# --------------------------------------------------------------------------------------------

_CORE_ARRAYS = (
    "cells",
    "probe_cells",
    "prev_cells",
    "probe_moves",
    "log_scales",
    "probe_log_scales",
    "last_reward",
    "last_nis",
    "periods",
    "done",
    "ready",
    "obs",
)


def core_snapshot(core: Any) -> dict[str, Any]:
    """Everything a TuningCore holds that a step or reset could change, RNG states included."""
    snap: dict[str, Any] = {}
    if core._state is not None:
        for name, value in zip(core._state._fields, core._state, strict=True):
            snap["state." + name] = value.copy()
    for name in _CORE_ARRAYS:
        snap[name] = getattr(core, name).copy()
    for b, st in enumerate(core.streams):
        if st is not None:
            for src in SOURCES:
                snap[f"rng[{b}].{src}"] = copy.deepcopy(getattr(st, src).bit_generator.state)
    for b, root in enumerate(core._roots):
        if root is not None:
            snap[f"root[{b}]"] = (root.entropy, tuple(root.spawn_key), root.n_children_spawned)
    snap["last_output"] = core._last_output
    return snap


def env_snapshot(env: Any) -> dict[str, Any]:
    base = getattr(env, "venv", env)
    base = getattr(base, "unwrapped", base)
    snap = core_snapshot(base.core)
    rng = getattr(base, "_np_random", None)
    if rng is not None:
        snap["np_random"] = copy.deepcopy(rng.bit_generator.state)
    for name in ("_autoreset", "agents"):
        if hasattr(base, name):
            snap[name] = copy.copy(getattr(base, name))
    if isinstance(env, SB3ParameterSharingVecEnv):
        snap["sb3_seeds"] = list(env._seeds)
    return snap


def assert_same(before: dict[str, Any], after: dict[str, Any]) -> None:
    assert before.keys() == after.keys()
    for k, v in before.items():
        if isinstance(v, np.ndarray):
            assert v.dtype == after[k].dtype, k
            np.testing.assert_array_equal(v, after[k], err_msg=k)
        elif k == "last_output":
            assert v is after[k], k
        else:
            assert v == after[k], k


class FrontEnd:
    """Uniform driver: make, reset, a valid action, bad actions, step, flattened outputs."""

    def __init__(self, kind: str, action_mode: str, n: int = 3, **kw: Any) -> None:
        self.kind, self.mode, self.n = kind, action_mode, n
        kw = {**SHORT, **kw}
        if kind == "parallel":
            self.env = mre.parallel_env(action_mode=action_mode, **kw)
        elif kind == "gym":
            self.env = CovarianceTuningEnv(action_mode=action_mode, **kw)
        elif kind == "vector":
            self.env = CovarianceTuningVectorEnv(num_envs=n, action_mode=action_mode, **kw)
        else:
            self.env = SB3ParameterSharingVecEnv(num_scenarios=n, action_mode=action_mode, **kw)
        base = getattr(self.env, "venv", self.env)
        self.core = base.core
        self.A = self.core.n_agents
        C, D = self.core.grid_shape
        self.nact = 5 if action_mode == "move" else C * D

    def reset(self, seed: int = 0) -> Any:
        if self.kind == "sb3":
            self.env.seed(seed)
            return self.env.reset()
        return self.env.reset(seed=seed)

    def good(self, rng: np.random.Generator) -> Any:
        A, n, cont = self.A, self.n, self.mode == "continuous"
        if self.kind == "parallel":
            if cont:
                return {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in self.env.possible_agents}
            return {a: int(rng.integers(self.nact)) for a in self.env.possible_agents}
        lead = {"gym": (), "vector": (n,), "sb3": (n * A,)}[self.kind]
        per = () if self.kind == "sb3" else (A,)
        if self.mode == "joint-cell":
            return rng.integers(self.nact, size=lead) if lead else int(rng.integers(self.nact))
        if cont:
            return rng.uniform(-1, 1, lead + per + (2,)).astype(np.float32)
        return rng.integers(self.nact, size=lead + per)

    def bad(self) -> list[tuple[str, Any]]:
        A, n, k = self.A, self.n, self.nact
        cont = self.mode == "continuous"
        if self.kind == "parallel":
            agents = self.env.possible_agents
            ok = dict.fromkeys(agents, np.zeros(2, np.float32) if cont else 0)

            def one(v: Any) -> dict:
                return {**ok, agents[-1]: v}

            cases = [
                ("not-a-dict", [0] * A),
                ("missing-agent", {a: ok[a] for a in agents[1:]}),
                ("extra-agent", {**ok, "agent_99": ok[agents[0]]}),
                ("none", one(None)),
                ("bool", one(True)),
                ("string", one("1")),
            ]
            if cont:
                cases += [
                    ("nan", one(np.array([np.nan, 0.0], np.float32))),
                    ("inf", one(np.array([0.0, np.inf]))),
                    ("-inf", one(np.array([-np.inf, 0.0]))),
                    ("above", one(np.array([1.0001, 0.0]))),
                    ("below", one(np.array([0.0, -1.5]))),
                    ("shape-3", one(np.zeros(3))),
                    ("scalar", one(0.5)),
                    ("shape-2x1", one(np.zeros((2, 1)))),
                    ("complex", one(np.array([0j, 0j]))),
                    ("bool-array", one(np.array([True, False]))),
                ]
            else:
                cases += [
                    ("too-large", one(k)),
                    ("negative", one(-1)),
                    ("float", one(1.0)),
                    ("np-float", one(np.float32(2))),
                    ("nan", one(np.nan)),
                    ("array", one(np.array([1, 2]))),
                    ("list", one([1])),
                    ("np-too-large", one(np.int64(k))),
                    ("bool-0d", one(np.array(True))),
                    ("float-0d", one(np.array(1.0))),
                ]
            return cases
        lead: tuple[int, ...] = {"gym": (), "vector": (n,), "sb3": (n * A,)}[self.kind]
        per: tuple[int, ...] = () if self.kind == "sb3" else (A,)
        if self.mode == "joint-cell":
            cases = [
                ("too-large", np.full(lead, k) if lead else k),
                ("negative", np.full(lead, -1) if lead else -1),
                ("float", np.full(lead, 1.5) if lead else 1.5),
                ("per-agent-shape", np.zeros(lead + (A,), dtype=int)),
                ("none", None),
                ("string", "3"),
                ("bool", np.full(lead, True) if lead else True),
            ]
            return cases
        shape = lead + per + ((2,) if cont else ())
        z = np.zeros(shape, np.float32 if cont else np.int64)

        def at_last(v: Any) -> np.ndarray:
            a = z.astype(np.float64).copy() if isinstance(v, float) else z.copy()
            a.reshape(-1)[-1] = v
            return a

        cases = [
            ("none", None),
            ("string", np.full(shape, "0")),
            ("object", np.array([None] * int(np.prod(shape)), dtype=object).reshape(shape)),
            ("bool", np.zeros(shape, dtype=bool)),
            ("short", np.zeros((shape[0] - 1, *shape[1:]), z.dtype)),
            ("long", np.zeros((shape[0] + 1, *shape[1:]), z.dtype)),
        ]
        if not (self.kind == "sb3" and not cont):  # SB3 may hand discrete actions as (n, 1)
            cases.append(("extra-axis", z[..., None]))
        cases += [
            ("scalar", z.reshape(-1)[0]),
        ]
        if cont:
            cases += [
                ("nan", at_last(np.nan)),
                ("inf", at_last(np.inf)),
                ("above", at_last(1.0001)),
                ("below", at_last(-1.5)),
                ("complex", z.astype(complex)),
                ("flat", z.reshape(-1)),
            ]
        else:
            cases += [
                ("too-large", at_last(k)),
                ("negative", at_last(-1)),
                ("float", z.astype(np.float64)),
                ("nan", at_last(float("nan"))),
            ]
            if self.kind == "sb3":
                cases.append(("with-cont-axis", np.zeros((n * A, 2), np.int64)))
        return cases

    def step(self, action: Any) -> list[np.ndarray]:
        out = self.env.step(action)
        flat: list[np.ndarray] = []
        for item in out:
            if isinstance(item, dict):
                for key in sorted(item, key=str):
                    v = item[key]
                    flat.append(np.asarray(v if not isinstance(v, dict) else sorted(map(str, v.items()))))
            elif isinstance(item, list):  # sb3 infos
                flat.append(np.asarray([sorted(map(str, d.items())) for d in item], dtype=object))
            else:
                flat.append(np.asarray(item))
        return flat


def _same_outputs(a: list[np.ndarray], b: list[np.ndarray]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b):
        if x.dtype == object:
            assert x.tolist() == y.tolist()
        else:
            np.testing.assert_array_equal(x, y)


CASES = [
    (kind, mode)
    for kind, modes in (
        ("parallel", ("move", "cell", "continuous")),
        ("gym", ("move", "cell", "joint-cell", "continuous")),
        ("vector", ("move", "cell", "joint-cell", "continuous")),
        ("sb3", ("move", "cell", "continuous")),
    )
    for mode in modes
]


@pytest.mark.parametrize(("kind", "mode"), CASES, ids=[f"{k}-{m}" for k, m in CASES])
def test_bad_actions_change_nothing(kind: str, mode: str) -> None:
    fe, twin = FrontEnd(kind, mode), FrontEnd(kind, mode)
    fe.reset(5)
    twin.reset(5)
    rng_a, rng_b = np.random.default_rng(1), np.random.default_rng(1)
    _same_outputs(fe.step(fe.good(rng_a)), twin.step(twin.good(rng_b)))
    n_bad = 0
    for label, bad in fe.bad():
        before = env_snapshot(fe.env)
        with pytest.raises(ValueError):
            fe.step(bad)
        assert_same(before, env_snapshot(fe.env)), label
        n_bad += 1
    assert n_bad >= 7
    # the failed calls left no trace: the env stays bit for bit in step with its twin
    for _ in range(4):  # crosses the 3-period horizon (autoreset / truncation)
        a, b = fe.good(rng_a), twin.good(rng_b)
        _same_outputs(fe.step(a), twin.step(b))
        if kind in ("parallel", "gym") and not fe.core.ready[0]:
            break


def test_vector_bad_action_while_an_autoreset_is_pending_changes_nothing() -> None:
    fe, twin = FrontEnd("vector", "move", n=4, max_cycles=1), FrontEnd("vector", "move", n=4, max_cycles=1)
    fe.reset(3)
    twin.reset(3)
    good = np.full((4, 6), 4)
    _same_outputs(fe.step(good), twin.step(good))  # every sub-env truncates: autoreset pending
    assert fe.env._autoreset.all()
    bad = good.copy()
    bad[2, 1] = 9
    before = env_snapshot(fe.env)
    with pytest.raises(ValueError, match=r"\[0, 5\)"):
        fe.step(bad)
    assert_same(before, env_snapshot(fe.env))
    for _ in range(3):
        _same_outputs(fe.step(good), twin.step(good))


@pytest.mark.parametrize("kind", ["parallel", "gym"])
def test_step_after_the_end_or_before_reset_is_a_clear_error(kind: str) -> None:
    fe = FrontEnd(kind, "move")
    good = fe.good(np.random.default_rng(0))
    with pytest.raises(RuntimeError, match="reset"):
        fe.step(good)
    fe.reset(0)
    for _ in range(3):
        fe.step(good)
    assert not fe.core.ready[0]
    before = env_snapshot(fe.env)
    with pytest.raises(RuntimeError, match="reset"):
        fe.step(good)
    # a bad action after the end: still the end-of-episode error, still nothing changed
    with pytest.raises(RuntimeError):
        fe.step(fe.bad()[-1][1])
    assert_same(before, env_snapshot(fe.env))


def test_vector_step_after_the_end_with_autoreset_disabled() -> None:
    venv = CovarianceTuningVectorEnv(num_envs=2, autoreset_mode=AutoresetMode.DISABLED, max_cycles=1, **SHORT)
    with pytest.raises(RuntimeError, match="reset"):
        venv.step(np.full((2, 6), 4))
    venv.reset(seed=0)
    venv.step(np.full((2, 6), 4))
    before = env_snapshot(venv)
    with pytest.raises(RuntimeError, match="reset_mask"):
        venv.step(np.full((2, 6), 4))
    assert_same(before, env_snapshot(venv))


BAD_SEEDS = [-1, 1.5, "0", True, np.float64(2.0), [1]]


@pytest.mark.parametrize("seed", BAD_SEEDS, ids=[repr(s) for s in BAD_SEEDS])
@pytest.mark.parametrize("kind", ["parallel", "gym", "vector", "sb3"])
def test_bad_seeds_change_nothing(kind: str, seed: Any) -> None:
    fe = FrontEnd(kind, "move", n=2)
    fe.reset(0)
    fe.step(fe.good(np.random.default_rng(0)))
    before = env_snapshot(fe.env)
    with pytest.raises(ValueError, match="seed"):
        if kind == "sb3":
            fe.env.seed(seed)
            fe.env.reset()
        else:
            fe.env.reset(seed=seed)
    assert_same(before, env_snapshot(fe.env))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"seed": [0, 1, 2]}, "length num_envs=2"),
        ({"seed": [0, -5]}, "seed=-5"),
        ({"seed": [0, None, 3][:2] + ["x"]}, "length"),
        ({"options": "reset_mask"}, "options="),
        ({"options": {"reset_mask": np.array([1, 0])}}, "reset_mask"),
        ({"options": {"reset_mask": np.array([False, False])}}, "reset_mask"),
        ({"options": {"reset_mask": np.array([True])}}, "reset_mask"),
    ],
)
def test_vector_bad_reset_arguments_change_nothing(kwargs: dict, match: str) -> None:
    venv = CovarianceTuningVectorEnv(num_envs=2, **SHORT)
    venv.reset(seed=0)
    venv.step(np.full((2, 6), 1))
    before = env_snapshot(venv)
    with pytest.raises(ValueError, match=re.escape(match)):
        venv.reset(**kwargs)
    assert_same(before, env_snapshot(venv))


# --------------------------------------------------------------------------------------------
# 5. Q-table files
# --------------------------------------------------------------------------------------------


def _trained_tuner(shared: bool = False) -> TabularQTuner:
    tuner = TabularQTuner(shared=shared)
    tuner.tables = np.arange((1 if shared else 6) * 4 * 4 * 5, dtype=np.float64).reshape(-1, 4, 4, 5)
    return tuner


def _write_npz(path: Any, **arrays: Any) -> None:
    with open(path, "wb") as f:
        np.savez(f, **arrays)


def _header(**extra: Any) -> np.ndarray:
    h = {"format_version": FORMAT_VERSION, "shared": False, "shape": [6, 4, 4, 5], **extra}
    return np.array(json.dumps(h))


def _bad_files(tmp_path: Any) -> list[tuple[str, Any]]:
    good = tmp_path / "good.npz"
    save_q_tables(str(good), _trained_tuner())
    raw = good.read_bytes()
    tables = np.zeros((6, 4, 4, 5))
    files: list[tuple[str, Any]] = [
        ("missing", tmp_path / "missing.npz"),
        ("directory", tmp_path),
    ]

    def put(name: str, data: bytes) -> None:
        p = tmp_path / f"{name}.npz"
        p.write_bytes(data)
        files.append((name, p))

    put("empty", b"")
    put("garbage", b"not a zip file at all" * 10)
    put("json", json.dumps({"tables": []}).encode())
    # truncated at many lengths (a crash during a non-atomic copy)
    for cut in sorted({1, 10, 100, len(raw) // 3, len(raw) // 2, len(raw) - 100, len(raw) - 1}):
        put(f"truncated-{cut}", raw[:cut])
    # one flipped byte inside the stored table data (zip CRC catches it)
    flipped = bytearray(raw)
    flipped[len(raw) // 2] ^= 0xFF
    put("bitflip", bytes(flipped))
    cases = {
        "version-0": {"tables": tables, "header": _header(format_version=0)},
        "version-2": {"tables": tables, "header": _header(format_version=FORMAT_VERSION + 1)},
        "version-str": {"tables": tables, "header": _header(format_version=str(FORMAT_VERSION))},
        "version-bool": {"tables": tables, "header": _header(format_version=True)},
        "version-missing": {"tables": tables, "header": np.array(json.dumps({"shape": [6, 4, 4, 5]}))},
        "header-list": {"tables": tables, "header": np.array(json.dumps([1, 2]))},
        "header-not-json": {"tables": tables, "header": np.array("{version: 1")},
        "no-header": {"tables": tables},
        "no-tables": {"header": _header()},
        "shape-mismatch": {"tables": tables, "header": _header(shape=[6, 4, 4, 4])},
        "wrong-last-axis": {"tables": np.zeros((6, 4, 4, 4)), "header": _header(shape=[6, 4, 4, 4])},
        "wrong-ndim": {"tables": np.zeros((6, 4, 20)), "header": _header(shape=[6, 4, 20])},
        "nan": {"tables": np.full((6, 4, 4, 5), np.nan), "header": _header()},
        "inf": {"tables": np.full((6, 4, 4, 5), np.inf), "header": _header()},
        "strings": {"tables": np.full((6, 4, 4, 5), "x"), "header": _header()},
        "shared-not-bool": {"tables": tables, "header": _header(shared="yes")},
        "shared-wrong-shape": {"tables": tables, "header": _header(shared=True)},
    }
    for name, arrays in cases.items():
        p = tmp_path / f"{name}.npz"
        _write_npz(p, **arrays)
        files.append((name, p))
    # a pickled object array (np.load refuses pickles)
    p = tmp_path / "pickled.npz"
    _write_npz(p, tables=np.array([object()], dtype=object), header=_header())
    files.append(("pickled", p))
    # a zip with the right names but garbage members
    p = tmp_path / "bad-members.npz"
    with zipfile.ZipFile(p, "w") as z:
        z.writestr("tables.npy", b"\x93NUMPY garbage")
        z.writestr("header.npy", b"garbage")
    files.append(("bad-members", p))
    return files


def test_bad_q_table_files_raise_valueerror_and_load_nothing(tmp_path) -> None:
    files = _bad_files(tmp_path / "files")
    assert len(files) >= 30
    for name, path in files:
        existing = _trained_tuner()
        before = existing.tables.copy()
        with pytest.raises(ValueError) as ei:
            load_q_tables(str(path), existing)
        assert str(path) in str(ei.value), name
        np.testing.assert_array_equal(existing.tables, before)  # nothing half-loaded
        assert existing.shared is False
        with pytest.raises(ValueError):
            load_q_tables(path)  # os.PathLike as well
    with pytest.raises(ValueError, match="path="):
        load_q_tables(None)  # type: ignore[arg-type]


@pytest.mark.parametrize("shared", [False, True])
def test_q_table_round_trip(tmp_path, shared: bool) -> None:
    tuner = _trained_tuner(shared)
    save_q_tables(str(tmp_path / "q.npz"), tuner, {"scenario": "x"})
    got = load_q_tables(str(tmp_path / "q.npz"))
    assert got.shared is shared
    np.testing.assert_array_equal(got.tables, tuner.tables)


def test_failed_save_leaves_the_old_file_and_no_temporary(tmp_path, monkeypatch) -> None:
    path = tmp_path / "q.npz"
    save_q_tables(str(path), _trained_tuner())
    old = path.read_bytes()

    def boom(*args: Any, **kwargs: Any) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", boom)
    with pytest.raises(OSError, match="disk full"):
        save_q_tables(str(path), _trained_tuner(shared=True))
    assert path.read_bytes() == old
    assert sorted(p.name for p in tmp_path.iterdir()) == ["q.npz"]
    with pytest.raises(ValueError, match="no tables"):
        save_q_tables(str(path), TabularQTuner())


def test_npz_in_memory_sanity() -> None:
    """The helper that writes test files produces what np.load reads (guards the test itself)."""
    buf = io.BytesIO()
    np.savez(buf, tables=np.zeros((6, 4, 4, 5)), header=_header())
    buf.seek(0)
    with np.load(buf) as z:
        assert json.loads(str(z["header"]))["format_version"] == FORMAT_VERSION
        assert z["tables"].shape == (6, 4, 4, 5)
    assert math.isfinite(float(np.load(io.BytesIO(buf.getvalue()))["tables"].sum()))
