"""Whole-episode runs of the built-in estimators: ``simulate(cfg, estimator=..., seed=...)``.

Estimators:
    ``"nominal"``  the output filter uses the nominal (mis-specified) Q and R.
    ``"oracle"``   the output filter uses this episode's true Q and R.
    ``"fixed:i,j"`` the output filter uses grid cell (i, j).
    ``"aukf"``     the output filter is the adaptive UKF (starting from the nominal Q and R).
    ``"sage-husa"`` the output filter is the Sage-Husa adaptive UKF (``cfg.sage_husa``).
    ``"vb-akf"``   the output filter is the variational-Bayes adaptive UKF (``cfg.vb``).
    ``"sage-husa@i,j"``, ``"vb-akf@i,j"``, ``"aukf@i,j"``: the adaptive filter started from grid
                   cell (i, j)'s Q and R (its config's ``start_cell``) instead of the nominal
                   ones; :func:`mas_rukf_env.agents.adaptive_setup.tune_adaptive` picks the cell
                   and the forgetting factor on training seeds.
    ``"huber:i,j"`` the Huber M-estimation UKF (Karlgaard & Schaub 2007) on grid cell (i, j):
                   ``"fixed:i,j"`` with ``cfg.robust.update = "huber"``; that option makes the
                   output filter of every non-adaptive estimator (the RUKF, the tuners) robust.
    ``"imm"``, ``"mmae"``: the output filter is a bank of UKFs, one per grid cell of
                   ``cfg.bank.cells``, combined by innovation likelihoods with (IMM) or without
                   (MMAE) Markov switching; ``extra["model_prob"] (P, A, M)`` holds the model
                   probabilities at the end of each period, ``extra["bank_cells"]`` the cells.
    ``"rukf"``     Algorithm 1 online: nominal UKF, grid UKF and output filter with a tabular
                   Q-learner per agent, wired as ``cfg.tuning.mode`` says (``literal``/``safe``).
    a tuner name   a tuner of the registry (:mod:`mas_rukf_env.tuners`: ``"heuristic"``,
                   ``"random"``, ``"nearest-oracle"``, ``"tabular-q"``, a name given to
                   :func:`mas_rukf_env.register_tuner` or by an entry point), run through the
                   PettingZoo environment in its action mode.
    a policy       any object with ``act(observations, infos) -> actions`` (and optionally
                   ``reset(env)``), run through the PettingZoo environment.

:func:`mas_rukf_env.resolve` reads the name, once (:mod:`mas_rukf_env.resolver` has the rule: a
compiled estimator's name wins, so ``"rukf"`` and ``"fixed:i,j"`` are always the compiled ones).
The built-in estimators run as one compiled call per episode (:mod:`mas_rukf_env.core.episode`),
which is a loop of one :func:`mas_rukf_env.core.sim.step` per decision period without the Python
between periods; the tests keep that loop as an oracle (``tests/core/stepwise.py``) and hold the
two equal bit for bit. A policy runs through
the PettingZoo environment, one ``sim.step`` per period.

:func:`simulate_many` runs the episodes of several seeds on numba's thread count: the compiled
episode releases the GIL, so the episodes run side by side in threads, each the same bits as
``simulate`` alone.
"""

from __future__ import annotations

import time
import warnings
from typing import Any

import numpy as np

from .config import ScenarioConfig, as_array
from .core import episode as EP
from .core import grid as G
from .core import qlearning as QL
from .core import sim
from .core.bank import bank_models
from .core.layout import ADAPT_NONE, Draws, EpisodeResults, KernelOptions, LearnerArgs
from .core.rewards import REWARD_FORMS, reference_filter
from .core.rng import make_streams
from .core.threads import num_threads
from .modes import ESTIMATORS
from .resolver import Resolved, is_registry_tuner, resolve
from .results import SimResult, make_result
from .scenarios import get_scenario
from .tuners import fixed_cell

__all__ = [
    "COMPILED_ESTIMATORS",
    "SimResult",
    "fixed_cell",
    "parse_estimator",
    "runs_as_tuner",
    "simulate",
    "simulate_many",
]

# the estimators simulate() runs as one compiled call per episode (every other name is a tuner)
COMPILED_ESTIMATORS = ESTIMATORS.names


def _deprecated(old: str, new: str) -> None:
    warnings.warn(f"{old} is deprecated; use {new}", DeprecationWarning, stacklevel=3)


def parse_estimator(estimator: str, cfg: ScenarioConfig) -> tuple[str, tuple[int, int] | None]:
    """Deprecated: ``mas_rukf_env.resolve(estimator, cfg)`` (its ``kind`` and ``cell``). A
    compiled estimator's kind and cell, checked against ``cfg``'s grid; any other name is a
    ``ValueError``."""
    _deprecated("parse_estimator(estimator, cfg)", "mas_rukf_env.resolve(estimator, cfg)")
    found = resolve(estimator, cfg)
    if not found.compiled:
        raise ValueError(f"estimator={estimator!r}: a tuner, not a compiled estimator")
    return found.kind, found.cell


def runs_as_tuner(estimator: Any) -> bool:
    """Deprecated: ``not mas_rukf_env.resolve(estimator).compiled``. Whether ``simulate`` runs
    the name as a registry tuner through the env (``False`` for any other name)."""
    _deprecated("runs_as_tuner(estimator)", "not mas_rukf_env.resolve(estimator).compiled")
    return is_registry_tuner(estimator)


def _run_tuner(cfg: ScenarioConfig, found: Resolved, seed: int, q_table: np.ndarray | None) -> SimResult:
    """The registered tuner through the PettingZoo env, in its action mode."""
    from .policy_runner import run_policy

    if q_table is not None:
        raise ValueError(f"q_table: only the compiled 'rukf' takes one, not the tuner {found.name!r}")
    tuner, mode = found.make_tuner("estimator")
    res: SimResult = run_policy(cfg, tuner, seed, action_mode=mode)
    res.estimator = found.name
    return res


def _check_seed(seed: Any) -> None:
    if isinstance(seed, bool | np.bool_) or (isinstance(seed, int | np.integer) and seed < 0):
        raise ValueError(f"seed={seed!r}: must be a non-negative integer")


def _run(
    cfg: ScenarioConfig, found: Resolved, seed: int, record: bool, q_table: np.ndarray | None
) -> SimResult:
    """One episode of the resolved name: compiled, or the registry's tuner through the env."""
    if found.estimator is None:  # not compiled
        return _run_tuner(cfg, found, seed, q_table)
    cfg_k, kind = found.kernel(cfg)  # checks the cell against cfg's grid
    return _simulate_compiled(cfg_k, found.name, kind, found.cell, seed, record, q_table)


def simulate(
    cfg: ScenarioConfig | str,
    estimator: Any = "rukf",
    seed: int = 0,
    record: bool = True,
    q_table: np.ndarray | None = None,
) -> SimResult:
    """Run one whole episode of ``cfg`` with ``estimator`` (see module docstring).

    ``q_table`` (``(A, C, D, 5)``) warm-starts the ``rukf`` learners (learning across episodes).
    The name is read once by :func:`mas_rukf_env.resolve` (checked against ``cfg``'s grid); a
    tuner name runs like ``simulate(cfg, tuner)`` with the registry's tuner in its action mode.

    The built-in estimators run as one compiled call (:func:`mas_rukf_env.core.episode.run_episode`):
    a loop of one :func:`mas_rukf_env.core.sim.step` per period (the tests' oracle) without its
    per-period Python work, with the same draws and the same result, bit for bit.
    """
    _check_seed(seed)
    if isinstance(cfg, str):
        cfg = get_scenario(cfg)
    if not isinstance(estimator, str):
        from .policy_runner import run_policy

        return run_policy(cfg, estimator, seed)
    return _run(cfg, resolve(estimator), seed, record, q_table)


def simulate_many(
    cfg: ScenarioConfig | str,
    estimator: Any = "rukf",
    seeds: Any = (0,),
    record: bool = True,
    q_table: np.ndarray | None = None,
    threads: int | None = None,
) -> list[SimResult]:
    """``[simulate(cfg, estimator, seed=s, record=record, q_table=q_table) for s in seeds]``,
    the episodes spread over ``threads`` threads (default numba's thread count:
    ``NUMBA_NUM_THREADS``, ``numba.set_num_threads``). The compiled episode of a built-in
    estimator releases the GIL, so episodes run side by side; each result is the same bits as
    ``simulate``'s alone (tested), in the order of ``seeds``. A policy object and a tuner name
    run one after the other: they step in Python."""

    if isinstance(cfg, str):
        cfg = get_scenario(cfg)
    seeds = [int(s) for s in seeds]
    n = num_threads() if threads is None else int(threads)
    if n < 1:
        raise ValueError(f"threads={threads!r}: must be >= 1")
    if not isinstance(estimator, str):
        return [simulate(cfg, estimator, seed=s, record=record, q_table=q_table) for s in seeds]
    found = resolve(estimator)  # once for every seed

    def one(seed: int) -> SimResult:
        _check_seed(seed)
        return _run(cfg, found, seed, record, q_table)

    if n == 1 or not found.compiled or len(seeds) < 2:
        return [one(s) for s in seeds]
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=min(n, len(seeds)), thread_name_prefix="mas-rukf-sim") as pool:
        return list(pool.map(one, seeds))


def _start(cfg: ScenarioConfig, kind: str, seed: int, q_table: np.ndarray | None):
    A = cfg.n_agents
    C, D = cfg.grid.shape
    streams = [make_streams(seed)]
    state = sim.init(cfg, streams, adapt=sim.ADAPT_MODES.get(kind, ADAPT_NONE))
    table = np.zeros((A, C, D, 5)) if q_table is None else np.array(q_table, dtype=np.float64)
    if table.shape != (A, C, D, 5):
        raise ValueError(f"q_table: expected shape {(A, C, D, 5)}, got {table.shape}")
    return streams, state, table


def _fixed_matrices(
    cfg: ScenarioConfig, state: sim.SimState, kind: str, cell
) -> tuple[np.ndarray, np.ndarray]:
    """The output filter's (Q, R) of the non-learning estimators, ``(1, A, 4, 4)``, ``(1, A, 2, 2)``."""
    A = cfg.n_agents
    if kind == "fixed":
        return G.cell_matrices(cfg.grid, np.broadcast_to(np.array(cell), (1, A, 2)))
    if kind == "oracle":
        return (
            np.broadcast_to(state.Q_true[:, None], (1, A, 4, 4)),
            np.broadcast_to(state.R_true[:, None], (1, A, 2, 2)),
        )
    return (
        np.broadcast_to(sim.core_params(cfg).Qnom, (1, A, 4, 4)),
        np.broadcast_to(sim.core_params(cfg).Rnom, (1, A, 2, 2)),
    )


def _simulate_compiled(cfg, estimator, kind, cell, seed, record, q_table) -> SimResult:  # type: ignore[no-untyped-def]
    A = cfg.n_agents
    streams, state, table = _start(cfg, kind, seed, q_table)
    st = streams[0]
    P, T = cfg.n_periods, cfg.tuning.period
    tuning = cfg.tuning
    learner = kind == "rukf"
    mode = EP.MODE_FIXED if not learner else (EP.MODE_LITERAL if tuning.mode == "literal" else EP.MODE_SAFE)
    s_out = np.broadcast_to(np.array(cfg.grid.init_cell, dtype=np.int64), (A, 2)).copy()
    if learner:
        fixed_Q, fixed_R = np.zeros((A, 4, 4)), np.zeros((A, 2, 2))
    else:
        Q, R = _fixed_matrices(cfg, state, kind, cell)
        fixed_Q, fixed_R = (
            np.ascontiguousarray(Q[0], dtype=np.float64),
            np.ascontiguousarray(R[0], dtype=np.float64),
        )
    cells = np.full((P, A, 2), -1, dtype=np.int64)
    probe_cells = np.full((P, A, 2), -1, dtype=np.int64)
    rewards = np.zeros((P, A))
    nis = np.zeros((P, A))
    nll = np.zeros((P, A))
    nees = np.zeros((P, A))
    steps = np.zeros(P, dtype=np.int64)
    rshape = (P, 1, T, A) if record else (P, 1, 1, 1)
    # the kernel writes every step it runs; the records are cut to those steps
    rec_x, rec_xh, rec_u = np.empty(rshape + (4,)), np.empty(rshape + (4,)), np.empty(rshape + (2,))
    model_prob = np.zeros((P, A, state.bank_mu.shape[2]))

    t0 = time.perf_counter()
    # every draw of the stepwise loop, stream by stream in its order (a bulk draw of a generator
    # equals its successive draws); sim.step draws (T, A, .) per period
    wz = np.empty((P, 1, T, A, 4))
    st.process.standard_normal(out=wz)
    vz = np.empty((P, 1, T, A, 2))
    st.measurement.standard_normal(out=vz)
    if cfg.measurement.dropout_prob > 0:
        mu = np.empty((P, 1, T, A))
        st.meas_dropout.random(out=mu)
    else:
        mu = np.ones((P, 1, 1, 1))
    if cfg.fault.link_dropout_prob > 0:
        lu = np.empty((P, 1, T, A, A))
        st.link_dropout.random(out=lu)
    else:
        lu = np.ones((P, 1, 1, 1, 1))
    # the safe probe's draws, all periods at once (a generator's bulk draw equals its successive
    # draws): moves (random-move) or the uniforms the random-neighbour probe turns into moves
    neighbour = mode == EP.MODE_SAFE and tuning.probe == "random-neighbour"
    probe_u = st.probe.random((P, A)) if neighbour else np.zeros((1, A))
    if mode == EP.MODE_SAFE and tuning.probe == "random-move":
        probe_moves = st.probe.integers(0, 5, size=(P, A))
    else:
        probe_moves = np.full((P, A), 4, dtype=np.int64)
    if mode == EP.MODE_LITERAL:
        # QL.epsilon_greedy per period: random(A), integers(0, 5, A), then greedy's random((A, 5))
        lit_u, lit_rand, lit_noise = np.empty((P, A)), np.empty((P, A), dtype=np.int64), np.empty((P, A, 5))
        for p in range(P):
            lit_u[p] = st.policy.random(A)
            lit_rand[p] = st.policy.integers(0, QL.N_MOVES, size=A)
            lit_noise[p] = st.policy.random((A, 5))
    else:
        lit_u, lit_rand, lit_noise = np.zeros((1, A)), np.zeros((1, A), dtype=np.int64), np.zeros((1, A, 5))
    cp = sim.core_params(cfg)
    assert cp.kernel_args is not None
    lrn = LearnerArgs(
        mode,
        table,
        s_out,
        as_array(cfg.grid.q_values),
        as_array(cfg.grid.r_values),
        as_array(cfg.grid.Q_shape),
        as_array(cfg.grid.R_shape),
        fixed_Q,
        fixed_R,
        probe_moves,
        neighbour,
        probe_u,
        lit_u,
        lit_rand,
        lit_noise,
        float(tuning.epsilon),
        float(tuning.alpha),
        float(tuning.gamma),
        REWARD_FORMS.index(tuning.reward),
        reference_filter(cfg),
    )
    n_p = EP.run_episode(
        P,
        T,
        lrn,
        cp.kernel_args,
        cp.adapt_args,
        Draws(wz, vz, mu, lu),
        state,
        EpisodeResults(cells, probe_cells, rewards, nis, nll, nees, steps, rec_x, rec_xh, rec_u, model_prob),
        KernelOptions(learner, learner, record, sim.FAST_TRIG),
    )
    wall = time.perf_counter() - t0
    if kind == "fixed":
        cells[:n_p] = cell
    n_done = int(steps[:n_p].sum())
    recs = None
    if record and n_done > 0:
        recs = tuple(r.reshape(P * T, A, -1)[:n_done] for r in (rec_x, rec_xh, rec_u))
    res = make_result(
        cfg, estimator, seed, state, table if learner else None, n_p, n_done, cells, probe_cells,
        rewards, nis, nll, nees, recs, wall,
    )  # fmt: skip
    if model_prob.shape[2] > 0:
        res.extra["model_prob"] = model_prob[:n_p]
        res.extra["bank_cells"] = bank_models(cfg)[0]
    return res
