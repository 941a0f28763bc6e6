"""The fast path: vectorised sin/cos, lane-block filters, the compiled episode.

Oracles: libm and mpmath for the sin/cos; the scalar UKF helpers for the lane-block filters
(bit-identical with libm sin/cos); an independent numpy + FilterPy implementation of the closed
loop (``benchmarks/reference_loop.py``); the stepwise ``simulate`` loop (one ``sim.step`` per
period, the learner in numpy) for the compiled episode; the numpy learner for its scalar twins.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from mas_rukf_env import get_scenario, simulate
from mas_rukf_env.core import grid as G
from mas_rukf_env.core import qlearning as QL
from mas_rukf_env.core import sim
from mas_rukf_env.core.fasttrig import FAST_TRIG_LIMIT, fast_cos, fast_sin
from mas_rukf_env.core.layout import (
    EPISODE_CONSTANTS,
    FM_NOMINAL,
    NOM,
    OUT,
    POSITION,
    PROBE,
    UKFWork,
    Unscented,
)
from mas_rukf_env.core.linalg import cholesky
from mas_rukf_env.core.plant import rk4_point, rk4_staged, stage_inputs
from mas_rukf_env.core.rng import make_streams
from mas_rukf_env.core.ukf import ukf_predict_staged, ukf_update
from tests.core.stepwise import simulate_stepwise

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
from benchmarks.common import ring_scenario  # noqa: E402


@pytest.fixture
def libm_trig(monkeypatch):
    monkeypatch.setattr(sim, "FAST_TRIG", False)


def _ulps(a: np.ndarray, ref: np.ndarray) -> np.ndarray:
    return np.abs(a - ref) / np.spacing(np.maximum(np.abs(ref), 1e-300))


# --------------------------------------------------------------------------------------------
# fast_sin / fast_cos
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("scale", [1e-8, 1.0, 4.0, 100.0, FAST_TRIG_LIMIT])
def test_fast_trig_within_an_ulp_or_two_of_libm(scale: float) -> None:
    rng = np.random.default_rng(int(math.log10(scale) + 10))
    x = rng.uniform(-scale, scale, 20000)
    x[:50] = np.arange(-25, 25) * (np.pi / 2)  # next to the zeros and extrema
    s = np.array([fast_sin(v) for v in x])
    c = np.array([fast_cos(v) for v in x])
    ls = np.array([math.sin(v) for v in x])
    lc = np.array([math.cos(v) for v in x])
    # libm is within an ulp of the truth, so two ulps of libm bound an ulp of the truth
    assert _ulps(s, ls).max() <= 2.0
    assert _ulps(c, lc).max() <= 2.0
    assert np.abs(s - ls).max() <= 1e-15 and np.abs(c - lc).max() <= 1e-15


def test_fast_trig_against_mpmath() -> None:
    mpmath = pytest.importorskip("mpmath")
    mpmath.mp.prec = 120
    x = np.random.default_rng(1).uniform(-20.0, 20.0, 3000)
    for fast, exact in ((fast_sin, mpmath.sin), (fast_cos, mpmath.cos)):
        ref = np.array([float(exact(mpmath.mpf(float(v)))) for v in x])
        assert _ulps(np.array([fast(v) for v in x]), ref).max() <= 1.0


def test_fast_trig_special_values() -> None:
    for v in (math.nan, math.inf, -math.inf):
        assert math.isnan(fast_sin(v)) and math.isnan(fast_cos(v))
    assert fast_sin(0.0) == 0.0 and fast_cos(0.0) == 1.0


def test_rk4_point_matches_rk4_staged() -> None:
    rng = np.random.default_rng(2)
    G_ = np.array([[4.0, 4.0], [12.0, 12.0], [5.0, -4.0]])
    D_ = rng.standard_normal((3, 2)) * 0.1
    Gt = tuple(G_.ravel())
    Dt = tuple(D_.ravel())
    for _ in range(50):
        X = rng.standard_normal(4)
        u1, u2, h1, h2 = rng.standard_normal(4)
        ref = np.empty(4)
        rk4_staged(X, ref, 0.01, u1, u2, h1, h2, G_, D_)
        libm = rk4_point(X[0], X[1], X[2], X[3], u1, u2, 0.5 * h1, 0.5 * h2, Gt, Dt, 0.01, False)
        fast = rk4_point(X[0], X[1], X[2], X[3], u1, u2, 0.5 * h1, 0.5 * h2, Gt, Dt, 0.01, True)
        np.testing.assert_array_equal(libm[:4], ref)
        np.testing.assert_allclose(fast[:4], ref, rtol=1e-14, atol=1e-15)


# --------------------------------------------------------------------------------------------
# lane blocks == the scalar helpers
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("n_agents", [6, 24])
@pytest.mark.parametrize("fast", [False, True])
def test_lane_blocks_equal_scalar_helpers(n_agents: int, fast: bool, monkeypatch) -> None:
    """One plant step of the kernel against ukf_predict_staged + ukf_update on the same inputs."""
    monkeypatch.setattr(sim, "FAST_TRIG", fast)
    cfg = ring_scenario(n_agents, tuning__period=1)
    A = cfg.n_agents
    streams = [make_streams(0)]
    state = sim.init(cfg, streams)
    rng = np.random.default_rng(5)
    cells = rng.integers(0, 4, size=(2, 1, A, 2))
    Qo, Ro = G.cell_matrices(cfg.grid, cells[0])
    Qp, Rp = G.cell_matrices(cfg.grid, cells[1])
    for _ in range(30):  # away from the initial transient
        state, _ = sim.step(state, sim.FilterChoice(Qo, Ro, Qp, Rp), streams, cfg)
    # one filter whose P is slightly indefinite: the kernel must take the jitter fallback
    P = state.Pf[0, 1, PROBE]
    w, V = np.linalg.eigh(P)
    P -= (w[0] + 1e-7 * P.diagonal().mean()) * np.outer(V[:, 0], V[:, 0])
    draw = make_streams(0)
    for _ in range(31):  # replay the draws up to this step
        draw.process.standard_normal((1, A, 4))
        vz = draw.measurement.standard_normal((1, A, 2))
    before = state.copy()
    after, out = sim.step(state, sim.FilterChoice(Qo, Ro, Qp, Rp), streams, cfg, record=True)
    cp = sim.core_params(cfg)
    k = int(before.k[0])
    t = k * cfg.plant.dt
    Gf = np.empty((3, 2))
    Df = np.empty((3, 2))
    stage_inputs(t, cfg.plant.dt, cp.gains, cp.switch, FM_NOMINAL, 0.0, 0.0, Gf, Df)
    u = out.u[0, 0]
    xn = out.x[0, 0]
    Wm, Wc, c = cp.Wm, cp.Wc, cp.csig
    L = np.empty((4, 4))
    X = np.empty((9, 4))
    Xf = np.empty((9, 4))
    Z = np.empty((9, 2))
    Kg = np.empty((4, 2))
    nu, S, Pzz, dx, post = np.empty(2), np.empty((2, 2)), np.empty((2, 2)), np.empty(4), np.empty(2)
    n_fallback = 0
    for i in range(A):
        y = np.array([xn[i, 0], xn[i, 1]])
        y[0] += before.LR[0, 0, 0] * vz[0, i, 0]
        y[1] += before.LR[0, 1, 0] * vz[0, i, 0] + before.LR[0, 1, 1] * vz[0, i, 1]
        for f, Q, R in (
            (NOM, cp.Qnom, cp.Rnom),
            (PROBE, Qp[0, i], Rp[0, i]),
            (OUT, Qo[0, i], Ro[0, i]),
        ):
            x = before.xf[0, i, f].copy()
            P = before.Pf[0, i, f].copy()
            L0 = np.empty((4, 4))
            n_fallback += not cholesky(0.5 * (P + P.T), L0)
            ut = Unscented(Wm, Wc, c, cfg.filter.jitter)
            wk = UKFWork(L, X, Xf, Z, Kg, nu, S, Pzz, dx, post)
            assert ukf_predict_staged(
                x, P, np.ascontiguousarray(Q), 1.0, cfg.plant.dt, u[i, 0], u[i, 1], cp.h1[i], cp.h2[i],
                Gf, Df, ut, wk,
            )  # fmt: skip
            ok, _ = ukf_update(x, P, np.ascontiguousarray(R), y, POSITION, ut, True, X, wk)
            assert ok
            if fast and not (i == 1 and f == PROBE):  # the fallback lane uses libm
                np.testing.assert_allclose(after.xf[0, i, f], x, rtol=1e-12, atol=1e-14)
                np.testing.assert_allclose(after.Pf[0, i, f], P, rtol=1e-10, atol=1e-16)
            else:
                np.testing.assert_array_equal(after.xf[0, i, f], x, err_msg=f"x agent {i} filter {f}")
                np.testing.assert_array_equal(after.Pf[0, i, f], P, err_msg=f"P agent {i} filter {f}")
    assert n_fallback == 1


def test_fast_trig_changes_only_the_last_bits() -> None:
    cfg = get_scenario("default/uncertain-dynamics", plant__horizon=10.0)
    a = simulate(cfg, "rukf", seed=0)
    try:
        sim.FAST_TRIG = False
        b = simulate(cfg, "rukf", seed=0)
    finally:
        sim.FAST_TRIG = True
    np.testing.assert_array_equal(a.cells, b.cells)
    np.testing.assert_array_equal(a.probe_cells, b.probe_cells)
    assert np.abs(a.x_hat - b.x_hat).max() < 1e-10
    assert np.abs(a.x - b.x).max() < 1e-10


# --------------------------------------------------------------------------------------------
# the kernel against an independent numpy + FilterPy closed loop
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("filters", [(2,), (0, 1, 2)])
def test_kernel_matches_filterpy_reference_loop(filters: tuple[int, ...]) -> None:
    pytest.importorskip("filterpy")
    from benchmarks.reference_loop import reference_run

    cfg = get_scenario("default/uncertain-dynamics")
    A, T = cfg.n_agents, cfg.tuning.period
    n_per = 20  # 2 s
    streams = [make_streams(3)]
    state0 = sim.init(cfg, streams)
    Qo, Ro = G.cell_matrices(cfg.grid, np.broadcast_to(np.array([2, 1]), (1, A, 2)))
    Qp, Rp = G.cell_matrices(cfg.grid, np.broadcast_to(np.array([1, 2]), (1, A, 2)))
    choice = sim.FilterChoice(Qo, Ro, Qp, Rp)
    three = len(filters) == 3
    s = state0
    outs = []
    for _ in range(n_per):
        s, o = sim.step(s, choice, streams, cfg, run_nominal=three, run_probe=three, record=True)
        outs.append(o)
    x = np.concatenate([o.x[0] for o in outs])
    xh = np.concatenate([o.x_hat[0] for o in outs])
    u = np.concatenate([o.u[0] for o in outs])
    # the same draws: a generator's bulk draw equals its successive per-period draws
    draw = make_streams(3)
    wz = draw.process.standard_normal((n_per * T, A, 4))
    vz = draw.measurement.standard_normal((n_per * T, A, 2))
    cp = sim.core_params(cfg)
    Qs = {0: np.broadcast_to(cp.Qnom, (A, 4, 4)), 1: Qp[0], 2: Qo[0]}
    Rs = {0: np.broadcast_to(cp.Rnom, (A, 2, 2)), 1: Rp[0], 2: Ro[0]}
    ref = reference_run(
        cfg,
        state0,
        np.stack([Qs[f] for f in filters]),
        np.stack([Rs[f] for f in filters]),
        wz,
        vz,
        n_per * T,
        filters,
    )
    assert np.abs(x - ref.x).max() < 1e-10
    assert np.abs(xh - ref.x_hat).max() < 1e-10
    assert np.abs(u - ref.u).max() < 1e-8
    energy = np.stack([o.energy[0] for o in outs])  # (P, A, 3)
    ref_energy = (ref.nu**2).sum(-1).reshape(n_per, T, A, len(filters)).sum(1)
    for j, f in enumerate(filters):
        np.testing.assert_allclose(energy[..., f], ref_energy[..., j], rtol=1e-8)
    # the loop did something: the estimates moved to the plant
    assert np.abs(xh[-1] - x[-1]).max() < np.abs(state0.xf[0, :, 2] - state0.x[0]).max()


# --------------------------------------------------------------------------------------------
# the compiled episode == the stepwise simulate loop
# --------------------------------------------------------------------------------------------

EPISODE_ARRAYS = [
    "t",
    "x",
    "x_hat",
    "u",
    "cells",
    "probe_cells",
    "rewards",
    "nis",
    "nees",
    "rmse",
    "aem",
    "rem",
]


@pytest.mark.parametrize(
    ("scenario", "estimator", "overrides"),
    [
        ("default/uncertain-dynamics", "rukf", {}),
        ("default/uncertain-dynamics", "rukf", {"tuning__probe": "same"}),
        # the random-neighbour probe: its move depends on the cell, picked inside the episode
        ("default/uncertain-dynamics", "rukf", {"tuning__probe": "random-neighbour"}),
        (
            "default/sensor-degradation",
            "rukf",
            {"tuning__probe": "random-neighbour", "grid__init_cell": (0, 0)},
        ),
        ("paper/uncertain-dynamics", "rukf", {}),  # literal wiring, epsilon-greedy
        ("default/uncertain-dynamics", "fixed:2,1", {}),
        ("default/uncertain-dynamics", "aukf", {}),
        ("default/uncertain-dynamics", "sage-husa", {"measurement__dropout_prob": 0.1}),
        ("default/uncertain-dynamics+range-bearing", "vb-akf", {}),
        ("default/uncertain-dynamics", "oracle", {"randomization__enabled": True}),
        (
            "default/comm-delay",
            "rukf",
            {
                "measurement__dropout_prob": 0.1,
                "fault__link_dropout_prob": 0.1,
                "filter__consensus_gain": 0.01,
            },
        ),
        ("default/uncertain-dynamics+range-bearing", "rukf", {}),
        # noise events, early enough for a 4 s episode (and randomised strengths)
        (
            "default/sensor-degradation",
            "rukf",
            {
                "events__event_earliest": 0.5,
                "events__degradation_duration": (0.5, 1.5),
                "randomization__enabled": True,
            },
        ),
        (
            "default/measurement-outliers+range-bearing",
            "fixed:1,1",
            {"events__event_earliest": 0.5, "events__outlier_duration": (1.0, 2.0)},
        ),
        (
            "default/process-bursts",
            "aukf",
            {"events__event_earliest": 0.5, "events__burst_duration": (0.5, 1.0)},
        ),
    ],
)
def test_compiled_episode_equals_stepwise_loop(
    scenario: str, estimator: str, overrides: dict, libm_trig
) -> None:
    cfg = get_scenario(scenario, plant__horizon=4.0, **overrides)
    a = simulate(cfg, estimator, seed=7)
    b = simulate_stepwise(cfg, estimator, seed=7)
    for name in EPISODE_ARRAYS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name, strict=True)
    if b.q_table is not None:
        np.testing.assert_array_equal(a.q_table, b.q_table)
    assert a.diverged == b.diverged
    assert a.t_div == b.t_div or (math.isnan(a.t_div) and math.isnan(b.t_div))
    np.testing.assert_array_equal(a.extra["resets"], b.extra["resets"])


def test_compiled_episode_stops_at_divergence(libm_trig) -> None:
    cfg = get_scenario("default/uncertain-dynamics")
    a = simulate(cfg, "nominal", seed=0)
    b = simulate_stepwise(cfg, "nominal", seed=0)
    assert a.diverged and b.diverged and a.t_div == b.t_div
    assert len(a.t) == len(b.t) == round(a.t_div / cfg.plant.dt)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.nees, b.nees)


# --------------------------------------------------------------------------------------------
# the learner's compiled rules against numpy oracles
# --------------------------------------------------------------------------------------------


def _np_greedy_stay(row: np.ndarray) -> int:
    is_best = row >= row.max()
    return QL.STAY if is_best[QL.STAY] else int(np.argmax(is_best))


def _np_q_update(
    table: np.ndarray, c: np.ndarray, m: int, r: float, alpha: float, gamma: float
) -> np.ndarray:
    C, D = table.shape[:2]
    n = G.apply_move(c, np.array(m), (C, D))
    out = table.copy()
    q = table[c[0], c[1], m]
    out[c[0], c[1], m] = q + alpha * (r + gamma * table[n[0], n[1]].max() - q)
    return out


def test_learner_rules_equal_numpy_oracles() -> None:
    rng = np.random.default_rng(11)
    C, D = 4, 4
    for _ in range(300):
        table = rng.integers(-2, 3, size=(C, D, 5)).astype(float)  # many ties
        c = rng.integers(0, [C, D])
        row = table[c[0], c[1]]
        assert QL.greedy_stay(row) == _np_greedy_stay(row)
        noise = rng.random(5)
        want = int(np.argmax(np.where(row >= row.max(), noise, -1.0)))
        assert QL.greedy_noise(row, noise) == want
        m = int(rng.integers(0, 5))
        assert G.move_cell(int(c[0]), int(c[1]), m, C, D) == tuple(G.apply_move(c, np.array(m), (C, D)))
        r = float(rng.standard_normal())
        got = table.copy()
        QL.q_update_row(got, int(c[0]), int(c[1]), m, r, 0.2, 0.9)
        np.testing.assert_array_equal(got, _np_q_update(table, c, m, r, 0.2, 0.9))


def test_learner_array_api_runs_the_rules_per_learner() -> None:
    """greedy / q_update over (B, A) learners: each learner's result is the one-learner rule's,
    and greedy with an rng draws one random((..., 5)) block, as Algorithm 2's numpy form did."""
    rng = np.random.default_rng(5)
    B, A, C, D = 3, 6, 4, 4
    tables = rng.integers(-2, 3, size=(B, A, C, D, 5)).astype(float)
    cells = rng.integers(0, [C, D], size=(B, A, 2))
    moves = rng.integers(0, 5, size=(B, A))
    reward = rng.standard_normal((B, A))
    rows = tables[np.arange(B)[:, None], np.arange(A)[None], cells[..., 0], cells[..., 1]]
    np.testing.assert_array_equal(
        QL.greedy(tables, cells), np.vectorize(_np_greedy_stay, signature="(n)->()")(rows)
    )
    g1, g2 = np.random.default_rng(9), np.random.default_rng(9)
    noise = g2.random(rows.shape)
    want = np.argmax(np.where(rows >= rows.max(-1, keepdims=True), noise, -1.0), axis=-1)
    np.testing.assert_array_equal(QL.greedy(tables, cells, g1), want)
    assert g1.random() == g2.random()  # the same draws consumed
    new = QL.q_update(tables, cells, moves, reward, 0.3, 0.8)
    for b in range(B):
        for a in range(A):
            np.testing.assert_array_equal(
                new[b, a],
                _np_q_update(tables[b, a], cells[b, a], int(moves[b, a]), float(reward[b, a]), 0.3, 0.8),
            )
    assert not np.shares_memory(new, tables)


def test_evolve_copies_every_evolving_field() -> None:
    cfg = get_scenario("default/uncertain-dynamics")
    s = sim.init(cfg, [make_streams(0)])
    e = s.evolve()
    assert type(e) is sim.SimState and set(EPISODE_CONSTANTS) < set(s._fields)
    for name in s._fields:
        a, b = getattr(s, name), getattr(e, name)
        np.testing.assert_array_equal(a, b)
        assert np.shares_memory(a, b) == (name in EPISODE_CONSTANTS), name
