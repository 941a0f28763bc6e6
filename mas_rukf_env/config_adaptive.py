"""The adaptive and robust output filters' settings (AUKF, Sage-Husa, VB, Huber), parts of
:class:`mas_rukf_env.config.ScenarioConfig` (and re-exported there); validated like every
config dataclass. The equations they parameterise are in ``docs/adaptive.md``.

Each filter starts either from the nominal covariances (``start_cell=None``, what the paper
compares) or from a grid cell's Q and R (``start_cell=(i, j)``, how a practitioner sets one up;
``simulate(cfg, "sage-husa@i,j")`` sets it for one run). The cell is checked against the grid by
:class:`mas_rukf_env.config.ScenarioConfig`."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from ._validate import (
    MAX_AUKF_WINDOW,
    check_choice,
    check_integer,
    check_positive,
    check_real,
    fail,
    set_field,
)
from .core.layout import Q_FORM_FULL, Q_FORM_GAIN, Q_FORM_NONE


class AUKFParams(NamedTuple):
    """:class:`AUKFConfig` for the kernel (``AdaptParams.filters.aukf``): window N, threshold,
    fading_max."""

    window: int
    threshold: float
    fading_max: float


@dataclass(frozen=True)
class AUKFConfig:
    """Adaptive UKF baseline: windowed covariance matching with an adaptive fading factor.

    Attributes:
        window: N, innovations kept for covariance matching (the paper: 50).
        threshold: the fading factor is used when the window's innovations are too large for
            their predicted covariance: ``m * sum(mean nu_k^2) / tr(S) > threshold * m`` (a
            trace-ratio form of the mean-NIS test; the paper's "adaptive threshold factor", 3).
        fading_max: upper bound of the fading factor (our reading of the paper's 6000).
        start_cell: ``None`` (start from the nominal Q and R) or the grid cell ``(i, j)`` whose
            Q and R the filter starts from (and keeps until its window is full).
    """

    window: int = 50
    threshold: float = 3.0
    fading_max: float = 6000.0
    start_cell: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        o = "AUKFConfig"
        set_field(self, "window", check_integer(o, "window", self.window, 2, MAX_AUKF_WINDOW))
        set_field(self, "threshold", check_positive(o, "threshold", self.threshold))
        fm = check_positive(o, "fading_max", self.fading_max)
        if fm < 1:
            fail(o, "fading_max", self.fading_max, "must be >= 1")
        set_field(self, "fading_max", fm)
        set_field(self, "start_cell", check_start_cell(o, self.start_cell))

    def kernel_params(self) -> AUKFParams:
        """The kernel's record of these settings (``AdaptParams.filters.aukf``)."""
        return AUKFParams(self.window, self.threshold, self.fading_max)


Q_FORMS = ("full", "gain", "none")
_Q_FORM_CODES = {"full": Q_FORM_FULL, "gain": Q_FORM_GAIN, "none": Q_FORM_NONE}


def check_start_cell(owner: str, value: Any) -> tuple[int, int] | None:
    """``None`` (start from the nominal covariances) or a pair of non-negative integers."""
    if value is None:
        return None
    try:
        cell = tuple(value)
    except TypeError:
        cell = ()
    ints = all(isinstance(c, int | np.integer) and not isinstance(c, bool | np.bool_) for c in cell)
    if len(cell) != 2 or not ints or min(cell) < 0:
        fail(owner, "start_cell", value, "must be None or two non-negative integers (i, j)")
    return int(cell[0]), int(cell[1])


def _open_unit(owner: str, name: str, value: Any) -> float:
    v = check_real(owner, name, value)
    if not (0.0 < v < 1.0):
        fail(owner, name, value, "must be in (0, 1)")
    return v


class SageHusaParams(NamedTuple):
    """:class:`SageHusaConfig` for the kernel (``AdaptParams.filters.sage_husa``): the fading
    factor b of the weights d_k = (1 - b) / (1 - b^(k+1)), q_form (``Q_FORM_*``), the floors of
    the diagonals of R and Q."""

    b: float
    q_form: int
    r_floor: float
    q_floor: float


@dataclass(frozen=True)
class SageHusaConfig:
    """Sage-Husa adaptive output filter (``simulate(cfg, "sage-husa")``, ``docs/adaptive.md``).

    Both noise covariances are estimated recursively with the weights
    d_k = (1 - b) / (1 - b^(k+1)) of the k-th measured step:
    R_k = (1 - d) R + d (nu nu' - Pzz), Q_k = (1 - d) Q + d (K nu nu' K' + P+ - P- + Q).

    Attributes:
        b: fading factor in (0, 1); 1 / (1 - b) is the effective memory in measured steps.
        q_form: ``"full"`` (the form above; a step whose result would not be positive definite
            leaves Q as it is), ``"gain"`` (K nu nu' K' only, always positive semi-definite but
            biased upwards) or ``"none"`` (Q stays at the nominal).
        r_floor, q_floor: floors of the diagonals of the estimates (the safeguards that keep
            R and Q positive definite).
        start_cell: ``None`` (R_0, Q_0 are the nominal covariances) or the grid cell ``(i, j)``
            whose Q and R are R_0, Q_0.
    """

    b: float = 0.98
    q_form: str = "full"
    r_floor: float = 1e-8
    q_floor: float = 1e-12
    start_cell: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        o = "SageHusaConfig"
        set_field(self, "b", _open_unit(o, "b", self.b))
        set_field(self, "q_form", check_choice(o, "q_form", self.q_form, Q_FORMS))
        set_field(self, "r_floor", check_positive(o, "r_floor", self.r_floor))
        set_field(self, "q_floor", check_positive(o, "q_floor", self.q_floor))
        set_field(self, "start_cell", check_start_cell(o, self.start_cell))

    def kernel_params(self) -> SageHusaParams:
        """The kernel's record of these settings (``AdaptParams.filters.sage_husa``)."""
        return SageHusaParams(self.b, _Q_FORM_CODES[self.q_form], self.r_floor, self.q_floor)


class VBParams(NamedTuple):
    """:class:`VBConfig` for the kernel (``AdaptParams.filters.vb``): rho the forgetting of the
    inverse-Gamma parameters, iters the fixed-point iterations per measurement, q_form
    (``Q_FORM_*``), q_weight the weight 1 - rho_q of a step's Q evidence, the floors of the
    diagonals of R and Q."""

    rho: float
    iters: int
    q_form: int
    q_weight: float
    r_floor: float
    q_floor: float


@dataclass(frozen=True)
class VBConfig:
    """Variational-Bayes adaptive output filter (``simulate(cfg, "vb-akf")``, ``docs/adaptive.md``).

    R: Sarkka & Nummenmaa (2009), a diagonal R with independent inverse-Gamma posteriors
    IG(alpha_i, beta_i), forgotten by ``rho`` at every step and refined by ``iterations``
    fixed-point iterations per measurement. Q: not the inverse-Wishart treatment of Huang et al.
    (2018), but the Sage-Husa "full" matching of the state correction with a constant weight
    1 - ``rho_q`` (``q_form`` as in :class:`SageHusaConfig`).

    Attributes:
        rho: forgetting factor of (alpha, beta) in (0, 1]; 1 keeps R constant in time.
        iterations: fixed-point iterations N per measurement (1 to 20).
        alpha0: prior shape alpha_0 > 0 (the prior is worth ~2 alpha_0 measurements); the prior
            scale is beta_0 = alpha_0 diag(R_0), R_0 the starting R (``start_cell``).
        q_form: ``"full"``, ``"gain"`` or ``"none"`` (see :class:`SageHusaConfig`).
        rho_q: forgetting of the Q estimate in (0, 1): a step's evidence has weight 1 - rho_q.
        r_floor, q_floor: floors of the diagonals of R and Q.
        start_cell: ``None`` (Q_0 and R_0 are the nominal covariances) or the grid cell
            ``(i, j)`` whose Q and R are Q_0, R_0.
    """

    rho: float = 0.98
    iterations: int = 3
    alpha0: float = 1.0
    q_form: str = "full"
    rho_q: float = 0.98
    r_floor: float = 1e-8
    q_floor: float = 1e-12
    start_cell: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        o = "VBConfig"
        rho = check_positive(o, "rho", self.rho)
        if rho > 1.0:
            fail(o, "rho", self.rho, "must be in (0, 1]")
        set_field(self, "rho", rho)
        set_field(self, "iterations", check_integer(o, "iterations", self.iterations, 1, 20))
        set_field(self, "alpha0", check_positive(o, "alpha0", self.alpha0))
        set_field(self, "q_form", check_choice(o, "q_form", self.q_form, Q_FORMS))
        set_field(self, "rho_q", _open_unit(o, "rho_q", self.rho_q))
        set_field(self, "r_floor", check_positive(o, "r_floor", self.r_floor))
        set_field(self, "q_floor", check_positive(o, "q_floor", self.q_floor))
        set_field(self, "start_cell", check_start_cell(o, self.start_cell))

    def kernel_params(self) -> VBParams:
        """The kernel's record of these settings (``AdaptParams.filters.vb``)."""
        return VBParams(
            self.rho,
            self.iterations,
            _Q_FORM_CODES[self.q_form],
            1.0 - self.rho_q,
            self.r_floor,
            self.q_floor,
        )


ROBUST_UPDATES = ("gaussian", "huber")


@dataclass(frozen=True)
class RobustConfig:
    """The output filter's measurement update (``docs/adaptive.md``, "Huber UKF").

    ``update="huber"`` makes the output filter's update a Huber M-estimate (Karlgaard & Schaub
    2007): measurement residuals beyond ``threshold`` standard deviations are down-weighted by
    inflating R for that step. It applies to every estimator whose output filter is not
    adaptive: ``fixed:i,j``, ``nominal``, ``oracle``, the RUKF and every tuner (the cells they
    pick are the R that gets re-weighted); ``simulate(cfg, "huber:i,j")`` is ``fixed:i,j`` with
    it. The adaptive filters ignore it.

    Attributes:
        update: ``"gaussian"`` (the UKF's update) or ``"huber"``.
        threshold: Huber's c > 0 on the normalised residual (1.345: 95 % efficiency at the
            Gaussian, Karlgaard & Schaub's and Huber's choice).
        iterations: IRLS iterations per measurement (1 to 50; they stop once the weights settle).
    """

    update: str = "gaussian"
    threshold: float = 1.345
    iterations: int = 10

    def __post_init__(self) -> None:
        o = "RobustConfig"
        set_field(self, "update", check_choice(o, "update", self.update, ROBUST_UPDATES))
        set_field(self, "threshold", check_positive(o, "threshold", self.threshold))
        set_field(self, "iterations", check_integer(o, "iterations", self.iterations, 1, 50))


@dataclass(frozen=True)
class MultipleModelConfig:
    """The multiple-model output filters (``simulate(cfg, "imm")``, ``"mmae"``; ``docs/adaptive.md``).

    A bank of UKFs, one per grid cell of ``cells``, weighted by their innovation likelihoods;
    the controller acts on the combined estimate (:mod:`mas_rukf_env.core.bank`).

    Attributes:
        cells: the bank's models as grid cells ``(i, j)``; ``None``: every cell of the grid.
            Cells with one q/r ratio give one estimate but different likelihoods (log det S),
            so the whole grid also weighs the noise scale.
        stay: the IMM's probability that the model stays from one plant step to the next (the
            diagonal of the switching matrix; the rest is spread evenly over the other models).
        transition: the IMM's whole switching matrix ``(M, M)`` (row i: from model i), rows
            summing to 1; overrides ``stay``.
        prob_floor: floor of the model probabilities after each step, then renormalised
            (0: none; the textbook MMAE then locks onto one model for good).
    """

    cells: tuple[tuple[int, int], ...] | None = None
    stay: float = 0.98
    transition: tuple[tuple[float, ...], ...] | None = None
    prob_floor: float = 1e-3

    def __post_init__(self) -> None:
        o = "MultipleModelConfig"
        if self.cells is not None:
            try:
                cells = [tuple(c) for c in self.cells]
            except TypeError:
                cells = [()]
            ok = len(cells) > 0 and all(
                len(c) == 2
                and all(
                    isinstance(v, int | np.integer) and not isinstance(v, bool | np.bool_) and v >= 0
                    for v in c
                )
                for c in cells
            )
            if not ok or len(set(cells)) != len(cells):
                fail(o, "cells", self.cells, "must be None or distinct pairs of non-negative integers (i, j)")
            set_field(self, "cells", tuple((int(c[0]), int(c[1])) for c in cells))
        stay = check_real(o, "stay", self.stay)
        if not (0.0 < stay <= 1.0):
            fail(o, "stay", self.stay, "must be in (0, 1]")
        set_field(self, "stay", stay)
        if self.transition is not None:
            try:
                T = np.asarray(self.transition, dtype=np.float64)
            except (TypeError, ValueError):
                T = np.zeros((0, 1))
            if T.ndim != 2 or T.shape[0] != T.shape[1] or not np.all(np.isfinite(T)) or np.any(T < 0):
                fail(o, "transition", self.transition, "must be a square matrix of non-negative numbers")
            if not np.allclose(T.sum(axis=1), 1.0, rtol=0.0, atol=1e-9):
                fail(o, "transition", self.transition, "its rows must sum to 1")
            set_field(self, "transition", tuple(tuple(float(v) for v in r) for r in T))
        fl = check_positive(o, "prob_floor", self.prob_floor, strict=False)
        if fl >= 0.5:
            fail(o, "prob_floor", self.prob_floor, "must be in [0, 0.5)")
        set_field(self, "prob_floor", fl)
