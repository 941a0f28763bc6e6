"""Frozen, validated configuration of one scenario.

A :class:`ScenarioConfig` is composed of small frozen dataclasses, one per concern (plant,
measurement, graph, faults, controller, filters, covariance grid, tuning, the adaptive output
filters (AUKF, Sage-Husa, VB), domain randomisation). Each validates itself in ``__post_init__`` and raises ``ValueError`` naming the
field and the bad value. Variants are made with :func:`dataclasses.replace` or with
:func:`mas_rukf_env.scenarios.get_scenario` overrides.

Matrices are stored as nested tuples (hashable, immutable); a 1-D sequence given for a
covariance is read as its diagonal. ``as_array`` turns them back into ``numpy`` arrays.
"""

from __future__ import annotations

import inspect
import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

__all__ = [
    "AUKFConfig",
    "ControllerConfig",
    "EventsConfig",
    "FaultConfig",
    "FilterConfig",
    "GraphConfig",
    "GridConfig",
    "MeasurementConfig",
    "MultipleModelConfig",
    "PlantConfig",
    "RandomizationConfig",
    "RobustConfig",
    "SageHusaConfig",
    "ScenarioConfig",
    "TuningConfig",
    "VBConfig",
    "as_array",
]

from ._validate import (  # noqa: F401  (the validators; as_array and the limits are public here)
    LOG10_RANGE_BOUNDS,
    MAX_AUKF_WINDOW,
    MAX_DELAY_STEPS,
    NOISE_CHOL_EPS,
    Matrix,
    Vector,
    as_array,
    check_choice,
    check_covariance,
    check_factorisable,
    check_finite_real,
    check_flag,
    check_integer,
    check_matrix,
    check_numeric,
    check_positive,
    check_probability,
    check_range,
    check_real,
    check_table,
    check_vector,
    cholesky_ok,
    fail,
    set_field,
)
from .config_adaptive import (  # noqa: F401  (re-exported)
    Q_FORMS,
    ROBUST_UPDATES,
    AUKFConfig,
    MultipleModelConfig,
    RobustConfig,
    SageHusaConfig,
    VBConfig,
)
from .modes import ADAPTIVE_FILTERS, FAULT_MODES, FILTER_MODELS, SENSORS, AdaptiveFilter

# their public home, and the name that run folders store them under (mas_rukf_env.atomic)
for _cls in (AUKFConfig, SageHusaConfig, VBConfig, RobustConfig, MultipleModelConfig):
    _cls.__module__ = __name__

# Table 2 of the paper: nominal initial states [x1, x2, v1, v2].
PAPER_X_INIT: Matrix = (
    (1.0, 0.5, 0.0, 0.0),
    (1.8, -1.2, 0.0, 0.0),
    (2.2, -2.5, 0.0, 0.0),
    (-1.1, 0.2, 0.0, 0.0),
    (-4.6, 1.8, 0.0, 0.0),
    (1.0, -1.7, 0.0, 0.0),
)
# Table 3.
PAPER_H1: Vector = (0.6, -0.2, 0.4, -0.3, 0.5, 0.5)
PAPER_H2: Vector = (0.3, 0.4, -0.4, -0.7, -0.2, -0.5)
# Table 1: gains (a1, a2) of f = [a1 x2 sin(pi/4 + h1 v1 / 2), a2 x1 cos(h2 v2 / 2)] per interval.
PAPER_F_GAINS: Matrix = ((4.0, 4.0), (12.0, 12.0), (5.0, -4.0), (4.0, 4.0))
# Eq. (26).
PAPER_ADJACENCY: Matrix = (
    (0.0, 0.7, 0.0, 0.0, 0.0, 0.0),
    (0.7, 0.0, 0.6, 0.0, 0.0, 0.0),
    (0.0, 0.6, 0.0, 0.7, 0.0, 0.0),
    (0.0, 0.0, 0.7, 0.0, 0.8, 0.0),
    (0.0, 0.0, 0.0, 0.8, 0.0, 0.9),
    (0.0, 0.0, 0.0, 0.0, 0.9, 0.0),
)
PAPER_LEADER_GAINS: Vector = (0.8, 0.0, 0.0, 0.0, 0.0, 0.9)


@dataclass(frozen=True)
class PlantConfig:
    """Agents' true dynamics, Eqs. (1)-(2) with Tables 1-3.

    Attributes:
        dt: integration step in seconds (RK4; the paper's Ts).
        horizon: episode length in seconds.
        x_init: ``(A, 4)`` initial true states ``[x1, x2, v1, v2]`` (Table 2).
        h1, h2: ``(A,)`` Table 3 parameters.
        switch_times: the instants (s) at which Table 1 switches rows.
        f_gains: ``(4, 2)`` gains ``(a1, a2)`` of each Table 1 row.
        disturbance_amp, disturbance_freq: ``d_i = amp [sin(freq t), cos(freq t)]``.
        Q_true: ``(4, 4)`` covariance of the additive process noise per step.
        filter_model: the process model inside the filters: ``"nominal"`` (Table 1 row 1 at all
            times; the filter does not know of the faults), ``"true"`` (knows the switching) or
            ``"kinematic"`` (f = 0, only control and disturbance).
        filter_knows_disturbance: whether the filter's model includes ``d_i``.
        divergence_bound: the loop is lost when an agent's true distance to the leader exceeds
            this many metres (or any value is non-finite).
    """

    dt: float = 0.01
    horizon: float = 50.0
    x_init: Matrix = PAPER_X_INIT
    h1: Vector = PAPER_H1
    h2: Vector = PAPER_H2
    switch_times: Vector = (5.0, 10.0, 15.0)
    f_gains: Matrix = PAPER_F_GAINS
    disturbance_amp: float = 0.1
    disturbance_freq: float = 0.5
    Q_true: Matrix = ((1e-6, 0, 0, 0), (0, 1e-6, 0, 0), (0, 0, 1e-4, 0), (0, 0, 0, 1e-4))
    filter_model: str = "nominal"
    filter_knows_disturbance: bool = False
    divergence_bound: float = 10.0

    def __post_init__(self) -> None:
        o = "PlantConfig"
        set_field(self, "dt", check_positive(o, "dt", self.dt))
        set_field(self, "horizon", check_positive(o, "horizon", self.horizon))
        steps = self.horizon / self.dt
        if abs(steps - round(steps)) > 1e-6:
            fail(o, "horizon", self.horizon, f"must be a whole number of dt={self.dt} steps")
        set_field(self, "x_init", check_table(o, "x_init", self.x_init, 4, "(A, 4) matrix with A >= 1"))
        n = len(self.x_init)
        set_field(self, "h1", check_vector(o, "h1", self.h1, n))
        set_field(self, "h2", check_vector(o, "h2", self.h2, n))
        st = check_vector(o, "switch_times", self.switch_times, 3)
        if not (0.0 <= st[0] <= st[1] <= st[2]):
            fail(o, "switch_times", self.switch_times, "must be sorted and non-negative")
        set_field(self, "switch_times", st)
        g = check_table(o, "f_gains", self.f_gains, 2, "(4, 2) matrix")
        if len(g) != 4:
            fail(o, "f_gains", self.f_gains, "must be a finite (4, 2) matrix")
        set_field(self, "f_gains", g)
        set_field(self, "disturbance_amp", check_positive(o, "disturbance_amp", self.disturbance_amp, False))
        set_field(
            self, "disturbance_freq", check_positive(o, "disturbance_freq", self.disturbance_freq, False)
        )
        Qt = check_covariance(o, "Q_true", self.Q_true, 4, definite=False)
        set_field(self, "Q_true", check_factorisable(o, "Q_true", self.Q_true, Qt))
        set_field(
            self,
            "filter_model",
            check_choice(o, "filter_model", self.filter_model, FILTER_MODELS.names),
        )
        set_field(
            self,
            "filter_knows_disturbance",
            check_flag(o, "filter_knows_disturbance", self.filter_knows_disturbance),
        )
        set_field(self, "divergence_bound", check_positive(o, "divergence_bound", self.divergence_bound))

    @property
    def n_agents(self) -> int:
        return len(self.x_init)

    @property
    def n_steps(self) -> int:
        return int(round(self.horizon / self.dt))


@dataclass(frozen=True)
class MeasurementConfig:
    """Measurement model y = h(x, v) + noise, Eq. (3), and measurement dropouts (Appendix A).

    Attributes:
        model: ``"position"`` (y = x, linear), ``"linear"`` (y = H [x; v] with the ``H`` below:
            any linear sensor, e.g. velocity or a mixed reading) or ``"range-bearing"`` from the origin
            (nonlinear; bearing residuals are wrapped to (-pi, pi], means are circular).
        R_true: ``(2, 2)`` true measurement noise covariance (the paper: std 0.1).
        dropout_prob: probability that a measurement is missing (gamma_k = 0).
        H: ``(2, 4)`` measurement matrix of the ``"linear"`` model (ignored otherwise).
    """

    model: str = "position"
    R_true: Matrix = ((1e-2, 0.0), (0.0, 1e-2))
    dropout_prob: float = 0.0
    H: Matrix = ((1.0, 0.0, 0.0, 0.0), (0.0, 1.0, 0.0, 0.0))

    def __post_init__(self) -> None:
        o = "MeasurementConfig"
        set_field(self, "model", check_choice(o, "model", self.model, SENSORS.names))
        try:
            Hm = np.asarray(self.H, dtype=np.float64)
        except (TypeError, ValueError):
            fail(o, "H", self.H, "must be a (2, 4) matrix of numbers")
        if Hm.shape != (2, 4) or not np.all(np.isfinite(Hm)):
            fail(o, "H", self.H, "must be a finite (2, 4) matrix")
        if np.linalg.matrix_rank(Hm) < 2:
            fail(o, "H", self.H, "must have rank 2 (two independent readings)")
        set_field(self, "H", tuple(tuple(float(v) for v in row) for row in Hm))
        set_field(
            self,
            "R_true",
            check_factorisable(o, "R_true", self.R_true, check_covariance(o, "R_true", self.R_true, 2)),
        )
        set_field(self, "dropout_prob", check_probability(o, "dropout_prob", self.dropout_prob))


MAX_EVENT_WINDOWS = 100


def _factor_range(owner: str, name: str, value: Any) -> tuple[float, float]:
    lo, hi = check_range(owner, name, value)
    if lo < 1.0:
        fail(owner, name, value, "must be a (low, high) variance factor with 1 <= low <= high")
    return (lo, hi)


def _duration_range(owner: str, name: str, value: Any) -> tuple[float, float]:
    lo, hi = check_range(owner, name, value)
    if lo <= 0.0:
        fail(owner, name, value, "must be a (low, high) duration in seconds with 0 < low <= high")
    return (lo, hi)


@dataclass(frozen=True)
class EventsConfig:
    """Non-stationary noise within an episode: events the filters' models do not know about.

    Each event is a per-step, per-agent multiplier of the true noise's standard deviation
    (``v -> s_v v`` for the measurement noise, ``w -> s_w w`` for the process noise), drawn at the
    start of the episode from its own stream (``events``), so that turning an event on shifts no
    other noise stream. The defaults are off: a config without events is the stationary one.

    Attributes:
        degradation_windows: sensor-degradation windows per episode (0 = off). In a window the
            measurement noise covariance is multiplied by a factor drawn log-uniformly from
            ``degradation_factor``; the window lasts a time drawn uniformly from
            ``degradation_duration`` (s) and starts uniformly in ``[event_earliest, horizon -
            duration]``; afterwards the sensor recovers (overlapping windows take the larger factor;
            a window that does not fit a short horizon is cut at its end).
        degradation_factor: ``(low, high)`` variance factor of R in a window (>= 1).
        degradation_duration: ``(low, high)`` window length in seconds.
        degradation_per_agent: each agent draws its own windows (``True``) or all agents share
            one schedule (``False``).
        outliers: heavy-tailed measurement noise: ``"none"``, ``"contaminated"`` (with
            probability ``outlier_prob`` per step and agent the draw is ``outlier_sigma`` times
            larger: a contaminated Gaussian) or ``"student-t"`` (a Student-t with
            ``outlier_dof`` degrees of freedom and scale matrix R: the Gaussian draw divided by
            ``sqrt(chi2_dof / dof)``, one scale per step and agent).
        outlier_prob, outlier_sigma, outlier_dof: their parameters.
        outlier_windows: 0 (the outliers can strike at every step) or the number of windows per
            episode outside which there are none (bursts of outliers: multipath, interference);
            ``outlier_duration`` and ``outlier_per_agent`` as for the degradation windows.
        burst_windows, burst_factor, burst_duration, burst_per_agent: process-noise bursts
            (gusts, manoeuvres), as the degradation windows but multiplying Q_true's variance.
        event_earliest: no window starts before this time (s).
    """

    degradation_windows: int = 0
    degradation_factor: tuple[float, float] = (10.0, 100.0)
    degradation_duration: tuple[float, float] = (3.0, 8.0)
    degradation_per_agent: bool = False
    outliers: str = "none"
    outlier_prob: float = 0.05
    outlier_sigma: float = 10.0
    outlier_dof: float = 3.0
    outlier_windows: int = 0
    outlier_duration: tuple[float, float] = (3.0, 8.0)
    outlier_per_agent: bool = False
    burst_windows: int = 0
    burst_factor: tuple[float, float] = (100.0, 1000.0)
    burst_duration: tuple[float, float] = (1.0, 3.0)
    burst_per_agent: bool = False
    event_earliest: float = 0.0

    def __post_init__(self) -> None:
        o = "EventsConfig"
        for kind in ("degradation", "burst"):
            set_field(
                self,
                f"{kind}_windows",
                check_integer(o, f"{kind}_windows", getattr(self, f"{kind}_windows"), 0, MAX_EVENT_WINDOWS),
            )
            set_field(
                self, f"{kind}_factor", _factor_range(o, f"{kind}_factor", getattr(self, f"{kind}_factor"))
            )
            set_field(
                self,
                f"{kind}_duration",
                _duration_range(o, f"{kind}_duration", getattr(self, f"{kind}_duration")),
            )
            set_field(
                self,
                f"{kind}_per_agent",
                check_flag(o, f"{kind}_per_agent", getattr(self, f"{kind}_per_agent")),
            )
        set_field(
            self,
            "outliers",
            check_choice(o, "outliers", self.outliers, ("none", "contaminated", "student-t")),
        )
        set_field(self, "outlier_prob", check_probability(o, "outlier_prob", self.outlier_prob))
        sig = check_positive(o, "outlier_sigma", self.outlier_sigma)
        if sig < 1.0:
            fail(o, "outlier_sigma", self.outlier_sigma, "must be >= 1 (a k-sigma outlier)")
        set_field(self, "outlier_sigma", sig)
        set_field(self, "outlier_dof", check_positive(o, "outlier_dof", self.outlier_dof))
        set_field(
            self,
            "outlier_windows",
            check_integer(o, "outlier_windows", self.outlier_windows, 0, MAX_EVENT_WINDOWS),
        )
        set_field(self, "outlier_duration", _duration_range(o, "outlier_duration", self.outlier_duration))
        set_field(self, "outlier_per_agent", check_flag(o, "outlier_per_agent", self.outlier_per_agent))
        set_field(
            self, "event_earliest", check_positive(o, "event_earliest", self.event_earliest, strict=False)
        )

    @property
    def measurement_events(self) -> bool:
        """Whether any event scales the measurement noise."""
        return self.degradation_windows > 0 or self.outliers != "none"

    @property
    def process_events(self) -> bool:
        """Whether any event scales the process noise."""
        return self.burst_windows > 0

    @property
    def enabled(self) -> bool:
        return self.measurement_events or self.process_events


def _connected(adj: np.ndarray) -> bool:
    n = adj.shape[0]
    seen = {0}
    frontier = [0]
    while frontier:
        i = frontier.pop()
        for j in np.nonzero(adj[i] > 0)[0]:
            if int(j) not in seen:
                seen.add(int(j))
                frontier.append(int(j))
    return len(seen) == n


@dataclass(frozen=True)
class GraphConfig:
    """Undirected weighted communication graph: A and B of Eq. (26).

    Attributes:
        adjacency: ``(A, A)`` symmetric, non-negative, zero diagonal, connected.
        leader_gains: ``(A,)`` b_i >= 0, at least one positive (the leader is reachable).
    """

    adjacency: Matrix = PAPER_ADJACENCY
    leader_gains: Vector = PAPER_LEADER_GAINS

    def __post_init__(self) -> None:
        o = "GraphConfig"
        mat = check_matrix(o, "adjacency", self.adjacency)
        adj = np.array(mat)
        if np.any(adj < 0) or np.any(np.diag(adj) != 0) or not np.allclose(adj, adj.T):
            fail(o, "adjacency", self.adjacency, "must be symmetric, non-negative, zero diagonal")
        if not _connected(adj):
            fail(o, "adjacency", self.adjacency, "graph must be connected")
        set_field(self, "adjacency", mat)
        b = check_vector(o, "leader_gains", self.leader_gains, adj.shape[0])
        if min(b) < 0 or max(b) <= 0:
            fail(o, "leader_gains", self.leader_gains, "must be >= 0 with at least one leader link")
        set_field(self, "leader_gains", b)

    @property
    def n_agents(self) -> int:
        return len(self.adjacency)


# Table 4 of the paper, written as amp * sin(freq * t + phase).
PAPER_DELTA = (
    (0.4, 1.0, 0.0),
    (0.3, 1.0, math.pi / 2),
    (0.3, 2.0, 0.0),
    (0.4, 1.0, math.pi / 2),
    (0.5, 1.0, 0.0),
    (0.4, 1.0, math.pi / 2),
)
PAPER_DELAY = (
    (0.4, 1.0, -5.0),
    (0.3, 1.0, math.pi / 2 - 3.0),
    (0.3, 2.0, -5.0),
    (0.4, 1.0, math.pi / 2 - 1.0),
    (0.5, 1.0, -5.0),
    (0.4, 1.0, math.pi / 2 - 6.0),
)


@dataclass(frozen=True)
class FaultConfig:
    """Communication faults, Eqs. (4)-(5) read as Eq. (10)-(11) times (1 + Delta_i(t)), Table 4.

    Attributes:
        mode: ``"none"``; ``"uncertainty"`` (Delta_i(t) from Table 4 col. 1); ``"delay"`` (a
            real time-varying delay tau_i(t) = |Table 4 col. 2| seconds on neighbour data,
            interpolated from a history buffer); ``"phase"`` (Table 4 col. 2 read as a
            phase-shifted multiplicative uncertainty Delta_i(t)).
        uncertainty: ``(A, 3)`` rows ``(amp, freq, phase)`` of Delta_i(t) = amp sin(freq t + phase).
        delay: ``(A, 3)`` rows of the delay profile, same form (absolute value taken).
        scale: multiplies every fault magnitude (domain randomisation scales it further).
        link_dropout_prob: per-edge, per-step probability that a neighbour's message is lost
            (the receiver keeps the last value it got).
    """

    mode: str = "none"
    uncertainty: Matrix = PAPER_DELTA
    delay: Matrix = PAPER_DELAY
    scale: float = 1.0
    link_dropout_prob: float = 0.0

    def __post_init__(self) -> None:
        o = "FaultConfig"
        set_field(self, "mode", check_choice(o, "mode", self.mode, FAULT_MODES.names))
        for name in ("uncertainty", "delay"):
            rows = check_table(o, name, getattr(self, name), 3, "(A, 3) matrix of (amp, freq, phase)")
            if min(row[0] for row in rows) < 0:
                fail(o, name, getattr(self, name), "amplitudes must be >= 0")
            set_field(self, name, rows)
        set_field(self, "scale", check_positive(o, "scale", self.scale, strict=False))
        set_field(
            self, "link_dropout_prob", check_probability(o, "link_dropout_prob", self.link_dropout_prob)
        )

    @property
    def max_delay(self) -> float:
        if self.mode != "delay":
            return 0.0
        return float(max(row[0] for row in self.delay)) * self.scale


@dataclass(frozen=True)
class ControllerConfig:
    """CNN + terminal sliding mode controller, Eqs. (7)-(9), (27), (C.20)-(C.36).

    Attributes:
        p, q: fractional power nu = p / q of the terminal terms.
        sigma1, sigma2: sliding manifold gains, Eq. (C.20).
        mu: width of the C1 patch of beta near zero, Eq. (C.21).
        K1, K2: ``(2,)`` diagonal gains of Eq. (7).
        k_robust, eps, k_u: robust term psi = k tanh(m k_u k s / eps), Eq. (8).
        delta: adaptation gain of Eq. (27).
        cnn_order: Chebyshev order N2 (C.32); N1 = 2 m N2 + 1 basis functions.
        cnn_norm: the CNN input is (x, v) / cnn_norm (Remark 4).
        cnn_clip: clip the normalised inputs to [-1, 1] (the polynomials' domain).
        W_min, W_max, eps_w: the smooth projection of (C.35)-(C.36).
        feedback: ``"estimate"`` (the paper: the controller sees the output filter) or
            ``"true"`` (true-state feedback, for testing the controller alone).
    """

    p: float = 3.0
    q: float = 5.0
    sigma1: float = 2.0
    sigma2: float = 0.2
    mu: float = 0.01
    K1: Vector = (4.0, 4.0)
    K2: Vector = (1.0, 1.0)
    k_robust: float = 0.5
    eps: float = 0.01
    k_u: float = 0.2785
    delta: float = 100.0
    cnn_order: int = 2
    cnn_norm: float = 5.0
    cnn_clip: bool = True
    W_min: float = -100.0
    W_max: float = 100.0
    eps_w: float = 1.0
    feedback: str = "estimate"

    def __post_init__(self) -> None:
        o = "ControllerConfig"
        for name in ("p", "q", "sigma1", "mu", "eps", "k_u", "cnn_norm", "eps_w"):
            set_field(self, name, check_positive(o, name, getattr(self, name)))
        for name in ("sigma2", "k_robust", "delta"):
            set_field(self, name, check_positive(o, name, getattr(self, name), strict=False))
        if not self.p < self.q:
            fail(o, "p", self.p, f"must be < q={self.q} (0 < nu = p/q < 1)")
        set_field(self, "K1", check_vector(o, "K1", self.K1, 2))
        set_field(self, "K2", check_vector(o, "K2", self.K2, 2))
        if min(self.K1) <= 0:
            fail(o, "K1", self.K1, "must be > 0")
        if min(self.K2) < 0:
            fail(o, "K2", self.K2, "must be >= 0")
        set_field(self, "cnn_order", check_integer(o, "cnn_order", self.cnn_order, 1, 8))
        set_field(self, "cnn_clip", check_flag(o, "cnn_clip", self.cnn_clip))
        set_field(self, "W_min", check_finite_real(o, "W_min", self.W_min))
        set_field(self, "W_max", check_finite_real(o, "W_max", self.W_max))
        if not self.W_min < self.W_max:
            fail(o, "W_min", (self.W_min, self.W_max), "must be finite with W_min < W_max")
        set_field(self, "feedback", check_choice(o, "feedback", self.feedback, ("estimate", "true")))

    @property
    def nu(self) -> float:
        return self.p / self.q

    @property
    def n_basis(self) -> int:
        return 2 * 2 * self.cnn_order + 1


@dataclass(frozen=True)
class FilterConfig:
    """The UKFs: weights, initialisation, nominal covariances, consensus term.

    Attributes:
        alpha, beta, kappa: unscented transform parameters (the paper: 1, 2, 1).
        P0: ``(4, 4)`` initial covariance.
        init_error: ``"sampled"`` (x_hat(0) = x(0) + N(0, P0), a consistent start) or ``"zero"``.
        Q_nominal, R_nominal: the nominal UKF's (mis-specified) covariances.
        consensus_gain: C_k of Algorithm 1 line 11 (0 = off).
        redraw_sigma: redraw sigma points from (x^-, P^-) before the update (FilterPy 2.0
            behaviour; exact for linear h) instead of reusing the propagated points.
        jitter: relative diagonal jitter added when a Cholesky factorisation fails.
    """

    alpha: float = 1.0
    beta: float = 2.0
    kappa: float = 1.0
    P0: Matrix = ((0.1, 0, 0, 0), (0, 0.1, 0, 0), (0, 0, 0.1, 0), (0, 0, 0, 0.1))
    init_error: str = "sampled"
    Q_nominal: Matrix = ((1e-7, 0, 0, 0), (0, 1e-7, 0, 0), (0, 0, 1e-5, 0), (0, 0, 0, 1e-5))
    R_nominal: Matrix = ((1.0, 0.0), (0.0, 1.0))
    consensus_gain: float = 0.0
    redraw_sigma: bool = True
    jitter: float = 1e-9

    def __post_init__(self) -> None:
        o = "FilterConfig"
        set_field(self, "alpha", check_positive(o, "alpha", self.alpha))
        set_field(self, "beta", check_positive(o, "beta", self.beta, strict=False))
        kappa = check_real(o, "kappa", self.kappa)
        if not math.isfinite(kappa) or self.alpha**2 * (4 + kappa) <= 0:
            fail(o, "kappa", self.kappa, "alpha^2 (n + kappa) must be > 0")
        set_field(self, "kappa", kappa)
        set_field(
            self, "P0", check_factorisable(o, "P0", self.P0, check_covariance(o, "P0", self.P0, 4), 0.0)
        )
        set_field(self, "init_error", check_choice(o, "init_error", self.init_error, ("sampled", "zero")))
        set_field(self, "Q_nominal", check_covariance(o, "Q_nominal", self.Q_nominal, 4))
        set_field(self, "R_nominal", check_covariance(o, "R_nominal", self.R_nominal, 2))
        set_field(self, "consensus_gain", check_positive(o, "consensus_gain", self.consensus_gain, False))
        set_field(self, "redraw_sigma", check_flag(o, "redraw_sigma", self.redraw_sigma))
        set_field(self, "jitter", check_positive(o, "jitter", self.jitter))


@dataclass(frozen=True)
class GridConfig:
    """The (Q, R) design grid of Fig. 1(a): cell (i, j) uses Q = q_i Q_shape, R = r_j R_shape.

    Attributes:
        q_values: ``(C,)`` increasing positive scales of ``Q_shape``.
        r_values: ``(D,)`` increasing positive scales of ``R_shape``.
        Q_shape, R_shape: structure matrices (positive definite).
        init_cell: the starting cell ``(i, j)``.
    """

    q_values: Vector = tuple(float(v) for v in np.logspace(-5, 2, 4))
    r_values: Vector = tuple(float(v) for v in np.logspace(-5, 2, 4))
    Q_shape: Matrix = ((1.0, 0, 0, 0), (0, 1.0, 0, 0), (0, 0, 1.0, 0), (0, 0, 0, 1.0))
    R_shape: Matrix = ((1.0, 0.0), (0.0, 1.0))
    init_cell: tuple[int, int] = (0, 0)

    def __post_init__(self) -> None:
        o = "GridConfig"
        for name in ("q_values", "r_values"):
            vals = check_vector(o, name, getattr(self, name))
            if len(vals) < 1 or min(vals) <= 0 or any(b <= a for a, b in zip(vals, vals[1:], strict=False)):
                fail(o, name, getattr(self, name), "must be positive and strictly increasing")
            set_field(self, name, vals)
        set_field(self, "Q_shape", check_covariance(o, "Q_shape", self.Q_shape, 4))
        set_field(self, "R_shape", check_covariance(o, "R_shape", self.R_shape, 2))
        try:
            cell = tuple(self.init_cell)
        except TypeError:
            cell = ()
        ints = all(isinstance(c, int | np.integer) and not isinstance(c, bool | np.bool_) for c in cell)
        if (
            len(cell) != 2
            or not ints
            or not (0 <= cell[0] < len(self.q_values) and 0 <= cell[1] < len(self.r_values))
        ):
            fail(o, "init_cell", self.init_cell, "must be two integers (i, j) inside the grid")
        set_field(self, "init_cell", (int(cell[0]), int(cell[1])))

    @property
    def shape(self) -> tuple[int, int]:
        return (len(self.q_values), len(self.r_values))


@dataclass(frozen=True)
class TuningConfig:
    """How the RUKF trio of Algorithm 1 is wired and rewarded.

    Attributes:
        mode: ``"safe"`` (the output filter keeps its cell for the period; the grid UKF probes a
            neighbouring cell and is reset to the output filter every period; exploration never
            reaches the controller) or ``"literal"`` (Algorithm 1 as written: grid UKF and output
            filter both use the explored cell s'; the grid UKF is reset to the nominal UKF).
        period: T, plant steps per decision period.
        reward: the probe comparison the learner is rewarded with: ``"log-ratio"`` (log of the
            ratio of innovation energies of the paired filters), ``"paper"`` (line 14: sum of
            nu_nom' nu_nom - nu_g' nu_g) or ``"nll"`` (the difference of the paired filters'
            mean innovation negative log-likelihoods, log det S + nu' S^-1 nu: the
            maximum-likelihood criterion of adaptive Kalman filtering).
        probe: ``"random-move"`` (safe mode: probe s + a, a uniform over the 5 moves; a clipped
            move or "stay" probes the output cell itself), ``"random-neighbour"`` (a uniform
            move among those that change the cell: no wasted periods, no edge bias of the safe
            innovation reward) or ``"same"`` (probe the output filter's cell).
        alpha, gamma, epsilon: Q-learning rate, discount and exploration (Algorithms 1-2).
    """

    mode: str = "literal"
    period: int = 10
    reward: str = "paper"
    probe: str = "random-move"
    alpha: float = 0.2
    gamma: float = 0.9
    epsilon: float = 0.1

    def __post_init__(self) -> None:
        o = "TuningConfig"
        set_field(self, "mode", check_choice(o, "mode", self.mode, ("safe", "literal")))
        set_field(self, "period", check_integer(o, "period", self.period, 1))
        set_field(self, "reward", check_choice(o, "reward", self.reward, ("log-ratio", "paper", "nll")))
        set_field(
            self, "probe", check_choice(o, "probe", self.probe, ("random-move", "random-neighbour", "same"))
        )
        set_field(self, "alpha", check_probability(o, "alpha", self.alpha))
        set_field(self, "gamma", check_probability(o, "gamma", self.gamma))
        set_field(self, "epsilon", check_probability(o, "epsilon", self.epsilon))


@dataclass(frozen=True)
class RandomizationConfig:
    """Per-episode domain randomisation of the true noise levels and fault magnitudes.

    Ranges are ``(low, high)`` of log10 of a scale applied to the scenario's value (the noise
    scales multiply the *shape* of R_true and the velocity block of Q_true).

    The ``*_degradation_*``, ``*_burst_*`` and ``event_outlier_*`` ranges replace the strength of
    the events a scenario has switched on (:class:`EventsConfig`; nothing is drawn for an event
    that is off): log10 of the variance factor of a degradation window or a process-noise burst,
    the contaminated-Gaussian outlier probability and the Student-t degrees of freedom. They are
    drawn from the ``events`` stream, so the other draws stay those of a config without events.
    The test split lies outside the training ranges (stronger events). ``split`` picks the
    training or the held-out test ranges. With ``enabled=False`` nothing is drawn.

    ``fault_scale_*`` multiplies the communication faults (uncertainty, delay). ``dynamics_scale_*``
    multiplies the true plant's Table-1 fault (the switching rows' deviation from row 1, which the
    filters' model does not know) and its disturbance. Training keeps the dynamics as the preset
    has them (1, 1); the test split shifts them to 0.5-1.5x, so that a held-out episode differs
    from training in its dynamics and not only in its noise levels.

    ``random_times`` (both splits) draws, per episode, the times of the true plant's Table-1
    switches and a time shift of the time-periodic inputs, from their own stream (``timing``),
    so that no schedule keyed to the clock can know when the dynamics fault comes: the first
    switch uniform in ``switch_first`` (s), each later one ``switch_gap`` (s) after the one before
    (the preset's ``plant.switch_times`` are replaced), and the disturbance d_i(t) and the
    communication-fault profiles Delta_i(t), tau_i(t) read at ``t + shift`` with the shift uniform
    in ``time_shift`` (s). The leader's trajectory is not shifted. The benchmark's tasks
    (``bench/*``) switch it on; the paper's and the default presets keep their fixed times.
    """

    enabled: bool = False
    split: str = "train"
    log10_r_train: tuple[float, float] = (-3.0, -1.0)
    log10_r_test: tuple[float, float] = (-3.5, -0.5)
    log10_qv_train: tuple[float, float] = (-5.0, -3.0)
    log10_qv_test: tuple[float, float] = (-5.5, -2.5)
    fault_scale_train: tuple[float, float] = (0.5, 1.5)
    fault_scale_test: tuple[float, float] = (0.25, 2.0)
    dynamics_scale_train: tuple[float, float] = (1.0, 1.0)
    dynamics_scale_test: tuple[float, float] = (0.5, 1.5)
    log10_degradation_train: tuple[float, float] = (1.0, 1.7)
    log10_degradation_test: tuple[float, float] = (1.7, 2.0)
    event_outlier_prob_train: tuple[float, float] = (0.1, 0.25)
    event_outlier_prob_test: tuple[float, float] = (0.25, 0.4)
    event_outlier_dof_train: tuple[float, float] = (2.5, 5.0)
    event_outlier_dof_test: tuple[float, float] = (1.5, 2.5)
    log10_burst_train: tuple[float, float] = (3.25, 3.75)
    log10_burst_test: tuple[float, float] = (3.75, 4.25)
    random_times: bool = False
    switch_first: tuple[float, float] = (2.0, 20.0)
    switch_gap: tuple[float, float] = (3.0, 7.0)
    time_shift: tuple[float, float] = (0.0, 20.0)

    def __post_init__(self) -> None:
        o = "RandomizationConfig"
        set_field(self, "enabled", check_flag(o, "enabled", self.enabled))
        set_field(self, "random_times", check_flag(o, "random_times", self.random_times))
        for name in ("switch_first", "switch_gap", "time_shift"):
            r = check_range(o, name, getattr(self, name))
            if r[0] < 0:
                fail(o, name, getattr(self, name), "must be (low, high) seconds >= 0")
            set_field(self, name, r)
        set_field(self, "split", check_choice(o, "split", self.split, ("train", "test")))
        lo, hi = LOG10_RANGE_BOUNDS
        for f in fields(self):
            if f.name.startswith(("log10_", "fault_", "dynamics_", "event_")):
                set_field(self, f.name, check_range(o, f.name, getattr(self, f.name)))
            if f.name.startswith("log10_"):
                r = getattr(self, f.name)
                if r[0] < lo or r[1] > hi:
                    fail(o, f.name, r, f"must lie within [{lo:g}, {hi:g}] (log10 of a noise scale)")
        for name in ("fault_scale_train", "fault_scale_test", "dynamics_scale_train", "dynamics_scale_test"):
            if getattr(self, name)[0] < 0:
                fail(o, name, getattr(self, name), "must be >= 0")
        for sp in ("train", "test"):
            for name in (f"log10_degradation_{sp}", f"log10_burst_{sp}"):
                if getattr(self, name)[0] < 0:
                    fail(o, name, getattr(self, name), "must be >= 0 (log10 of a variance factor >= 1)")
            name = f"event_outlier_prob_{sp}"
            if not (0.0 <= getattr(self, name)[0] and getattr(self, name)[1] <= 1.0):
                fail(o, name, getattr(self, name), "must be (low, high) probabilities in [0, 1]")
            name = f"event_outlier_dof_{sp}"
            if getattr(self, name)[0] <= 0.0:
                fail(o, name, getattr(self, name), "must be (low, high) degrees of freedom > 0")

    def ranges(self) -> tuple[tuple[float, float], tuple[float, float], tuple[float, float]]:
        if self.split == "train":
            return self.log10_r_train, self.log10_qv_train, self.fault_scale_train
        return self.log10_r_test, self.log10_qv_test, self.fault_scale_test

    def dynamics_range(self) -> tuple[float, float]:
        """The (low, high) dynamics scale of the chosen split."""
        return self.dynamics_scale_train if self.split == "train" else self.dynamics_scale_test

    def event_ranges(self) -> dict[str, tuple[float, float]]:
        """The chosen split's ranges of the event parameters (see :class:`EventsConfig`):
        ``log10_degradation`` and ``log10_burst`` (log10 of the variance factor in a window),
        ``outlier_prob`` (contaminated) and ``outlier_dof`` (Student-t)."""
        sp = self.split
        return {
            "log10_degradation": getattr(self, f"log10_degradation_{sp}"),
            "log10_burst": getattr(self, f"log10_burst_{sp}"),
            "outlier_prob": getattr(self, f"event_outlier_prob_{sp}"),
            "outlier_dof": getattr(self, f"event_outlier_dof_{sp}"),
        }


_ADAPTIVE_SECTIONS: dict[str, type] = {
    m.config: m.settings for m in ADAPTIVE_FILTERS if isinstance(m, AdaptiveFilter)
}
"""The adaptive output filters' sections of :class:`ScenarioConfig` by field name, from the one
registry (:data:`mas_rukf_env.modes.ADAPTIVE_FILTERS`)."""


def _with_adaptive_sections(cls: type) -> type:
    """Give ``cls`` a field (default: the section's defaults) for every section of
    :data:`_ADAPTIVE_SECTIONS` it does not declare, after the last one it declares. The
    built-in filters' sections stay declared in the class body, so that type checkers see
    them; a declared one must have the registry's type (a ``TypeError`` says which is not)."""
    ann = dict(inspect.get_annotations(cls))
    for name, settings in _ADAPTIVE_SECTIONS.items():
        if name in ann and cls.__dict__[name].default_factory is not settings:
            raise TypeError(f"ScenarioConfig.{name}: declared with another type than {settings.__name__}")
    declared = [n for n in ann if n in _ADAPTIVE_SECTIONS]
    extra = {n: t.__name__ for n, t in _ADAPTIVE_SECTIONS.items() if n not in ann}
    at = list(ann).index(declared[-1]) + 1 if declared else len(ann)
    items = list(ann.items())
    cls.__annotations__ = dict(items[:at] + list(extra.items()) + items[at:])
    for name in extra:
        setattr(cls, name, field(default_factory=_ADAPTIVE_SECTIONS[name]))
    return cls


@dataclass(frozen=True)
@_with_adaptive_sections
class ScenarioConfig:
    """One whole scenario. ``name`` is informational; everything else defines the system."""

    name: str = "custom"
    plant: PlantConfig = field(default_factory=PlantConfig)
    measurement: MeasurementConfig = field(default_factory=MeasurementConfig)
    graph: GraphConfig = field(default_factory=GraphConfig)
    fault: FaultConfig = field(default_factory=FaultConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)
    grid: GridConfig = field(default_factory=GridConfig)
    tuning: TuningConfig = field(default_factory=TuningConfig)
    # the adaptive output filters' sections (their registry: modes.ADAPTIVE_FILTERS; a section
    # registered but not declared here is added after these by _with_adaptive_sections)
    aukf: AUKFConfig = field(default_factory=AUKFConfig)
    sage_husa: SageHusaConfig = field(default_factory=SageHusaConfig)
    vb: VBConfig = field(default_factory=VBConfig)
    robust: RobustConfig = field(default_factory=RobustConfig)
    bank: MultipleModelConfig = field(default_factory=MultipleModelConfig)
    randomization: RandomizationConfig = field(default_factory=RandomizationConfig)
    events: EventsConfig = field(default_factory=EventsConfig)

    def __post_init__(self) -> None:
        o = "ScenarioConfig"
        if not isinstance(self.name, str):
            fail(o, "name", self.name, "must be a str")
        parts = {
            "plant": PlantConfig,
            "measurement": MeasurementConfig,
            "graph": GraphConfig,
            "fault": FaultConfig,
            "controller": ControllerConfig,
            "filter": FilterConfig,
            "grid": GridConfig,
            "tuning": TuningConfig,
            **_ADAPTIVE_SECTIONS,
            "robust": RobustConfig,
            "bank": MultipleModelConfig,
            "randomization": RandomizationConfig,
            "events": EventsConfig,
        }
        for name, cls in parts.items():
            if not isinstance(getattr(self, name), cls):
                fail(o, name, getattr(self, name), f"must be a {cls.__name__}")
        n = self.plant.n_agents
        if self.graph.n_agents != n:
            fail(
                o, "graph.adjacency", self.graph.n_agents, f"has {self.graph.n_agents} agents, plant has {n}"
            )
        for name in ("uncertainty", "delay"):
            rows = len(getattr(self.fault, name))
            if self.fault.mode != "none" and rows != n:
                fail(o, f"fault.{name}", rows, f"needs one row per agent ({n})")
        rc = self.randomization
        if rc.enabled:
            self._check_randomised_noise()
        fs_hi = max(rc.fault_scale_train[1], rc.fault_scale_test[1], 1.0) if rc.enabled else 1.0
        delay_steps = self.fault.max_delay * fs_hi / self.plant.dt
        if delay_steps > MAX_DELAY_STEPS:
            fail(
                o,
                "fault.delay",
                self.fault.max_delay * fs_hi,
                f"the largest delay (amplitude x scale x randomised fault scale) must be at most "
                f"{MAX_DELAY_STEPS} plant steps of dt={self.plant.dt}",
            )
        C, D = len(self.grid.q_values), len(self.grid.r_values)
        for name in _ADAPTIVE_SECTIONS:
            sc = getattr(self, name).start_cell
            if sc is not None and not (sc[0] < C and sc[1] < D):
                fail(o, f"{name}.start_cell", sc, f"must be a cell of the {C}x{D} grid")
        bank = self.bank
        if bank.cells is not None and any(not (i < C and j < D) for i, j in bank.cells):
            fail(o, "bank.cells", bank.cells, f"must be cells of the {C}x{D} grid")
        M = C * D if bank.cells is None else len(bank.cells)
        if bank.transition is not None and len(bank.transition) != M:
            fail(
                o, "bank.transition", len(bank.transition), f"must be {M}x{M}, one row per model of the bank"
            )
        if self.plant.n_steps % self.tuning.period != 0:
            fail(
                o,
                "tuning.period",
                self.tuning.period,
                f"must divide the horizon's {self.plant.n_steps} steps",
            )

    def _check_randomised_noise(self) -> None:
        """The noise covariances domain randomisation can draw (the ends of the active split's
        ranges, scaled as ``core.sim`` scales them) must stay finite and factorisable. The core
        rescales only the velocity block of Q_true, not its position-velocity covariance, so a
        correlated Q_true can become indefinite at a small velocity scale."""
        o = "ScenarioConfig"
        (r_lo, r_hi), (q_lo, q_hi), _ = self.randomization.ranges()
        R = as_array(self.measurement.R_true)
        for lr in (r_lo, r_hi):
            if not cholesky_ok(10.0**lr * R / R[0, 0], NOISE_CHOL_EPS):
                fail(
                    o,
                    "measurement.R_true",
                    self.measurement.R_true,
                    f"cannot be factorised once randomisation scales it to 10^{lr:g}",
                )
        Q = as_array(self.plant.Q_true)
        for lq in (q_lo, q_hi):
            Qs = Q.copy()
            Qs[2:, 2:] = 10.0**lq * (Q[2:, 2:] / Q[2, 2] if Q[2, 2] > 0 else np.eye(2))
            if not cholesky_ok(Qs, NOISE_CHOL_EPS):
                fail(
                    o,
                    "plant.Q_true",
                    self.plant.Q_true,
                    f"randomisation scales its velocity block to 10^{lq:g} but not its position-velocity "
                    "covariance, and the result cannot be factorised (use an uncorrelated Q_true)",
                )

    @property
    def n_agents(self) -> int:
        return self.plant.n_agents

    @property
    def n_periods(self) -> int:
        return self.plant.n_steps // self.tuning.period
