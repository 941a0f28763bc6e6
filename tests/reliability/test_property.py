"""Property test: numerical faults never escape, whatever the configuration and the actions.

Hypothesis draws whole scenarios across the documented ranges (docs/reliability.md): 1-12 agents
on random connected graphs with at least one leader link (x_init, h1, h2 and fault rows tiled
from the paper's tables), extreme grids (cells and values 1e-12..1e6), noise levels from 0 to
large, correlated covariances, measurement and link dropouts in [0, 1] (0, 1 and "draws but
never drops" included), every fault mode and scales 0..5, delays, both measurement models, every
filter model, action mode, reward mode, tuning wiring and front end (ParallelEnv, Gymnasium env,
vector env with 1-24 sub-environments, SB3 adapter), short horizons, random / extreme /
constant action sequences. About one draw in ten is deliberately invalid (a NaN or negative
noise level, a non-PSD covariance, a disconnected graph, no leader link, an unsorted or
non-positive grid, a period that does not divide the horizon, a wrong shape or type, an unknown
scenario, mode or override) and must raise the documented validation error naming the field.

Checked at every step: no exception other than those; observations float32, finite and inside
their space; rewards finite (Python floats where the API promises them); every info value
finite, except ``t_div`` which is ``inf`` exactly while running and a finite time in
(0, horizon] once the loop diverged, which ends the episode (terminated, not truncated); no
numpy ``RuntimeWarning`` (turned into errors).

``test_adaptive_estimators_no_nan_escapes`` runs the same scenario draws (valid ones) through
``simulate`` with the adaptive output filters (Sage-Husa, VB, AUKF) and random settings of
theirs: per-period values finite, records finite up to the step that lost the plant.

One configuration-and-action-sequence is one episode driven by one action stream (a vector env
of N sub-environments runs N of them per draw). The counts are printed, and written as JSON to
``$MAS_RUKF_RELIABILITY_REPORT`` when that variable is set. ``MAS_RUKF_PROPERTY_EXAMPLES``
overrides the number of draws (default 3,000: ~16,000 sequences, ~40 s on one core; the
``slow`` variant runs ten times as many).
"""

from __future__ import annotations

import collections
import json
import math
import os
import re
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mas_rukf_env.config import (
    PAPER_DELAY,
    PAPER_DELTA,
    PAPER_H1,
    PAPER_H2,
    PAPER_X_INIT,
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
from mas_rukf_env.core.layout import ST_BOUND, ST_NONFINITE
from mas_rukf_env.envs import OBS_HIGH, OBS_LOW, CovarianceTuningEnv, CovarianceTuningVectorEnv, make_config
from mas_rukf_env.envs import parallel_env as make_parallel
from mas_rukf_env.envs.sb3 import SB3ParameterSharingVecEnv

N_EXAMPLES = int(os.environ.get("MAS_RUKF_PROPERTY_EXAMPLES", "3000"))
MIN_SEQUENCES = 10_000 if N_EXAMPLES >= 3000 else 0
STATS: collections.Counter[str] = collections.Counter()

PROBS = st.one_of(st.just(0.0), st.just(1.0), st.just(1e-300), st.floats(0.0, 1.0))
LOG_GRID = st.integers(-48, 24).map(lambda k: k / 4.0)  # log10 values -12 .. 6 in quarter decades

INVALID = {
    # kind: expected (exception, message prefix)
    "nan-noise": (ValueError, "PlantConfig.Q_true="),
    "negative-noise": (ValueError, "MeasurementConfig.R_true="),
    "non-psd": (ValueError, "PlantConfig.Q_true="),
    "dropout>1": (ValueError, "MeasurementConfig.dropout_prob="),
    "link-dropout<0": (ValueError, "FaultConfig.link_dropout_prob="),
    "disconnected": (ValueError, "GraphConfig.adjacency="),
    "no-leader": (ValueError, "GraphConfig.leader_gains="),
    "unsorted-grid": (ValueError, "GridConfig.q_values="),
    "nonpositive-grid": (ValueError, "GridConfig.r_values="),
    "period": (ValueError, "ScenarioConfig.tuning.period="),
    "shape": (ValueError, "PlantConfig.h1="),
    "type-str": (ValueError, "PlantConfig.dt="),
    "type-bool": (ValueError, "TuningConfig.period="),
    "unknown-scenario": (KeyError, "unknown scenario"),
    "action-mode": (ValueError, "action_mode="),
    "reward-mode": (ValueError, "reward_mode="),
    "override": (ValueError, "override "),
}


@st.composite
def specs(draw: Any) -> dict[str, Any]:
    s: dict[str, Any] = {}
    s["A"] = draw(st.integers(1, 12))
    s["graph_seed"] = draw(st.integers(0, 2**32 - 1))
    s["dt"] = draw(st.sampled_from([0.005, 0.01, 0.02]))
    s["period"] = draw(st.sampled_from([1, 2, 5, 10, 20]))
    s["n_periods"] = min(draw(st.integers(1, 8)), 100 // s["period"])
    s["q_pos"] = draw(st.one_of(st.just(None), st.floats(-12, 0)))  # log10; None: exactly 0
    s["q_vel"] = draw(st.one_of(st.just(None), st.floats(-12, 1)))
    s["q_rho"] = draw(st.one_of(st.just(0.0), st.floats(-0.99, 0.99)))
    s["r"] = (draw(st.floats(-8, 2)), draw(st.floats(-8, 2)))
    s["r_rho"] = draw(st.one_of(st.just(0.0), st.floats(-0.99, 0.99)))
    s["model"] = draw(st.sampled_from(["position", "range-bearing"]))
    s["meas_drop"] = draw(PROBS)
    s["link_drop"] = draw(PROBS)
    s["fault"] = draw(st.sampled_from(["none", "uncertainty", "delay", "phase"]))
    s["fault_scale"] = draw(st.one_of(st.just(0.0), st.just(1.0), st.floats(0.0, 5.0)))
    s["q_grid"] = sorted(draw(st.lists(LOG_GRID, min_size=1, max_size=5, unique=True)))
    s["r_grid"] = sorted(draw(st.lists(LOG_GRID, min_size=1, max_size=5, unique=True)))
    s["cell"] = (draw(st.integers(0, len(s["q_grid"]) - 1)), draw(st.integers(0, len(s["r_grid"]) - 1)))
    s["Q_shape"] = draw(st.sampled_from(["eye", "default"]))
    s["R_shape"] = draw(st.sampled_from(["eye", "rb"]))
    s["P0"] = draw(st.floats(-6, 2))
    s["Q_nom"] = draw(st.floats(-12, 2))
    s["R_nom"] = draw(st.floats(-8, 2))
    s["init_error"] = draw(st.sampled_from(["sampled", "zero"]))
    s["consensus"] = draw(st.one_of(st.just(0.0), st.floats(0.0, 1.0)))
    s["redraw"] = draw(st.booleans())
    s["ut"] = draw(st.sampled_from([(1.0, 2.0, 1.0), (0.5, 2.0, 0.0), (1e-3, 2.0, 0.0), (1.0, 0.0, -1.0)]))
    s["filter_model"] = draw(st.sampled_from(["nominal", "true", "kinematic"]))
    s["knows_dist"] = draw(st.booleans())
    s["bound"] = draw(st.one_of(st.just(10.0), st.floats(0.5, 100.0)))
    s["dist_amp"] = draw(st.floats(0.0, 2.0))
    s["feedback"] = draw(st.sampled_from(["estimate", "true"]))
    s["cnn_order"] = draw(st.integers(1, 3))
    s["cnn_clip"] = draw(st.booleans())
    s["tuning"] = draw(st.sampled_from(["safe", "literal"]))
    s["reward_form"] = draw(st.sampled_from(["log-ratio", "paper"]))
    s["probe"] = draw(st.sampled_from(["random-move", "same"]))
    s["randomize"] = draw(st.booleans())
    s["split"] = draw(st.sampled_from(["train", "test"]))
    s["front_end"] = draw(st.sampled_from(["vector"] * 4 + ["gym", "parallel", "sb3"]))
    modes = {
        "vector": ["move", "cell", "joint-cell", "continuous"],
        "gym": ["move", "cell", "joint-cell", "continuous"],
        "parallel": ["move", "cell", "continuous"],
        "sb3": ["move", "cell", "continuous"],
    }[s["front_end"]]
    s["action_mode"] = draw(st.sampled_from(modes))
    s["reward_mode"] = draw(st.sampled_from(["innovation", "nis", "error"]))
    s["penalty"] = draw(st.one_of(st.just(-10.0), st.floats(-1e3, 1e3)))
    s["max_cycles"] = draw(st.one_of(st.none(), st.integers(1, 8)))
    s["N"] = draw(st.integers(1, 24)) if s["front_end"] == "vector" else draw(st.integers(1, 4))
    s["policy"] = draw(st.sampled_from(["random", "extreme", "constant", "random+bad"]))
    s["seed"] = draw(st.integers(0, 2**31 - 1))
    s["invalid"] = draw(st.sampled_from(sorted(INVALID))) if draw(st.integers(0, 9)) == 0 else None
    return s


# --------------------------------------------------------------------------------------------
# building a scenario from a spec
# --------------------------------------------------------------------------------------------


def _graph(A: int, seed: int, kind: str | None) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    adj = np.zeros((A, A))
    for i in range(1, A):  # a random spanning tree: connected
        j = int(rng.integers(i))
        adj[i, j] = adj[j, i] = 10.0 ** rng.uniform(-1, 0.5)
    extra = rng.uniform(0, 0.5)
    for i in range(A):
        for j in range(i + 1, A):
            if adj[i, j] == 0 and rng.random() < extra:
                adj[i, j] = adj[j, i] = 10.0 ** rng.uniform(-1, 0.5)
    b = np.zeros(A)
    leaders = rng.choice(A, size=int(rng.integers(1, A + 1)), replace=False)
    b[leaders] = 10.0 ** rng.uniform(-1, 0.5, size=leaders.size)
    if kind == "disconnected":
        adj[A - 1, :] = adj[:, A - 1] = 0.0
        b[:] = 1.0
    if kind == "no-leader":
        b[:] = 0.0
    return adj, b


def _cov(diag: list[float], rho: float, i: int, j: int) -> np.ndarray:
    if not all(v >= 0 for v in diag):  # an invalid draw (negative or NaN): keep it visible
        return np.diag(diag)
    d = np.sqrt(np.asarray(diag))
    C = np.eye(len(diag))
    C[i, j] = C[j, i] = rho
    return d[:, None] * C * d[None, :]


def _invalid_kind(s: dict[str, Any]) -> str | None:
    if s["invalid"] == "disconnected" and s["A"] == 1:
        return "no-leader"  # a single agent cannot be disconnected
    return s["invalid"]


# A valid-looking draw may still hit this documented cross-field rule: domain randomisation
# rescales Q_true's velocity block but not its position-velocity covariance.
CROSS_RULES = ("ScenarioConfig.plant.Q_true=",)


def build(s: dict[str, Any]) -> ScenarioConfig:
    """The spec's scenario (or the documented validation error for an invalid spec)."""
    A, bad = s["A"], _invalid_kind(s)
    tile = [i % 6 for i in range(A)]
    h1 = [PAPER_H1[i] for i in tile]
    if bad == "shape":
        h1 = h1 + [0.1]
    qp = 0.0 if s["q_pos"] is None else 10.0 ** s["q_pos"]
    qv = 0.0 if s["q_vel"] is None else 10.0 ** s["q_vel"]
    if bad == "nan-noise":
        qv = math.nan
    # an invalid draw has exactly one fault: keep it clear of the randomised-Q_true cross rule
    rho = 1.5 if bad == "non-psd" else s["q_rho"] if bad is None else 0.0
    if bad == "non-psd":
        qp = qv = 1e-4
    Q = _cov([qp, qp, qv, qv], rho, 0, 2)
    r = [10.0 ** s["r"][0], 10.0 ** s["r"][1]]
    if bad == "negative-noise":
        r[0] = -r[0]
    R = _cov(r, s["r_rho"], 0, 1)
    n_steps = s["period"] * s["n_periods"]
    period = s["period"]
    if bad == "period":
        period, n_steps = 3, 10
    dt: Any = str(s["dt"]) if bad == "type-str" else s["dt"]
    plant = PlantConfig(
        dt=dt,
        horizon=n_steps * s["dt"],
        x_init=[PAPER_X_INIT[i] for i in tile],
        h1=h1,
        h2=[PAPER_H2[i] for i in tile],
        Q_true=Q,
        filter_model=s["filter_model"],
        filter_knows_disturbance=s["knows_dist"],
        divergence_bound=s["bound"],
        disturbance_amp=s["dist_amp"],
    )
    meas = MeasurementConfig(
        model=s["model"], R_true=R, dropout_prob=1.5 if bad == "dropout>1" else s["meas_drop"]
    )
    adj, b = _graph(A, s["graph_seed"], bad)
    graph = GraphConfig(adjacency=adj, leader_gains=b)
    fault = FaultConfig(
        mode=s["fault"],
        uncertainty=[PAPER_DELTA[i] for i in tile],
        delay=[PAPER_DELAY[i] for i in tile],
        scale=s["fault_scale"],
        link_dropout_prob=-0.25 if bad == "link-dropout<0" else s["link_drop"],
    )
    q_vals = [10.0**v for v in s["q_grid"]]
    r_vals = [10.0**v for v in s["r_grid"]]
    if bad == "unsorted-grid":
        q_vals = q_vals[::-1] if len(q_vals) > 1 else [1e-3, 1e-3]
    if bad == "nonpositive-grid":
        r_vals = [0.0, *r_vals[1:]]
    grid = GridConfig(
        q_values=q_vals,
        r_values=r_vals,
        Q_shape=np.eye(4) if s["Q_shape"] == "eye" else (1e-2, 1e-2, 1.0, 1.0),
        R_shape=np.eye(2) if s["R_shape"] == "eye" else (1.0, 0.25),
        init_cell=s["cell"] if bad not in ("unsorted-grid", "nonpositive-grid") else (0, 0),
    )
    alpha, beta, kappa = s["ut"]
    filt = FilterConfig(
        alpha=alpha,
        beta=beta,
        kappa=kappa,
        P0=[10.0 ** s["P0"]] * 4,
        init_error=s["init_error"],
        Q_nominal=[10.0 ** s["Q_nom"]] * 4,
        R_nominal=[10.0 ** s["R_nom"]] * 2,
        consensus_gain=s["consensus"],
        redraw_sigma=s["redraw"],
    )
    ctrl = ControllerConfig(feedback=s["feedback"], cnn_order=s["cnn_order"], cnn_clip=s["cnn_clip"])
    tuning = TuningConfig(
        mode=s["tuning"],
        period=True if bad == "type-bool" else period,
        reward=s["reward_form"],
        probe=s["probe"],
    )
    rnd = RandomizationConfig(enabled=s["randomize"], split=s["split"])
    return ScenarioConfig(
        name="property",
        plant=plant,
        measurement=meas,
        graph=graph,
        fault=fault,
        controller=ctrl,
        filter=filt,
        grid=grid,
        tuning=tuning,
        randomization=rnd,
    )


def make_env(s: dict[str, Any]) -> Any:
    bad = _invalid_kind(s)
    scenario: Any = "default/uncertain-dynamix" if bad == "unknown-scenario" else build(s)
    kw: dict[str, Any] = {
        "scenario": scenario,
        "action_mode": "bogus" if bad == "action-mode" else s["action_mode"],
        "reward_mode": "bogus" if bad == "reward-mode" else s["reward_mode"],
        "divergence_penalty": s["penalty"],
        "max_cycles": s["max_cycles"],
    }
    if bad == "override":
        kw["plant_horizon"] = 1.0  # a typo of plant__horizon
    fe = s["front_end"]
    if fe == "vector":
        return CovarianceTuningVectorEnv(num_envs=s["N"], **kw)
    if fe == "gym":
        return CovarianceTuningEnv(**kw)
    if fe == "parallel":
        return make_parallel(**kw)
    return SB3ParameterSharingVecEnv(num_scenarios=s["N"], **kw)


# --------------------------------------------------------------------------------------------
# actions and checks
# --------------------------------------------------------------------------------------------


class Policy:
    def __init__(self, s: dict[str, Any], core: Any, lead: tuple[int, ...], per: tuple[int, ...]) -> None:
        self.kind = s["policy"]
        self.rng = np.random.default_rng(s["seed"] + 1)
        self.mode = s["action_mode"]
        C, D = core.grid_shape
        self.n = 5 if self.mode == "move" else C * D
        self.shape = lead + (() if self.mode == "joint-cell" else per)
        if self.mode == "continuous":
            self.shape = self.shape + (2,)
        self.fixed = self._draw()

    def _draw(self) -> np.ndarray:
        if self.mode == "continuous":
            if self.kind == "extreme":
                return self.rng.choice([-1.0, 1.0], size=self.shape).astype(np.float32)
            return self.rng.uniform(-1.0, 1.0, self.shape).astype(np.float32)
        if self.kind == "extreme":
            return self.rng.choice([0, self.n - 1], size=self.shape)
        return self.rng.integers(0, self.n, size=self.shape)

    def __call__(self) -> np.ndarray:
        return self.fixed if self.kind == "constant" else self._draw()

    def bad(self) -> np.ndarray:
        a = self._draw()
        if self.mode == "continuous":
            a = a.astype(np.float64)
            a.reshape(-1)[self.rng.integers(a.size)] = self.rng.choice([np.nan, np.inf, -np.inf, 1.5])
        else:
            a = np.asarray(a).copy()
            a.reshape(-1)[self.rng.integers(max(a.size, 1))] = self.rng.choice([-1, self.n])
        return a


LOW64 = OBS_LOW.astype(np.float64)
HIGH64 = OBS_HIGH.astype(np.float64)


def check_obs(obs: np.ndarray) -> None:
    assert isinstance(obs, np.ndarray) and obs.dtype == np.float32, (type(obs), getattr(obs, "dtype", None))
    assert np.isfinite(obs).all()
    o = obs.reshape(-1, OBS_LOW.size)
    assert (o >= OBS_LOW).all() and (o <= OBS_HIGH).all()


def check_info(v: Any, key: str = "") -> None:
    """Every number finite, except t_div (inf allowed while running, never NaN)."""
    if isinstance(v, dict):
        for k, x in v.items():
            check_info(x, str(k))
    elif isinstance(v, list | tuple):
        for x in v:
            check_info(x, key)
    elif isinstance(v, np.ndarray):
        if v.dtype.kind in "fc":
            assert not np.isnan(v).any(), key
            assert key == "t_div" or np.isfinite(v).all(), key
        else:
            assert v.dtype.kind in "biu", (key, v.dtype)
    elif isinstance(v, float | np.floating):
        assert not math.isnan(v), key
        assert key == "t_div" or math.isfinite(v), key
    else:
        assert isinstance(v, bool | int | np.integer | np.bool_ | str), (key, type(v))


def check_divergence(term: Any, trunc: Any, diverged: Any, t_div: Any, horizon: float) -> None:
    term, trunc = np.asarray(term), np.asarray(trunc)
    diverged, t_div = np.asarray(diverged), np.asarray(t_div, dtype=np.float64)
    assert not (term & trunc).any()
    np.testing.assert_array_equal(term, diverged)
    assert np.isinf(t_div[~diverged]).all()
    td = t_div[diverged]
    assert np.isfinite(td).all() and (td > 0).all() and (td <= horizon + 1e-9).all()


def _record_divergence(core: Any, idx: np.ndarray) -> None:
    st_ = core.state.status[idx]
    STATS["divergences"] += int(idx.size)
    STATS["divergences: non-finite"] += int(np.count_nonzero(st_ & ST_NONFINITE))
    STATS["divergences: beyond bound"] += int(np.count_nonzero(st_ & ST_BOUND))


def _maybe_bad(policy: Policy, step: Any, when: int, t: int) -> None:
    if policy.kind == "random+bad" and t == when:
        with pytest.raises(ValueError):
            step(policy.bad())
        STATS["bad actions rejected"] += 1


def run_single(s: dict[str, Any], env: Any, horizon: float) -> None:
    core = env.core
    A = core.n_agents
    par = s["front_end"] == "parallel"
    policy = Policy(s, core, (), (A,))
    for episode in range(2):  # a seeded episode, then one continuing the seed sequence
        obs, info = env.reset(seed=s["seed"] if episode == 0 else None)
        for o in obs.values() if par else [obs]:
            check_obs(o)
        check_info(info)
        when = int(policy.rng.integers(0, core.episode_length))
        for t in range(core.episode_length + 1):
            if par:

                def step(a: np.ndarray) -> Any:
                    return env.step({ag: a[i] for i, ag in enumerate(env.possible_agents)})

            else:
                step = env.step
            _maybe_bad(policy, step, when, t)
            obs, r, term, trunc, info = step(policy())
            STATS["steps"] += 1
            if par:
                assert set(r) == set(env.possible_agents)
                assert all(type(x) is float and math.isfinite(x) for x in r.values())
                for o in obs.values():
                    check_obs(o)
                check_obs(env.state())
                a0 = env.possible_agents[0]
                term, trunc = term[a0], trunc[a0]
                i0 = info[a0]
                assert all(d["t_div"] == i0["t_div"] for d in info.values())
            else:
                assert type(r) is float and math.isfinite(r)
                check_obs(obs)
                assert obs in env.observation_space
                i0 = info
            check_info(info)
            assert type(term) is bool and type(trunc) is bool
            check_divergence(term, trunc, i0["diverged"], i0["t_div"], horizon)
            if term:
                _record_divergence(core, np.array([0]))
            if term or trunc:
                break
        else:
            raise AssertionError("episode did not end")
        STATS["sequences"] += 1
        STATS["resets of broken side filters"] += int(core.state.resets.sum())


def run_vector(s: dict[str, Any], env: Any, horizon: float) -> None:
    core, N, A = env.core, s["N"], env.n_agents
    policy = Policy(s, core, (N,), (A,))
    obs, info = env.reset(seed=s["seed"])
    check_obs(obs)
    check_info(info)
    assert obs in env.observation_space
    ended = np.zeros(N, dtype=bool)
    when = int(policy.rng.integers(0, core.episode_length))
    for t in range(core.episode_length + 2):
        _maybe_bad(policy, env.step, when, t)
        obs, r, term, trunc, info = env.step(policy())
        STATS["steps"] += N
        check_obs(obs)
        assert isinstance(r, np.ndarray) and r.dtype == np.float64 and r.shape == (N,)
        assert np.isfinite(r).all()
        check_info(info)
        check_divergence(term, trunc, info["diverged"], info["t_div"], horizon)
        if term.any():
            _record_divergence(core, np.flatnonzero(term & ~ended))
        STATS["resets of broken side filters"] += int(core.state.resets[term | trunc].sum())
        ended |= term | trunc
        if ended.all():
            break
    assert ended.all()
    STATS["sequences"] += N


def run_sb3(s: dict[str, Any], env: Any, horizon: float) -> None:
    N, A = s["N"], env.n_agents
    core = env.venv.core
    policy = Policy(s, core, (N * A,), ())
    env.seed(s["seed"])
    obs = env.reset()
    check_obs(obs)
    ended = np.zeros(N, dtype=bool)
    when = int(policy.rng.integers(0, core.episode_length))
    for t in range(core.episode_length + 1):
        _maybe_bad(policy, env.step, when, t)
        obs, r, done, infos = env.step(policy())
        STATS["steps"] += N
        check_obs(obs)
        assert r.dtype == np.float32 and r.shape == (N * A,) and np.isfinite(r).all()
        assert done.dtype == np.bool_ and done.shape == (N * A,)
        check_info(infos)
        for k in np.flatnonzero(done):
            check_obs(infos[k]["terminal_observation"])
            assert type(infos[k]["TimeLimit.truncated"]) is bool
        d = done.reshape(N, A)
        assert (d == d[:, :1]).all()  # a scenario's agents end together
        diverged = np.array(
            [d[n, 0] and not infos[n * A]["TimeLimit.truncated"] for n in range(N)], dtype=bool
        )
        STATS["divergences"] += int(np.count_nonzero(diverged & ~ended))
        ended |= d[:, 0]
        if ended.all():
            break
    assert ended.all()
    STATS["sequences"] += N


def _features(s: dict[str, Any]) -> None:
    STATS["valid configurations"] += 1
    STATS[f"front end: {s['front_end']}"] += 1
    STATS[f"agents: {'1' if s['A'] == 1 else '2-6' if s['A'] <= 6 else '7-12'}"] += 1
    if s["fault"] != "none":
        STATS[f"fault mode: {s['fault']}"] += 1
    for key, name in (("meas_drop", "measurement dropouts"), ("link_drop", "link dropouts")):
        p = s[key]
        if p == 1.0:
            STATS[f"{name}: p = 1"] += 1
        elif p == 1e-300:
            STATS[f"{name}: drawn, never dropping"] += 1
        elif p > 0:
            STATS[f"{name}: 0 < p < 1"] += 1
    if s["q_pos"] is None or s["q_vel"] is None:
        STATS["noise-free process components"] += 1
    if max(s["q_grid"][-1], s["r_grid"][-1]) >= 5 or min(s["q_grid"][0], s["r_grid"][0]) <= -11:
        STATS["extreme grid values (<= 1e-11 or >= 1e5)"] += 1
    if s["randomize"]:
        STATS["domain randomisation"] += 1
    STATS[f"measurement model: {s['model']}"] += 1


def _run(s: dict[str, Any]) -> None:
    STATS["draws"] += 1
    bad = _invalid_kind(s)
    if bad is not None:
        exc, prefix = INVALID[bad]
        with pytest.raises(exc) as ei:
            make_env(s)
        msg = str(ei.value).strip("'\"")
        if exc is ValueError and not prefix.startswith(("override", "action_mode", "reward_mode")):
            assert re.match(re.escape(prefix), msg), (bad, msg)
        else:
            assert prefix in msg, (bad, msg)
        STATS[f"invalid draws: {exc.__name__} {prefix.rstrip('=')}"] += 1
        STATS["invalid draws"] += 1
        return
    try:
        env = make_env(s)
    except ValueError as e:
        assert str(e).startswith(CROSS_RULES), str(e)
        STATS[f"valid-looking draws rejected: {str(e).split('=')[0]}"] += 1
        STATS["invalid draws"] += 1
        return
    _features(s)
    horizon = env.cfg.plant.horizon if hasattr(env, "cfg") else env.venv.cfg.plant.horizon
    fe = s["front_end"]
    if fe == "vector":
        run_vector(s, env, horizon)
    elif fe == "sb3":
        run_sb3(s, env, horizon)
    else:
        run_single(s, env, horizon)


def check_property(n_examples: int, min_sequences: int, report_suffix: str = "") -> dict[str, int]:
    """Run ``n_examples`` hypothesis draws; return (and print / write) the counts."""

    @settings(
        max_examples=n_examples,
        deadline=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
        print_blob=True,
    )
    @given(s=specs())
    def prop(s: dict[str, Any]) -> None:
        _run(s)

    STATS.clear()
    prop()
    report = dict(sorted(STATS.items()))
    print(json.dumps(report, indent=1))
    path = os.environ.get("MAS_RUKF_RELIABILITY_REPORT")
    if path:
        with open(path + report_suffix, "w") as f:
            json.dump({"examples": n_examples, **report}, f, indent=1)
    assert STATS["sequences"] >= min_sequences, report
    assert STATS["invalid draws"] > 0 and STATS["divergences"] > 0, report
    return report


# a numpy RuntimeWarning (overflow, invalid value) escaping an env call is a fault too
@pytest.mark.filterwarnings("error::RuntimeWarning")
def test_no_numerical_fault_escapes() -> None:
    check_property(N_EXAMPLES, MIN_SEQUENCES)


@pytest.mark.slow
@pytest.mark.filterwarnings("error::RuntimeWarning")
def test_no_numerical_fault_escapes_long() -> None:
    check_property(10 * N_EXAMPLES, 10 * MIN_SEQUENCES, ".long")


DIVERGENCES = {
    # name: (overrides, status bits that must be set)
    "beyond-bound": ({"plant__divergence_bound": 0.5}, ST_BOUND),
    "huge-process-noise": ({"plant__Q_true": (1e300,) * 4}, ST_BOUND),
    "coarse-step": ({"plant__dt": 0.5, "plant__horizon": 5.0}, ST_BOUND),
    "unfactorisable-P": ({"filter__P0": (1e300,) * 4}, ST_NONFINITE),
    "huge-measurement-noise": ({"measurement__R_true": (1e200, 1e200)}, ST_NONFINITE),
}


@pytest.mark.filterwarnings("error::RuntimeWarning")
@pytest.mark.parametrize("case", sorted(DIVERGENCES))
def test_each_divergence_kind_ends_the_episode_with_a_flag_and_the_time(case: str) -> None:
    kw, bit = DIVERGENCES[case]
    kw = {"plant__horizon": 1.0, **kw}
    env = CovarianceTuningEnv(scenario="default/uncertain-dynamics", divergence_penalty=-7.0, **kw)
    venv = CovarianceTuningVectorEnv(num_envs=3, scenario="default/uncertain-dynamics", **kw)
    env.reset(seed=0)
    venv.reset(seed=0)
    for _ in range(env.core.episode_length):
        obs, r, term, trunc, info = env.step(np.full(6, 4))
        vobs, vr, vterm, _, vinfo = venv.step(np.full((3, 6), 4))
        check_obs(obs)
        check_obs(vobs)
        check_info(info)
        check_info(vinfo)
        if term:
            break
    assert term and not trunc and r == -7.0
    assert env.core.state.status[0] & bit
    assert info["diverged"] and math.isfinite(info["t_div"]) and info["t_div"] == pytest.approx(info["time"])
    assert vterm[0] and vr[0] == -10.0 and vinfo["t_div"][0] == info["t_div"]  # the vector env agrees
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.full(6, 4))
    obs, info = env.reset(seed=1)  # and the env is usable again
    check_obs(obs)
    assert info["t_div"] == math.inf and not info["diverged"]


def test_spec_builder_covers_the_documented_extremes() -> None:
    """The builder itself: a 12-agent graph is connected with a leader link; extremes validate."""
    base = {
        "A": 12,
        "graph_seed": 0,
        "dt": 0.005,
        "period": 1,
        "n_periods": 1,
        "q_pos": None,
        "q_vel": 1.0,
        "q_rho": 0.99,
        "r": (-8.0, 2.0),
        "r_rho": -0.99,
        "model": "range-bearing",
        "meas_drop": 1.0,
        "link_drop": 1e-300,
        "fault": "delay",
        "fault_scale": 5.0,
        "q_grid": [-12.0, 6.0],
        "r_grid": [-12.0, -11.75, 6.0],
        "cell": (1, 2),
        "Q_shape": "default",
        "R_shape": "rb",
        "P0": -6.0,
        "Q_nom": -12.0,
        "R_nom": 2.0,
        "init_error": "zero",
        "consensus": 1.0,
        "redraw": False,
        "ut": (1e-3, 2.0, 0.0),
        "filter_model": "kinematic",
        "knows_dist": True,
        "bound": 0.5,
        "dist_amp": 2.0,
        "feedback": "true",
        "cnn_order": 3,
        "cnn_clip": False,
        "tuning": "literal",
        "reward_form": "paper",
        "probe": "same",
        "randomize": True,
        "split": "test",
        "invalid": None,
    }
    cfg = build(base)
    assert cfg.n_agents == 12 and cfg.n_periods == 1
    assert max(cfg.graph.leader_gains) > 0
    with pytest.raises(ValueError, match=r"^GraphConfig\.adjacency="):
        build({**base, "invalid": "disconnected"})
    env = make_config(cfg)
    assert env is cfg


# --------------------------------------------------------------------------------------------
# the built-in adaptive estimators (simulate's compiled episode, not the env)
# --------------------------------------------------------------------------------------------

ADAPTIVE_SETTINGS = st.fixed_dictionaries(
    {
        "sage_husa__b": st.one_of(st.just(0.98), st.floats(1e-3, 1 - 1e-6)),
        "sage_husa__q_form": st.sampled_from(["full", "gain", "none"]),
        "vb__rho": st.one_of(st.just(1.0), st.floats(1e-3, 1.0)),
        "vb__iterations": st.integers(1, 6),
        "vb__alpha0": st.floats(1e-3, 1e3),
        "vb__q_form": st.sampled_from(["full", "gain", "none"]),
        "vb__rho_q": st.floats(1e-3, 1 - 1e-6),
    }
)


def _check_sim_result(res: Any, horizon: float) -> None:
    """Per-period values finite; the records finite up to the step the loop was lost at."""
    for name in ("nis", "nll", "nees", "rewards"):
        v = np.asarray(getattr(res, name))
        assert np.isfinite(v).all(), name
    n = len(res.t) - (1 if res.diverged else 0)  # the last record is the state that diverged
    for name in ("x_hat", "rmse", "aem", "rem"):
        v = np.asarray(getattr(res, name))
        if v.shape[:1] == res.t.shape:
            assert np.isfinite(v[:n]).all(), name
    assert res.diverged or np.isfinite(res.x_hat).all()
    assert not res.diverged or 0 < res.t_div <= horizon + 1e-9


@pytest.mark.filterwarnings("error::RuntimeWarning")
@settings(max_examples=int(os.environ.get("MAS_RUKF_PROPERTY_ADAPTIVE", "80")), deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])  # fmt: skip
@given(s=specs(), est=st.sampled_from(["sage-husa", "vb-akf", "aukf"]), adapt=ADAPTIVE_SETTINGS)
def test_adaptive_estimators_no_nan_escapes(s: dict[str, Any], est: str, adapt: dict[str, Any]) -> None:
    from mas_rukf_env import get_scenario, simulate

    if _invalid_kind(s) is not None:
        return
    try:
        cfg = get_scenario(build(s), **adapt)
    except ValueError as e:
        assert str(e).startswith(CROSS_RULES), str(e)
        return
    res = simulate(cfg, est, seed=s["seed"])
    _check_sim_result(res, cfg.plant.horizon)
