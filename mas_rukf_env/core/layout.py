"""The kernel contract: constants and the typed records :func:`mas_rukf_env.core.kernel.run_period`
and :func:`mas_rukf_env.core.episode.run_episode` take.

A leaf module (numpy only): every stage module of the core and the Python side
(:mod:`mas_rukf_env.core.sim`, :mod:`mas_rukf_env.simulate`) import the names from here.

The records are ``NamedTuple`` s of arrays and scalars, which numba passes to and builds in
compiled functions (``nopython`` mode) as plain structs; a field is read as ``rec.name``. Their
fields have one type each (the kernel keeps one compiled signature): float64 C-contiguous arrays
unless said otherwise, Python ``float``/``int``/``bool`` scalars.

* :class:`KernelParams`: everything the config fixes (built once per config,
  :func:`mas_rukf_env.core.sim.core_params`; its arrays are read-only but ``fprof``).
* :class:`AdaptParams`: the settings of the output filters: the adaptive ones (AUKF, Sage-Husa,
  VB; one record per filter, declared beside its settings and nested in ``filters`` by the
  registry :data:`mas_rukf_env.modes.ADAPTIVE_FILTERS`), the robust and the multiple-model one.
* :class:`FilterCov`: the period's covariances of the grid UKF and the output filter.
* :class:`Draws`: the period's random draws.
* :class:`SimState`: a batch's state, what evolves (modified in place by the kernel) and the
  per-episode constants (true noise factors, scales, the output filter's adaptive mode:
  ``ADAPT_NONE`` or a registry code); also the Python side's state (``sim.step``).
* :class:`PeriodBuffers`: the period's outputs, filled in place: the fields of
  :class:`PeriodStats` (declared once, also the leading fields of ``sim.PeriodOutput``) and the
  records.
* :class:`KernelOptions`: what a call runs (side filters, records, fast trig).
* :class:`LearnerArgs`, :class:`EpisodeResults`: the learner and the per-period results of
  :func:`mas_rukf_env.core.episode.run_episode` (whose :class:`Draws` have a leading period axis);
  the results' leading fields are :class:`PeriodSeries` (declared once, also ``SimResult``'s).

Shapes: B scenarios, A agents, T steps, H history slots, Nb CNN basis, Nw AUKF window.
"""

import collections
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

__all__ = [
    "ADAPT_IMM",
    "ADAPT_MMAE",
    "ADAPT_NONE",
    "EPISODE_CONSTANTS",
    "FAULT_DELAY",
    "FAULT_NONE",
    "FAULT_PHASE",
    "FAULT_UNCERTAINTY",
    "FM_KINEMATIC",
    "FM_NOMINAL",
    "FM_TRUE",
    "LINEAR",
    "NOM",
    "NSIG",
    "NX",
    "NZ",
    "OUT",
    "POSITION",
    "PROBE",
    "Q_FORM_FULL",
    "Q_FORM_GAIN",
    "Q_FORM_NONE",
    "RANGE_BEARING",
    "ST_BOUND",
    "ST_NONFINITE",
    "ST_OK",
    "ST_PAUSED",
    "AdaptParams",
    "Draws",
    "EpisodeResults",
    "FilterCov",
    "KernelOptions",
    "KernelParams",
    "LearnerArgs",
    "PeriodBuffers",
    "PeriodSeries",
    "PeriodStats",
    "SimState",
    "UKFWork",
    "Unscented",
    "ukf_work",
]

# dimensions: state, measurement, sigma points
NX = 4
NZ = 2
NSIG = 2 * NX + 1
# filter slots of xf (B, A, 3, 4) / Pf (B, A, 3, 4, 4): nominal UKF, grid UKF, output filter
NOM, PROBE, OUT = 0, 1, 2
# measurement models
POSITION, RANGE_BEARING, LINEAR = 0, 1, 2
# filter process models
FM_NOMINAL, FM_TRUE, FM_KINEMATIC = 0, 1, 2
# fault modes
FAULT_NONE, FAULT_UNCERTAINTY, FAULT_DELAY, FAULT_PHASE = 0, 1, 2, 3
# status bits of a scenario (ST_PAUSED: set by sim.step around the kernel for the scenarios a
# call does not step; the kernel skips any scenario whose status is not ST_OK)
ST_OK, ST_NONFINITE, ST_BOUND, ST_PAUSED = 0, 1, 2, 4
# the output filter's mode (SimState.adapt) without adaptation: the period's Q_out, R_out; the
# adaptive filters' codes are declared in their registry entries (modes.ADAPTIVE_FILTERS)
ADAPT_NONE = 0
# the multiple-model output filters (a bank of UKFs over grid cells, core/bank.py)
ADAPT_IMM, ADAPT_MMAE = 4, 5
# the process-noise estimate of Sage-Husa / VB (core/adaptive.py:q_match): K nu nu' K' + P+ - P- + Q
# ("full"), K nu nu' K' ("gain"), Q kept at the nominal ("none")
Q_FORM_FULL, Q_FORM_GAIN, Q_FORM_NONE = 0, 1, 2


class AdaptParams(NamedTuple):
    """The output filters' settings (``docs/adaptive.md``).

    filters: the adaptive output filters' (:class:`mas_rukf_env.modes.AdaptiveSettings`): one
    record per :data:`~mas_rukf_env.modes.ADAPTIVE_FILTERS` entry, named by its config section
    and declared beside its settings (``filters.aukf``: ``AUKFParams``, ``filters.sage_husa``:
    ``SageHusaParams``, ``filters.vb``: ``VBParams`` of :mod:`mas_rukf_env.config_adaptive`).
    Robust output filter (``RobustConfig``, :mod:`~mas_rukf_env.core.robust`): rb_c Huber's
    threshold c (0: the Gaussian update), rb_iters its IRLS iterations.
    Multiple-model output filter (``MultipleModelConfig``, :mod:`~mas_rukf_env.core.bank`):
    mm_Q (M, 4, 4), mm_R (M, 2, 2) the bank's models, mm_pi (M, M) the IMM's switching matrix,
    mm_floor the floor of the model probabilities.
    """

    filters: Any
    rb_c: float
    rb_iters: int
    mm_Q: np.ndarray
    mm_R: np.ndarray
    mm_pi: np.ndarray
    mm_floor: float


class KernelParams(NamedTuple):
    """Everything the config fixes but the output filters' settings (the old
    ``CoreParams.kernel_args``; the output filters' are :class:`AdaptParams`, the kernel's next
    argument).

    h1, h2 (A,); gains (4, 2); switch (3,); Hm (2, 4); adj (A, A); bl (A,); fprof (A, 3) fault
    profile (amp, freq, phase); K1, K2 (2,); Wm, Wc (9,) unscented weights; Qnom (4, 4),
    Rnom (2, 2) the nominal UKF's covariances.
    """

    dt: float
    n_total: int
    # plant
    h1: np.ndarray
    h2: np.ndarray
    gains: np.ndarray
    switch: np.ndarray
    damp: float
    dfreq: float
    fmode: int
    fdist: bool
    bound: float
    # measurement
    mtype: int
    Hm: np.ndarray
    p_meas_drop: float
    # graph
    adj: np.ndarray
    bl: np.ndarray
    # faults
    fault_mode: int
    fprof: np.ndarray
    p_link_drop: float
    # controller
    nu_c: float
    sigma1: float
    sigma2: float
    mu: float
    K1: np.ndarray
    K2: np.ndarray
    krob: float
    eps: float
    k_u: float
    delta: float
    order: int
    cnorm: float
    cclip: bool
    wmin: float
    wmax: float
    epsw: float
    true_fb: bool
    # filters
    Wm: np.ndarray
    Wc: np.ndarray
    csig: float
    jitter: float
    redraw: bool
    cgain: float
    Qnom: np.ndarray
    Rnom: np.ndarray


class FilterCov(NamedTuple):
    """The period's covariances: Q_probe, Q_out (B, A, 4, 4), R_probe, R_out (B, A, 2, 2) of the
    grid UKF and the output filter (the nominal UKF uses Qnom/Rnom)."""

    Q_probe: np.ndarray
    Q_out: np.ndarray
    R_probe: np.ndarray
    R_out: np.ndarray


class Draws(NamedTuple):
    """The period's draws: wz (B, T, A, 4), vz (B, T, A, 2) standard normal; mu_drop (B, T, A),
    lu_drop (B, T, A, A) uniform (shape (B, 1, 1[, 1]) when the dropout is off)."""

    wz: np.ndarray
    vz: np.ndarray
    mu_drop: np.ndarray
    lu_drop: np.ndarray


class SimState(NamedTuple):
    """Everything a batch of B scenarios holds, batch first: the one record of the state, the
    kernel's argument and :func:`mas_rukf_env.core.sim.step`'s state alike. Treat it as
    immutable: ``sim.step`` returns a new one (the kernel advances a copy's arrays in place).

    What evolves (A agents, H history slots, Nb CNN basis, Nw AUKF window):
        k: ``(B,)`` int plant step index.
        x: ``(B, A, 4)`` true states [x1, x2, v1, v2].
        W: ``(B, A, 2, Nb)`` CNN weights (before projection).
        xf, Pf: ``(B, A, 3, 4)``, ``(B, A, 3, 4, 4)`` the three filters (``NOM``, ``PROBE``,
            ``OUT``).
        hist: ``(B, H, A, 4)`` ring buffer of output estimates, indexed by step % H (the
            communication delay).
        recv: ``(B, A, A, 4)`` last neighbour estimate agent i received from j, carried from
            step to step when links drop (``fault.link_dropout_prob > 0``); ``(B, 0, 0, 4)``
            otherwise, as every step then reads every neighbour afresh.
        Qa, Ra: ``(B, A, 4, 4)``, ``(B, A, 2, 2)`` the adaptive output filter's noise estimates
            (AUKF, Sage-Husa, VB).
        win: ``(B, A, Nw, 8)`` AUKF window of (nu, post-fit residual, K nu).
        wcount: ``(B, A)`` measured steps of the adaptive filter (AUKF window count,
            Sage-Husa's k).
        fade: ``(B, A)`` AUKF fading factor (1 otherwise).
        ig: ``(B, A, 2, 2)`` VB inverse-Gamma parameters, ``ig[..., 0, :]`` = alpha and
            ``ig[..., 1, :]`` = beta per measurement component.
        status: ``(B,)`` int, 0 = running, else divergence bits (``ST_NONFINITE``,
            ``ST_BOUND``; ``ST_PAUSED`` only inside ``sim.step(..., active=...)``).
        t_div: ``(B,)`` divergence time (s), ``nan`` while running.
        resets: ``(B, A, 3)`` int, how often a side filter was restarted after breaking.
        bank_x, bank_P, bank_mu: ``(B, A, M, 4)``, ``(B, A, M, 4, 4)``, ``(B, A, M)`` the
            multiple-model output filter's models (IMM, MMAE): their posteriors and
            probabilities; M = 0 in a batch without such a filter.

    The per-episode constants (:data:`EPISODE_CONSTANTS`; shared, not copied, by
    :meth:`evolve`):
        adapt: ``(B,)`` int, the output filter's mode (``ADAPT_NONE``, or the code of an
            entry of ``modes.ADAPTIVE_FILTERS`` or ``modes.MULTIPLE_MODEL``).
        Q_true, R_true: ``(B, 4, 4)``, ``(B, 2, 2)`` this episode's true noise; LQ, LR their
            Cholesky factors.
        fault_scale: ``(B,)`` communication-fault scale.
        dynamics_scale: ``(B,)`` scale of the true plant's Table-1 fault (its deviation from
            row 1) and of its disturbance.
        vscale, wscale: ``(B, N, A)`` per-step (index ``k``), per-agent multipliers of the
            measurement and process noise's standard deviation (N = the horizon's steps; the
            events of ``cfg.events``), ``(B, 1, 1)`` ones when the config has no such event
            (the kernel then reads no multiplier).
        switch: ``(B, 3)`` the true plant's Table-1 switch times (s) of this episode (the
            config's ``plant.switch_times``, or drawn with ``randomization.random_times``).
        time_shift: ``(B,)`` seconds added to t where the disturbance and the communication
            faults are read (0 without ``randomization.random_times``).
    """

    k: np.ndarray
    x: np.ndarray
    W: np.ndarray
    xf: np.ndarray
    Pf: np.ndarray
    hist: np.ndarray
    recv: np.ndarray
    Qa: np.ndarray
    Ra: np.ndarray
    win: np.ndarray
    wcount: np.ndarray
    fade: np.ndarray
    ig: np.ndarray
    adapt: np.ndarray
    status: np.ndarray
    t_div: np.ndarray
    resets: np.ndarray
    bank_x: np.ndarray
    bank_P: np.ndarray
    bank_mu: np.ndarray
    Q_true: np.ndarray
    R_true: np.ndarray
    LQ: np.ndarray
    LR: np.ndarray
    fault_scale: np.ndarray
    dynamics_scale: np.ndarray
    vscale: np.ndarray
    wscale: np.ndarray
    switch: np.ndarray
    time_shift: np.ndarray

    @property
    def batch_size(self) -> int:
        return int(self.k.shape[0])

    @property
    def diverged(self) -> np.ndarray:
        return self.status != ST_OK

    def copy(self) -> "SimState":
        return SimState(*(a.copy() for a in self))

    def evolve(self) -> "SimState":
        """A copy of the parts that a period changes; the per-episode constants are shared."""
        return SimState(
            *(a if name in EPISODE_CONSTANTS else a.copy() for name, a in zip(self._fields, self))
        )

    def take(self, index: "np.ndarray | Sequence[int]") -> "SimState":
        """The sub-batch ``index``."""
        idx = np.asarray(index)
        return SimState(*(a[idx] for a in self))

    def put(
        self, index: "np.ndarray | Sequence[int]", other: "SimState", inplace: bool = False
    ) -> "SimState":
        """A copy with the sub-batch ``index`` replaced by ``other`` (``inplace``: ``self``)."""
        idx = np.asarray(index)
        out = self if inplace else self.copy()
        for a, b in zip(out, other):
            a[idx] = b
        return out


EPISODE_CONSTANTS = frozenset(
    {
        "adapt",
        "Q_true",
        "R_true",
        "LQ",
        "LR",
        "fault_scale",
        "dynamics_scale",
        "vscale",
        "wscale",
        "switch",
        "time_shift",
    }
)
"""The fields of :class:`SimState` fixed for an episode (drawn by ``sim.init``)."""


@dataclass(frozen=True)
class PeriodStats:
    """The period's statistics (B scenarios, A agents), declared once: the leading fields of
    :class:`PeriodBuffers` (the kernel fills them in place) and of
    :class:`mas_rukf_env.core.sim.PeriodOutput` (which reports them; its docstring says what
    each one means): energy, nis, logdet (B, A, 3); n_meas, msgs, postfit, hph, rmse, nees
    (B, A); steps (B,) int."""

    energy: np.ndarray
    nis: np.ndarray
    logdet: np.ndarray
    n_meas: np.ndarray
    msgs: np.ndarray
    postfit: np.ndarray
    hph: np.ndarray
    rmse: np.ndarray
    nees: np.ndarray
    steps: np.ndarray


@dataclass
class PeriodSeries:
    """The per-period series of an episode (P periods, A agents), declared once: the leading
    fields of :class:`EpisodeResults` (the compiled episode fills them in place) and of
    :class:`mas_rukf_env.results.SimResult` (which reports them): cells, probe_cells (P, A, 2)
    int; rewards, nis, nll, nees (P, A)."""

    cells: np.ndarray
    probe_cells: np.ndarray
    rewards: np.ndarray
    nis: np.ndarray
    nll: np.ndarray
    nees: np.ndarray


def _kernel_record(name: str, head: type, tail: tuple[str, ...], doc: str) -> Any:
    """A ``NamedTuple`` (what numba takes) whose fields are the dataclass ``head``'s, then
    ``tail``: the field list is ``head``'s declaration, not a copy of it."""
    names = [f.name for f in fields(head)] + list(tail)
    rec = collections.namedtuple(name, names, module=__name__)  # type: ignore[misc]
    rec.__doc__ = doc
    return rec


_PERIOD_BUFFERS_DOC = """The period's outputs, filled in place: the fields of :class:`PeriodStats`, then
rec_x, rec_xh (B, T, A, 4), rec_u (B, T, A, 2) (filled with ``record``)."""
_EPISODE_RESULTS_DOC = """Per-period results of :func:`mas_rukf_env.core.episode.run_episode`, filled in
place: the fields of :class:`PeriodSeries` (cells and probe_cells in the learner modes), then
steps (P,) int; rec_x, rec_xh (P, 1, T, A, 4), rec_u (P, 1, T, A, 2) (filled with ``record``);
model_prob (P, A, M) the multiple-model output filter's model probabilities at the end of each
period (M = 0 without one)."""

if TYPE_CHECKING:  # built from the dataclasses above, which mypy cannot follow
    PeriodBuffers = Any
    EpisodeResults = Any
else:
    PeriodBuffers = _kernel_record(
        "PeriodBuffers", PeriodStats, ("rec_x", "rec_xh", "rec_u"), _PERIOD_BUFFERS_DOC
    )
    EpisodeResults = _kernel_record(
        "EpisodeResults",
        PeriodSeries,
        ("steps", "rec_x", "rec_xh", "rec_u", "model_prob"),
        _EPISODE_RESULTS_DOC,
    )


class KernelOptions(NamedTuple):
    """What a call runs: run_nom, run_probe (the side filters), record (fill the records),
    fast_trig (the RK4's sin/cos by :func:`mas_rukf_env.core.kernel.fast_sin`/``fast_cos``)."""

    run_nom: bool
    run_probe: bool
    record: bool
    fast_trig: bool


class Unscented(NamedTuple):
    """The unscented transform of the filters: weights Wm, Wc (9,), the spread c (sigma points
    x +- c L_i) and the Cholesky jitter of :func:`mas_rukf_env.core.linalg.cholesky_jitter`."""

    Wm: np.ndarray
    Wc: np.ndarray
    c: float
    jitter: float


class UKFWork(NamedTuple):
    """Work arrays of the scalar UKF helpers, overwritten by every call: L (4, 4) Cholesky factor;
    X, Xf (9, 4) sigma points before and after the time update; Z (9, 2) measurement sigma
    points; K (4, 2) gain; nu (2,) innovation; S, Pzz (2, 2) its covariance and the sigma-point
    part S - R; dx (4,) correction K nu; post (2,) post-fit residual."""

    L: np.ndarray
    X: np.ndarray
    Xf: np.ndarray
    Z: np.ndarray
    K: np.ndarray
    nu: np.ndarray
    S: np.ndarray
    Pzz: np.ndarray
    dx: np.ndarray
    post: np.ndarray


def ukf_work() -> UKFWork:
    """A fresh :class:`UKFWork`."""
    return UKFWork(
        np.empty((NX, NX)), np.empty((NSIG, NX)), np.empty((NSIG, NX)), np.empty((NSIG, NZ)),
        np.empty((NX, NZ)), np.empty(NZ), np.empty((NZ, NZ)), np.empty((NZ, NZ)), np.empty(NX),
        np.empty(NZ),
    )  # fmt: skip


class LearnerArgs(NamedTuple):
    """The learner of :func:`mas_rukf_env.core.episode.run_episode` (P periods, A agents, a C x D
    grid): mode (``episode.MODE_*``); table (A, C, D, 5) and s_out (A, 2) int, updated in place;
    q_values (C,), r_values (D,), Q_shape (4, 4), R_shape (2, 2) the grid; fixed_Q (A, 4, 4),
    fixed_R (A, 2, 2) the output filter's covariances in the fixed mode; the draws probe_moves
    (P, A) int (safe: the moves, or with probe_neighbour the uniforms probe_u (P, A) of the
    ``random-neighbour`` probe, which picks a move from the cell it is drawn at), lit_u (P, A),
    lit_rand (P, A) int, lit_noise (P, A, 5) (literal); epsilon, alpha, gamma; reward_form (an
    index of ``rewards.REWARD_FORMS``); ref_filter (a filter slot).
    """

    mode: int
    table: np.ndarray
    s_out: np.ndarray
    q_values: np.ndarray
    r_values: np.ndarray
    Q_shape: np.ndarray
    R_shape: np.ndarray
    fixed_Q: np.ndarray
    fixed_R: np.ndarray
    probe_moves: np.ndarray
    probe_neighbour: bool
    probe_u: np.ndarray
    lit_u: np.ndarray
    lit_rand: np.ndarray
    lit_noise: np.ndarray
    epsilon: float
    alpha: float
    gamma: float
    reward_form: int
    ref_filter: int
