"""The mode registries (mas_rukf_env.modes): every name list derived from them, the docs table."""

from __future__ import annotations

import importlib
import os
import re

import pytest

import mas_rukf_env as mre
from mas_rukf_env import modes
from mas_rukf_env.config import FaultConfig, MeasurementConfig, PlantConfig
from mas_rukf_env.core import kernel as K
from mas_rukf_env.core import layout as L
from mas_rukf_env.core import sim
from mas_rukf_env.tuners import RESERVED

simulate_mod = importlib.import_module("mas_rukf_env.simulate")
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_kernel_codes_are_distinct_per_axis_and_match_the_layout():
    for axis in modes.AXES:
        codes = list(axis.codes().values())
        assert len(codes) == len(set(codes)), axis.name
    assert modes.SENSORS.code("range-bearing") == L.RANGE_BEARING
    assert modes.FAULT_MODES.code("delay") == L.FAULT_DELAY
    # the adaptive filters' codes are declared in their entries; the kernel reads them there
    assert modes.ADAPTIVE_FILTERS.codes() == {"aukf": 1, "sage-husa": 2, "vb-akf": 3}
    assert (K.ADAPT_AUKF, K.ADAPT_SAGE_HUSA, K.ADAPT_VB) == (1, 2, 3)
    assert modes.FILTER_MODELS.code("kinematic") == L.FM_KINEMATIC
    # the kernel codes the simulator sends are the registry's
    assert sim.ADAPT_MODES == {**modes.ADAPTIVE_FILTERS.codes(), **modes.MULTIPLE_MODEL.codes()}
    assert sim._FAULT == modes.FAULT_MODES.codes()
    assert sim._MEAS == modes.SENSORS.codes()
    assert sim._FMODEL == modes.FILTER_MODELS.codes()


def test_an_unknown_name_lists_the_valid_ones():
    with pytest.raises(KeyError, match="position, linear, range-bearing"):
        modes.SENSORS["sonar"]
    with pytest.raises(KeyError, match="no kernel code"):
        modes.ESTIMATORS.code("rukf")
    with pytest.raises(ValueError, match="duplicate"):
        modes.Axis("x", "f", (modes.SENSORS["position"], modes.SENSORS["position"]))


@pytest.mark.parametrize(
    ("cls", "field", "axis"),
    [
        (MeasurementConfig, "model", modes.SENSORS),
        (FaultConfig, "mode", modes.FAULT_MODES),
        (PlantConfig, "filter_model", modes.FILTER_MODELS),
    ],
)
def test_configs_accept_exactly_the_registry(cls, field, axis):
    for name in axis.names:
        assert getattr(cls(**{field: name}), field) == name
    with pytest.raises(ValueError, match=re.escape(axis.names[-1])):
        cls(**{field: "no-such-mode"})


def test_derived_name_lists():
    from mas_rukf_env.train import benchmark
    from mas_rukf_env.train.study import evaluate, reproduce

    assert simulate_mod.COMPILED_ESTIMATORS == modes.ESTIMATORS.names
    for name in modes.ADAPTIVE_FILTERS.names:
        assert name in modes.ESTIMATORS
        assert name in RESERVED  # a plugin tuner cannot take an estimator's name
        assert name in evaluate.BASELINES and name in reproduce.ESTIMATORS
        assert name in benchmark.REFERENCE_BASELINES
    assert reproduce.ADAPTIVE == modes.ADAPTIVE_FILTERS.names
    assert set(reproduce.MEASUREMENTS) <= set(modes.SENSORS.names)
    with pytest.raises(ValueError, match="built-in name"):
        mre.register_tuner("sage-husa", lambda: None)


def test_every_compiled_estimator_parses():
    cfg = mre.get_scenario("default/uncertain-dynamics")
    for name in modes.ESTIMATORS.names:
        concrete = name.replace("i,j", "1,1")
        found = mre.resolve(concrete, cfg)
        kind, cell = found.kind, found.cell
        assert found.compiled and found.estimator is not None and found.estimator.name == name
        if "i,j" in name:  # fixed:i,j, sage-husa@i,j, ...: the name's base and the cell
            assert (kind, cell) == (name.split(":")[0].split("@")[0], (1, 1))
        else:
            assert (kind, cell) == (name, None)


def test_docs_table_is_the_generated_one():
    with open(os.path.join(ROOT, "docs", "architecture.md"), encoding="utf-8") as f:
        text = f.read()
    m = re.search(r"<!-- modes:start -->\n(.*?)<!-- modes:end -->", text, re.S)
    assert m is not None
    assert m.group(1) == modes.markdown(), "regenerate with mas_rukf_env.modes.markdown()"
