"""A new adaptive output filter's settings come from its registry entry alone
(mas_rukf_env.modes.ADAPTIVE_FILTERS): ScenarioConfig picks the section up, checks its type and
its start cell, without an edit of config.py; the kernel's record of them (AdaptParams.filters)
is built from the registry too, without an edit of core/layout.py or core/sim.py."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import textwrap

import pytest

from mas_rukf_env import config, modes
from mas_rukf_env.core import layout as L
from mas_rukf_env.core import sim


def test_every_registered_filter_has_its_section_of_its_type():
    fields = {f.name: f for f in dataclasses.fields(config.ScenarioConfig)}
    for m in modes.ADAPTIVE_FILTERS:
        assert isinstance(m, modes.AdaptiveFilter)
        assert fields[m.config].default_factory is m.settings, m.name
        assert isinstance(getattr(config.ScenarioConfig(), m.config), m.settings)


def test_a_declared_section_of_another_type_is_refused():
    @dataclasses.dataclass(frozen=True)
    class Other:
        start_cell: tuple[int, int] | None = None

    class Bad:
        __annotations__ = {"vb": "Other"}
        vb = dataclasses.field(default_factory=Other)

    with pytest.raises(TypeError, match=r"ScenarioConfig\.vb"):
        config._with_adaptive_sections(Bad)


TOY = textwrap.dedent(
    """
    import dataclasses, importlib
    from dataclasses import dataclass
    import mas_rukf_env.modes as modes

    # the toy filter's own module: its settings, validated like every section
    @dataclass(frozen=True)
    class ToyConfig:
        gain: float = 0.5
        start_cell: tuple[int, int] | None = None

        def __post_init__(self):
            if not 0.0 < self.gain < 1.0:
                raise ValueError(f"ToyConfig.gain: {self.gain!r} must be in (0, 1)")

    # the registry entry, the one other place a new filter's settings touch
    toy = modes.AdaptiveFilter("toy", 99, "toy", "tests", "a toy filter", ToyConfig)
    modes.ADAPTIVE_FILTERS = modes.Axis(
        "adaptive filters", "estimator", (*modes.ADAPTIVE_FILTERS.entries, toy)
    )
    import mas_rukf_env.config as config
    config = importlib.reload(config)  # config.py as it is, read against the larger registry
    names = [f.name for f in dataclasses.fields(config.ScenarioConfig)]
    assert names.index("toy") == names.index("vb") + 1, names
    cfg = config.ScenarioConfig()
    assert cfg.toy == ToyConfig()
    cfg = dataclasses.replace(cfg, toy=ToyConfig(gain=0.25))
    assert cfg.toy.gain == 0.25
    for bad, msg in ((dict(toy="x"), "toy"), (dict(toy=ToyConfig(start_cell=(99, 0))), "toy.start_cell")):
        try:
            config.ScenarioConfig(**bad)
        except ValueError as e:
            assert msg in str(e), e
        else:
            raise AssertionError(bad)
    print("ok")
    """
)


def test_a_toy_filter_needs_only_its_module_and_the_registry():
    run = subprocess.run([sys.executable, "-c", TOY], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-3000:]
    assert run.stdout.strip().endswith("ok")


def test_the_kernel_record_of_the_settings_is_the_registry_s():
    cfg = config.ScenarioConfig(sage_husa=config.SageHusaConfig(b=0.9, q_form="gain"))
    rec = modes.adaptive_settings(cfg)
    assert rec._fields == tuple(m.config for m in modes.ADAPTIVE_FILTERS)
    for m in modes.ADAPTIVE_FILTERS:
        part = getattr(rec, m.config)
        assert part == getattr(cfg, m.config).kernel_params(), m.name
        # a record of scalars of one type each: the kernel keeps one compiled signature
        assert all(type(v) in (int, float) for v in part), (m.name, part)
    assert rec.sage_husa.b == 0.9 and rec.sage_husa.q_form == L.Q_FORM_GAIN
    assert rec.vb.q_weight == 1.0 - cfg.vb.rho_q
    assert sim.core_params(cfg).adapt_args.filters == rec
    # one record class for every config: a second config does not make a new kernel type
    assert type(modes.adaptive_settings(config.ScenarioConfig())) is type(rec)


def test_the_filters_codes_are_distinct_and_not_adapt_none():
    codes = [*modes.ADAPTIVE_FILTERS.codes().values(), *modes.MULTIPLE_MODEL.codes().values()]
    assert L.ADAPT_NONE not in codes
    assert len(set(codes)) == len(codes)
