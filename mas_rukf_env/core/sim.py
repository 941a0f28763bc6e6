"""The closed loop as a pure function: ``init(cfg, streams) -> SimState`` and
``step(state, choice, streams, cfg) -> (SimState, PeriodOutput)``.

One ``step`` advances every scenario of the batch by one decision period (T plant steps) in a
single call of the fused kernel (:func:`mas_rukf_env.core.kernel.run_period`). Every front end
(the PettingZoo and Gymnasium environments, the vector env and the benchmarks) calls this
function; none re-implements the loop. ``simulate``'s built-in estimators call the same kernel
from one compiled episode loop (:mod:`mas_rukf_env.core.episode`), tested equal to a loop of
``step`` calls.

Shapes: B scenarios, A agents, T steps per period. Filters are indexed NOM = 0 (nominal UKF),
PROBE = 1 (grid UKF), OUT = 2 (output filter, feeds the controller).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ..config import ScenarioConfig, as_array
from ..modes import ADAPTIVE_FILTERS, FAULT_MODES, FILTER_MODELS, MULTIPLE_MODEL, SENSORS, adaptive_settings
from . import kernel as K
from ._jit import DirectCall, c64, njit
from .bank import bank_models
from .grid import cell_matrices
from .layout import (
    ADAPT_NONE,
    ST_OK,
    ST_PAUSED,
    AdaptParams,
    Draws,
    FilterCov,
    KernelOptions,
    KernelParams,
    PeriodBuffers,
    PeriodStats,
    SimState,
)
from .rng import NoiseStreams
from .threads import num_threads, run_chunks
from .ukf import copy_filter, measure_noisy, ut_weights

__all__ = [
    "ADAPT_MODES",
    "CoreParams",
    "FilterChoice",
    "PeriodOutput",
    "SimState",
    "adaptive_start",
    "core_params",
    "init",
    "step",
    "sync_filter",
]

# The kernel's RK4 uses the branch-free fast_sin/fast_cos (vectorised; within 1 ulp of libm).
# False switches to libm, which makes the kernel bit-identical to a loop over the scalar helpers.
FAST_TRIG = True

_MEAS = SENSORS.codes()
_FMODEL = FILTER_MODELS.codes()
# the output filter's adaptive modes by estimator name (simulate's built-in adaptive estimators)
ADAPT_MODES = {**ADAPTIVE_FILTERS.codes(), **MULTIPLE_MODEL.codes()}
_ADAPT_AUKF = ADAPTIVE_FILTERS.code("aukf")
_FAULT = FAULT_MODES.codes()


@dataclass(frozen=True)
class CoreParams:
    """Arrays derived once from a :class:`ScenarioConfig` for the kernel."""

    h1: np.ndarray
    h2: np.ndarray
    gains: np.ndarray
    switch: np.ndarray
    adj: np.ndarray
    bl: np.ndarray
    fprof: np.ndarray
    K1: np.ndarray
    K2: np.ndarray
    Wm: np.ndarray
    Wc: np.ndarray
    csig: float
    Qnom: np.ndarray
    Rnom: np.ndarray
    n_hist: int
    kernel_args: KernelParams | None = None
    """run_period's :class:`~mas_rukf_env.core.layout.KernelParams`: everything the config fixes."""
    adapt_args: AdaptParams | None = None
    """run_period's :class:`~mas_rukf_env.core.layout.AdaptParams`: the output filters' settings."""


_PARAMS: dict[int, tuple[ScenarioConfig, CoreParams]] = {}


def core_params(cfg: ScenarioConfig) -> CoreParams:
    """The kernel arrays of ``cfg``, cached by identity (hashing a whole config costs ~10 us)."""
    hit = _PARAMS.get(id(cfg))
    if hit is not None and hit[0] is cfg:
        return hit[1]
    out = _core_params(cfg)
    if len(_PARAMS) > 256:
        _PARAMS.clear()
    _PARAMS[id(cfg)] = (cfg, out)
    return out


@lru_cache(maxsize=64)
def _core_params(cfg: ScenarioConfig) -> CoreParams:
    p, f, c = cfg.plant, cfg.fault, cfg.controller
    if f.mode == "delay":
        prof = as_array(f.delay)
    elif f.mode in ("uncertainty", "phase"):
        prof = as_array(f.uncertainty if f.mode == "uncertainty" else f.delay)
    else:
        prof = np.zeros((cfg.n_agents, 3))
    prof = prof.copy()
    prof[:, 0] *= f.scale
    Wm, Wc, csig = ut_weights(4, cfg.filter.alpha, cfg.filter.beta, cfg.filter.kappa)
    # history long enough for the largest delay any fault scale of the randomisation may give
    fs_hi = max(cfg.randomization.fault_scale_train[1], cfg.randomization.fault_scale_test[1], 1.0)
    max_delay = f.max_delay * (fs_hi if cfg.randomization.enabled else 1.0)
    n_hist = int(math.ceil(max_delay / p.dt)) + 3
    out = CoreParams(
        h1=as_array(p.h1),
        h2=as_array(p.h2),
        gains=as_array(p.f_gains),
        switch=as_array(p.switch_times),
        adj=as_array(cfg.graph.adjacency),
        bl=as_array(cfg.graph.leader_gains),
        fprof=prof,
        K1=as_array(c.K1),
        K2=as_array(c.K2),
        Wm=Wm,
        Wc=Wc,
        csig=float(csig),
        Qnom=as_array(cfg.filter.Q_nominal),
        Rnom=as_array(cfg.filter.R_nominal),
        n_hist=n_hist,
    )
    for fld in dataclasses.fields(out):
        v = getattr(out, fld.name)
        if isinstance(v, np.ndarray):
            v.setflags(write=False)
    c = cfg.controller
    kernel_args = KernelParams(
        p.dt,
        p.n_steps,
        out.h1,
        out.h2,
        out.gains,
        out.switch,
        p.disturbance_amp,
        p.disturbance_freq,
        _FMODEL[p.filter_model],
        p.filter_knows_disturbance,
        p.divergence_bound,
        _MEAS[cfg.measurement.model],
        as_array(cfg.measurement.H),
        cfg.measurement.dropout_prob,
        out.adj,
        out.bl,
        _FAULT[f.mode],
        out.fprof * 1.0,  # a writable copy: the kernel's compiled signature takes one
        f.link_dropout_prob,
        c.nu,
        c.sigma1,
        c.sigma2,
        c.mu,
        out.K1,
        out.K2,
        c.k_robust,
        c.eps,
        c.k_u,
        c.delta,
        c.cnn_order,
        c.cnn_norm,
        c.cnn_clip,
        c.W_min,
        c.W_max,
        c.eps_w,
        c.feedback == "true",
        out.Wm,
        out.Wc,
        out.csig,
        cfg.filter.jitter,
        cfg.filter.redraw_sigma,
        cfg.filter.consensus_gain,
        out.Qnom,
        out.Rnom,
    )
    adapt_args = AdaptParams(
        adaptive_settings(cfg),  # every registered adaptive filter's record (modes.ADAPTIVE_FILTERS)
        cfg.robust.threshold if cfg.robust.update == "huber" else 0.0,
        cfg.robust.iterations,
        *bank_models(cfg)[1:],
        cfg.bank.prob_floor,
    )
    object.__setattr__(out, "kernel_args", kernel_args)
    object.__setattr__(out, "adapt_args", adapt_args)
    return out


@dataclass(frozen=True)
class FilterChoice:
    """Covariances of the probe and output filters for one period.

    Q_out, Q_probe: ``(B, A, 4, 4)``; R_out, R_probe: ``(B, A, 2, 2)``.
    """

    Q_out: np.ndarray
    R_out: np.ndarray
    Q_probe: np.ndarray
    R_probe: np.ndarray


@dataclass(frozen=True)
class PeriodOutput(PeriodStats):
    """What happened in one period. All values are finite (sanitised after divergence).
    The first ten fields (energy to steps) are :class:`~mas_rukf_env.core.layout.PeriodStats`,
    the kernel's :class:`~mas_rukf_env.core.layout.PeriodBuffers` too.

    energy: ``(B, A, 3)`` sum of nu' nu per filter; nis: ``(B, A, 3)`` mean NIS;
    logdet: ``(B, A, 3)`` mean log det S per filter (:attr:`nll` = nis + logdet is the mean
    innovation negative log-likelihood per measurement, without the constant m log 2 pi; all
    three are 0 for an agent that received no measurement);
    n_meas: ``(B, A)`` measurements received; msgs: ``(B, A)`` neighbour messages received;
    postfit: ``(B, A)`` output filter's mean post-fit residual energy eps' eps; hph: ``(B, A)``
    its mean tr(H P+ H') (together a covariance-matching estimate of tr R); rmse: ``(B, A)``
    true position RMSE of the output filter over the period; nees: ``(B, A)`` mean NEES of the
    output filter; steps: ``(B,)`` plant steps actually run; diverged: ``(B,)``; t_div:
    ``(B,)`` (``nan`` while running); t: ``(T,)`` offsets (s) of the end of each step from the
    period start; records (only with ``record=True``, else ``None``): x, x_hat
    ``(B, T, A, 4)``, u ``(B, T, A, 2)``, y ``(B, T, A, 2)`` measurements (rebuilt from the
    same draws) and y_mask ``(B, T, A)`` (False where the measurement dropped out), vscale,
    wscale ``(B, T, A)`` the steps' event multipliers of the measurement and process noise's
    standard deviation (1 outside events; see :class:`~mas_rukf_env.config.EventsConfig`).
    """

    diverged: np.ndarray
    newly_diverged: np.ndarray
    t_div: np.ndarray
    t: np.ndarray
    x: np.ndarray | None = None
    x_hat: np.ndarray | None = None
    u: np.ndarray | None = None
    y: np.ndarray | None = None
    y_mask: np.ndarray | None = None
    vscale: np.ndarray | None = None
    wscale: np.ndarray | None = None

    @property
    def nll(self) -> np.ndarray:
        """``(B, A, 3)`` mean innovation NLL per measurement, log det S + nu' S^-1 nu."""
        return self.nis + self.logdet

    def rows(self, index: np.ndarray) -> PeriodOutput:
        """The scenarios ``index`` (``t`` is per step and stays whole)."""
        idx = np.asarray(index)
        return PeriodOutput(
            **{
                f.name: v if f.name == "t" or v is None else v[idx]
                for f in dataclasses.fields(self)
                for v in (getattr(self, f.name),)
            }
        )


def _chol(M: np.ndarray) -> np.ndarray:
    """Lower Cholesky factor of a PSD batch, tolerating exact zeros (noise-free components).

    A singular PSD matrix with correlated components gets a growing relative diagonal jitter
    (1e-15 ... 1e-9 of its largest diagonal entry) before giving up.
    """
    eye = np.eye(M.shape[-1])
    try:
        return np.linalg.cholesky(M + 1e-300 * eye)
    except np.linalg.LinAlgError:
        scale = np.max(np.abs(np.diagonal(M, axis1=-2, axis2=-1)), axis=-1)[..., None, None]
        for rel in (1e-15, 1e-13, 1e-11, 1e-9):
            try:
                return np.linalg.cholesky(M + rel * scale * eye)
            except np.linalg.LinAlgError:
                continue
        raise


def _episode_noise(
    cfg: ScenarioConfig, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, float, float]:
    Q = as_array(cfg.plant.Q_true)
    R = as_array(cfg.measurement.R_true)
    fs = 1.0
    ds = 1.0
    rc = cfg.randomization
    if rc.enabled:
        (r_lo, r_hi), (q_lo, q_hi), (f_lo, f_hi) = rc.ranges()
        lr = rng.uniform(r_lo, r_hi)
        lq = rng.uniform(q_lo, q_hi)
        fs = float(rng.uniform(f_lo, f_hi))
        R = 10.0**lr * R / R[0, 0]
        Q = Q.copy()
        if Q[2, 2] > 0:
            # Q <- D Q D with D = diag(1, 1, sqrt(c), sqrt(c)): the velocity block scales by c, the
            # position-velocity block by sqrt(c), so Q stays positive semi-definite
            c = 10.0**lq / Q[2, 2]
            d = np.array([1.0, 1.0, np.sqrt(c), np.sqrt(c)])
            Q = Q * d[:, None] * d[None, :]
        else:
            Q[2:, 2:] = 10.0**lq * np.eye(2)
        d_lo, d_hi = rc.dynamics_range()
        # drawn last, and only when the range is not a point, so that the other draws (and every
        # training episode) are those of a config without the dynamics scale
        if d_hi > d_lo:
            ds = float(rng.uniform(d_lo, d_hi))
        else:
            ds = float(d_lo)
    return Q, R, fs, ds


def _windows(
    rng: np.random.Generator,
    n_windows: int,
    log10_factor: tuple[float, float] | None,
    duration: tuple[float, float],
    per_agent: bool,
    earliest: float,
    horizon: float,
    dt: float,
    out: np.ndarray,
) -> None:
    """Raise ``out`` ``(N, A)`` inside ``n_windows`` windows per agent (or shared): to
    ``sqrt(factor)`` (a std multiplier; each window its own log-uniform factor) or, with
    ``log10_factor=None``, to 1 (a window mask). Each window draws its factor, then its uniform
    duration, then its uniform start in ``[earliest, horizon - duration]``."""
    N, A = out.shape
    for a in range(A if per_agent else 1):
        for _ in range(n_windows):
            f = 10.0 ** rng.uniform(*log10_factor) if log10_factor is not None else 1.0
            d = rng.uniform(*duration)
            t0 = rng.uniform(earliest, max(earliest, horizon - d))
            k0 = min(N, int(round(t0 / dt)))
            k1 = min(N, k0 + max(1, int(round(d / dt))))
            cols = slice(a, a + 1) if per_agent else slice(None)
            np.maximum(out[k0:k1, cols], math.sqrt(f), out=out[k0:k1, cols])


def episode_times(cfg: ScenarioConfig, rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """This episode's ``(switch (3,), time_shift)`` under ``randomization.random_times``: the
    first Table-1 switch uniform in ``switch_first``, each later one ``switch_gap`` after the one
    before, and the shift of the time-periodic inputs uniform in ``time_shift`` (all seconds),
    drawn from the ``timing`` stream only."""
    rc = cfg.randomization
    t1 = rng.uniform(*rc.switch_first)
    t2 = t1 + rng.uniform(*rc.switch_gap)
    t3 = t2 + rng.uniform(*rc.switch_gap)
    return np.array([t1, t2, t3]), float(rng.uniform(*rc.time_shift))


def _episode_events(cfg: ScenarioConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """This episode's ``(vscale, wscale)``: ``(N, A)`` multipliers of the measurement and process
    noise's standard deviation (``(1, 1)`` ones for a config without such events), drawn from the
    ``events`` stream only: first the randomised event strengths, then the degradation windows,
    the outliers (their windows, then one uniform or chi-square draw per step and agent) and the
    bursts (each only when the event is on)."""
    ev = cfg.events
    N, A = cfg.plant.n_steps, cfg.n_agents
    lg_deg = (math.log10(ev.degradation_factor[0]), math.log10(ev.degradation_factor[1]))
    lg_burst = (math.log10(ev.burst_factor[0]), math.log10(ev.burst_factor[1]))
    p_out, dof = ev.outlier_prob, ev.outlier_dof
    rc = cfg.randomization
    if rc.enabled:
        rr = rc.event_ranges()
        if ev.degradation_windows > 0:
            lg_deg = rr["log10_degradation"]
        if ev.burst_windows > 0:
            lg_burst = rr["log10_burst"]
        if ev.outliers == "contaminated":
            p_out = float(rng.uniform(*rr["outlier_prob"]))
        elif ev.outliers == "student-t":
            dof = float(rng.uniform(*rr["outlier_dof"]))
    win = (ev.event_earliest, cfg.plant.horizon, cfg.plant.dt)
    vscale = np.ones((N, A) if ev.measurement_events else (1, 1))
    if ev.degradation_windows > 0:
        _windows(
            rng,
            ev.degradation_windows,
            lg_deg,
            ev.degradation_duration,
            ev.degradation_per_agent,
            *win,
            vscale,
        )
    if ev.outliers != "none":
        where = np.ones((N, A), dtype=bool)
        if ev.outlier_windows > 0:
            inside = np.zeros((N, A))
            _windows(rng, ev.outlier_windows, None, ev.outlier_duration, ev.outlier_per_agent, *win, inside)
            where = inside > 0.0
        if ev.outliers == "contaminated":
            hit = (rng.random((N, A)) < p_out) & where
            vscale *= np.where(hit, ev.outlier_sigma, 1.0)
        else:
            # a Student-t is a Gaussian scale mixture: v / sqrt(chi2_dof / dof)
            vscale *= np.where(where, np.sqrt(dof / rng.chisquare(dof, (N, A))), 1.0)
    wscale = np.ones((N, A) if ev.process_events else (1, 1))
    if ev.burst_windows > 0:
        _windows(rng, ev.burst_windows, lg_burst, ev.burst_duration, ev.burst_per_agent, *win, wscale)
    return vscale, wscale


def adaptive_start(cfg: ScenarioConfig, adapt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The adaptive output filters' starting ``Qa (B, A, 4, 4)``, ``Ra (B, A, 2, 2)`` for the
    modes ``adapt (B,)``: the nominal covariances, or the grid cell ``start_cell`` of the mode's
    config section (:data:`~mas_rukf_env.modes.ADAPTIVE_FILTERS`' ``config``)."""
    cp = core_params(cfg)
    B, A = len(adapt), cfg.n_agents
    Qa = np.broadcast_to(cp.Qnom, (B, A, 4, 4)).copy()
    Ra = np.broadcast_to(cp.Rnom, (B, A, 2, 2)).copy()
    for m in ADAPTIVE_FILTERS:
        cell = getattr(cfg, m.config).start_cell
        rows = adapt == m.code
        if cell is not None and rows.any():
            Qc, Rc = cell_matrices(cfg.grid, np.array(cell))
            Qa[rows] = Qc
            Ra[rows] = Rc
    return Qa, Ra


def init(
    cfg: ScenarioConfig,
    streams: Sequence[NoiseStreams],
    aukf: bool | Sequence[bool] = False,
    adapt: int | Sequence[int] | None = None,
) -> SimState:
    """A fresh batch of ``len(streams)`` episodes at t = 0.

    Each scenario draws its episode noise levels (domain randomisation) from ``streams[b].domain``,
    its noise events (``cfg.events``) from ``streams[b].events`` and its initial estimation error
    from ``streams[b].init``. The output filter's adaptive mode per scenario is ``adapt``
    (the codes of :data:`ADAPT_MODES`, or their estimator names), else the AUKF's where
    ``aukf`` is true and ``ADAPT_NONE`` elsewhere.
    """
    B = len(streams)
    A = cfg.n_agents
    cp = core_params(cfg)
    nb = cfg.controller.n_basis
    x0 = np.broadcast_to(as_array(cfg.plant.x_init), (B, A, 4)).copy()
    P0 = as_array(cfg.filter.P0)
    L0 = np.linalg.cholesky(P0)
    Qt = np.empty((B, 4, 4))
    Rt = np.empty((B, 2, 2))
    fs = np.empty(B)
    ds = np.empty(B)
    xh = np.empty((B, A, 4))
    ev_v, ev_w = cfg.events.measurement_events, cfg.events.process_events
    vs = np.ones((B, cfg.plant.n_steps, A) if ev_v else (B, 1, 1))
    ws = np.ones((B, cfg.plant.n_steps, A) if ev_w else (B, 1, 1))
    sw = np.broadcast_to(as_array(cfg.plant.switch_times), (B, 3)).copy()
    tsh = np.zeros(B)
    for b, st in enumerate(streams):
        Qt[b], Rt[b], fs[b], ds[b] = _episode_noise(cfg, st.domain)
        if cfg.randomization.enabled and cfg.randomization.random_times:
            sw[b], tsh[b] = episode_times(cfg, st.timing)
        if ev_v or ev_w:
            vs[b], ws[b] = _episode_events(cfg, st.events)
        if cfg.filter.init_error == "sampled":
            xh[b] = x0[b] + st.init.standard_normal((A, 4)) @ L0.T
        else:
            xh[b] = x0[b]
    xf = np.repeat(xh[:, :, None, :], 3, axis=2)
    Pf = np.broadcast_to(P0, (B, A, 3, 4, 4)).copy()
    hist = np.repeat(xh[:, None, :, :], cp.n_hist, axis=1)
    if cfg.fault.link_dropout_prob > 0:
        recv = np.repeat(xh[:, None, :, :], A, axis=1)  # recv[b, i, j] = x_hat_j
    else:  # nothing to carry: every step reads every neighbour afresh
        recv = np.zeros((B, 0, 0, 4))
    if adapt is None:
        mode = np.where(np.broadcast_to(np.asarray(aukf, dtype=bool), (B,)), _ADAPT_AUKF, ADAPT_NONE)
    else:
        items = [adapt] if isinstance(adapt, str | int) else list(adapt)
        unknown = [a for a in items if isinstance(a, str) and a not in ADAPT_MODES]
        if unknown:
            raise ValueError(f"adapt={unknown[0]!r}: not an adaptive filter; one of {sorted(ADAPT_MODES)}")
        codes = [ADAPT_MODES[a] if isinstance(a, str) else int(a) for a in items]
        mode = np.broadcast_to(np.asarray(codes, dtype=np.int64), (B,))
        if not np.isin(mode, (ADAPT_NONE, *ADAPT_MODES.values())).all():
            raise ValueError(f"adapt={adapt!r}: must be ADAPT_* codes or names of {sorted(ADAPT_MODES)}")
    adapt_arr = np.array(mode, dtype=np.int64)  # a writable copy: the kernel has one signature
    Qa, Ra = adaptive_start(cfg, adapt_arr)
    # the multiple-model filter's bank (none in a batch without IMM / MMAE): uniform prior
    M = len(bank_models(cfg)[0]) if np.isin(adapt_arr, tuple(MULTIPLE_MODEL.codes().values())).any() else 0
    # VB's inverse-Gamma prior: alpha_0, beta_0 = alpha_0 diag(R_0)
    vb = cfg.vb
    ig = np.empty((B, A, 2, 2))
    ig[:, :, 0, :] = vb.alpha0
    ig[:, :, 1, :] = vb.alpha0 * np.diagonal(Ra, axis1=2, axis2=3)
    return SimState(
        k=np.zeros(B, dtype=np.int64),
        x=x0,
        W=np.zeros((B, A, 2, nb)),
        xf=xf,
        Pf=Pf,
        hist=hist,
        recv=recv,
        Qa=Qa,
        Ra=Ra,
        win=np.zeros((B, A, cfg.aukf.window, 8)),
        wcount=np.zeros((B, A)),
        fade=np.ones((B, A)),
        ig=ig,
        adapt=adapt_arr,
        status=np.zeros(B, dtype=np.int64),
        t_div=np.full(B, np.nan),
        resets=np.zeros((B, A, 3), dtype=np.int64),
        bank_x=np.repeat(xh[:, :, None, :], M, axis=2),
        bank_P=np.broadcast_to(P0, (B, A, M, 4, 4)).copy(),
        bank_mu=np.full((B, A, M), 1.0 / max(M, 1)),
        Q_true=Qt,
        R_true=Rt,
        LQ=_chol(Qt),
        LR=_chol(Rt),
        fault_scale=fs,
        dynamics_scale=ds,
        vscale=vs,
        wscale=ws,
        switch=sw,
        time_shift=tsh,
    )


def _draw(cfg: ScenarioConfig, streams: Sequence[NoiseStreams], T: int, A: int):
    B = len(streams)
    wz = np.empty((B, T, A, 4))
    vz = np.empty((B, T, A, 2))
    pm = cfg.measurement.dropout_prob
    pl = cfg.fault.link_dropout_prob
    mu = np.ones((B, T, A)) if pm > 0 else np.ones((B, 1, 1))
    lu = np.ones((B, T, A, A)) if pl > 0 else np.ones((B, 1, 1, 1))
    for b, st in enumerate(streams):
        st.process.standard_normal(out=wz[b])
        st.measurement.standard_normal(out=vz[b])
        if pm > 0:
            st.meas_dropout.random(out=mu[b])
        if pl > 0:
            st.link_dropout.random(out=lu[b])
    return wz, vz, mu, lu


def step(
    state: SimState,
    choice: FilterChoice,
    streams: Sequence[NoiseStreams],
    cfg: ScenarioConfig,
    run_nominal: bool = True,
    run_probe: bool = True,
    record: bool = False,
    draws: Draws | None = None,
    inplace: bool = False,
    active: np.ndarray | None = None,
) -> tuple[SimState, PeriodOutput]:
    """Advance every scenario by one decision period (``cfg.tuning.period`` plant steps).

    Scenarios that already diverged are left as they are. ``run_nominal``/``run_probe`` skip the
    side filters when a caller does not need them (a fixed-cell or AUKF run). ``draws``: the
    period's draws, made by the caller from ``streams`` (the env's
    :class:`~mas_rukf_env.core.drawahead.DrawAhead`); by default ``step`` draws them itself.
    ``inplace``: advance ``state`` itself instead of a copy (for a caller that holds the only
    reference to it, as the env does; it saves the copy of the batch's state per period).
    ``active``: ``(B,)`` bool, step only these scenarios; the others are left as they are (the
    kernel skips them as it skips diverged ones: their rows of ``choice`` and ``draws`` are not
    read, their rows of the output are zeros), so a caller stepping part of a batch needs no
    copy of the rest.
    """
    B, A = state.x.shape[:2]
    if len(streams) != B:
        raise ValueError(f"streams: need one NoiseStreams per scenario ({B}), got {len(streams)}")
    for name in ("Q_out", "Q_probe"):
        if getattr(choice, name).shape != (B, A, 4, 4):
            raise ValueError(
                f"choice.{name}: expected shape {(B, A, 4, 4)}, got {getattr(choice, name).shape}"
            )
    for name in ("R_out", "R_probe"):
        if getattr(choice, name).shape != (B, A, 2, 2):
            raise ValueError(
                f"choice.{name}: expected shape {(B, A, 2, 2)}, got {getattr(choice, name).shape}"
            )
    T = cfg.tuning.period
    cp = core_params(cfg)
    was = state.status != ST_OK
    s = state if inplace else state.evolve()
    paused = None
    if active is not None:
        paused = np.flatnonzero(~np.asarray(active, dtype=bool))
        held = s.status[paused].copy()
        s.status[paused] |= ST_PAUSED
    if draws is None:
        wz, vz, mu, lu = _draw(cfg, streams, T, A)
    else:
        wz, vz, mu, lu = draws
        if wz.shape != (B, T, A, 4) or vz.shape != (B, T, A, 2):
            raise ValueError(
                f"draws: expected wz {(B, T, A, 4)}, vz {(B, T, A, 2)}, got {wz.shape}, {vz.shape}"
            )
    # outputs: the kernel zeroes, fills and normalises them (sanitised: see PeriodOutput)
    energy = np.empty((B, A, 3))
    nis = np.empty((B, A, 3))
    logdet = np.empty((B, A, 3))
    n_meas, msgs, postfit, hph, rmse, nees = np.empty((6, B, A))
    steps = np.empty(B, dtype=np.int64)
    rshape = (B, T, A) if record else (B, 1, 1)
    rec_x = np.zeros(rshape + (4,))
    rec_xh = np.zeros(rshape + (4,))
    rec_u = np.zeros(rshape + (2,))
    assert cp.kernel_args is not None
    args = (
        T,
        cp.kernel_args,
        cp.adapt_args,
        FilterCov(c64(choice.Q_probe), c64(choice.Q_out), c64(choice.R_probe), c64(choice.R_out)),
        Draws(wz, vz, mu, lu),
        s,
        PeriodBuffers(
            energy, nis, logdet, n_meas, msgs, postfit, hph, rmse, nees, steps, rec_x, rec_xh, rec_u
        ),
        KernelOptions(run_nominal, run_probe, record, FAST_TRIG),
    )
    threads = thread_count(B)
    if threads > 1 and RUN_PERIOD.ready:  # chunks of scenarios on threads (the same bits)
        run_chunks(lambda b0, b1: RUN_PERIOD(*args, b0, b1), B, threads, CHUNKS_PER_THREAD)
    else:  # (the first call compiles or loads the kernel on this thread)
        RUN_PERIOD(*args, 0, B)
    if paused is not None:
        s.status[paused] = held
    div = s.status != ST_OK
    ev = _period_events(state, T) if record else {}
    out = PeriodOutput(
        energy=energy,
        nis=nis,
        logdet=logdet,
        n_meas=n_meas,
        msgs=msgs,
        postfit=postfit,
        hph=hph,
        rmse=rmse,
        nees=nees,
        steps=steps,
        diverged=div,
        newly_diverged=div & ~was,
        t_div=s.t_div.copy(),
        t=(np.arange(T) + 1) * cfg.plant.dt,
        x=rec_x if record else None,
        x_hat=rec_xh if record else None,
        u=rec_u if record else None,
        **(_measurements(cfg, s, rec_x, vz, mu, ev["vscale"]) if record else {}),
        **ev,
    )
    return s, out


def _period_events(state: SimState, T: int) -> dict[str, np.ndarray]:
    """The period's event multipliers ``(B, T, A)`` from the episode's, starting at each
    scenario's step ``state.k`` (steps past the horizon repeat its last step)."""
    B, A = state.x.shape[:2]
    out = {}
    for name in ("vscale", "wscale"):
        full = getattr(state, name)
        if full.shape[1] == 1:
            out[name] = np.ones((B, T, A))
        else:
            idx = np.minimum(state.k[:, None] + np.arange(T)[None, :], full.shape[1] - 1)
            out[name] = full[np.arange(B)[:, None], idx]
    return out


def _measurements(
    cfg: ScenarioConfig, s: SimState, x: np.ndarray, vz: np.ndarray, mu: np.ndarray, vscale: np.ndarray
) -> dict:
    """The period's measurements y ``(B, T, A, 2)`` and their mask, from the recorded states and
    the same noise draws the kernel used: :func:`~.ukf.measure_noisy`, the kernel's own
    measurement, step by step (the same bits)."""
    B, T, A = x.shape[:3]
    y = np.empty((B, T, A, 2))
    _measure_all(
        c64(x),
        _MEAS[cfg.measurement.model],
        c64(as_array(cfg.measurement.H)),
        c64(s.LR),
        c64(vz[:, :T]),
        c64(np.broadcast_to(vscale, (B, T, A))),
        y,
    )
    p = cfg.measurement.dropout_prob
    mask = np.broadcast_to(~(mu < p), y.shape[:3]).copy() if p > 0 else np.ones(y.shape[:3], dtype=bool)
    return {"y": y, "y_mask": mask}


@njit(cache=True)
def _measure_all(x, mtype, H, LR, vz, vscale, y):  # type: ignore[no-untyped-def]
    for b in range(x.shape[0]):
        l00, l10, l11 = LR[b, 0, 0], LR[b, 1, 0], LR[b, 1, 1]
        for t in range(x.shape[1]):
            for i in range(x.shape[2]):
                v0, v1 = vz[b, t, i, 0], vz[b, t, i, 1]
                measure_noisy(x[b, t, i], mtype, H, l00, l10, l11, v0, v1, vscale[b, t, i], y[b, t, i])


RUN_PERIOD = DirectCall(K.run_scenarios)
"""``K.run_scenarios`` (called with the whole batch, ``b0, b1 = 0, B``, or, for a batch of
:data:`PARALLEL_MIN_BATCH` scenarios or more with several threads, with chunks of it on
:func:`~.threads.run_chunks`' threads: the kernel releases the GIL) without numba's per-call
type dispatch (see :class:`~._jit.DirectCall`). Not ``K.run_period``, its one-line wrapper: LLVM
inlines the kernel into each caller, so a wrapper compiles it once more (15 s at a cold start)."""
CHUNKS_PER_THREAD = 1
"""Chunks of a threaded batch per thread (:func:`~.threads.run_chunks`; the draws' refill
too): each chunk is a kernel call whose ~90 arguments are unboxed with the GIL held (~9 us), so
one chunk per thread keeps
the 2-thread step within 1-5 % of the former ``prange`` kernel (B = 16, 64, 256; 4 chunks per
thread cost B = 16 another 10 %); scenarios that diverge early can leave one thread idle."""
PARALLEL_MIN_BATCH = 16
"""The smallest batch that :func:`step` spreads over threads. Smaller batches gain little (16
scenarios: 1.2x on 2 threads) and, in a PPO training of 4 scenarios, the thread pool next to
torch's made ``learn()`` 40 % slower (docs/performance.md, "Threads"); set it to 2 to thread
every batch."""


def thread_count(batch_size: int) -> int:
    """The threads a batch of ``batch_size`` scenarios runs on: numba's thread count from
    :data:`PARALLEL_MIN_BATCH` scenarios up, else 1 (the kernel and the env's refill of draws)."""
    return num_threads() if batch_size >= PARALLEL_MIN_BATCH else 1


def sync_filter(
    state: SimState, dst: int, src: int, inplace: bool = False, rows: np.ndarray | None = None
) -> SimState:
    """A copy of ``state`` with filter ``dst``'s (x, P) set to filter ``src``'s (Algorithm 1
    line 20); ``inplace``: ``state`` itself, changed (for a caller that holds the only
    reference); ``rows``: only these scenarios (indices or a boolean mask)."""
    out = state if inplace else state._replace(xf=state.xf.copy(), Pf=state.Pf.copy())
    if rows is None:
        idx = np.arange(state.batch_size)
    else:
        sel = np.asarray(rows)
        idx = np.flatnonzero(sel) if sel.dtype == bool else sel.astype(np.int64).reshape(-1)
    copy_filter(out.xf, out.Pf, idx, dst, src)
    return out
