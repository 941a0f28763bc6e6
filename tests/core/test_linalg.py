"""The small helpers of core/linalg.py against the general routines they unroll."""

from __future__ import annotations

import numpy as np

from mas_rukf_env.core.linalg import chol2, chol2_forward, chol2_solve, chol4, cholesky, weighted_mean


def _spd(rng: np.random.Generator, n: int) -> np.ndarray:
    A = rng.normal(size=(n, n))
    return A @ A.T + 0.1 * np.eye(n)


def test_chol2_is_choleskys_factor_bit_for_bit() -> None:
    rng = np.random.default_rng(0)
    for _ in range(50):
        P = _spd(rng, 2)
        L = np.zeros((2, 2))
        assert cholesky(P, L)
        ok, l00, l10, l11 = chol2(P[0, 0], P[1, 0], P[1, 1])
        assert ok
        assert (l00, l10, l11) == (L[0, 0], L[1, 0], L[1, 1])
        # the leading block of chol4's factor is chol2's
        Q = _spd(rng, 4)
        Q[:2, :2] = P
        assert chol4(*(Q[a, b] for a in range(4) for b in range(a + 1)))[1:4] == (l00, l10, l11)


def test_chol2_flags_indefinite() -> None:
    assert not chol2(1.0, 2.0, 1.0)[0]
    assert not chol2(-1.0, 0.0, 1.0)[0]


def test_chol2_solve_and_forward_solve() -> None:
    rng = np.random.default_rng(1)
    for _ in range(20):
        S = _spd(rng, 2)
        b = rng.normal(size=2)
        _, l00, l10, l11 = chol2(S[0, 0], S[1, 0], S[1, 1])
        L = np.array([[l00, 0.0], [l10, l11]])
        np.testing.assert_allclose(
            chol2_forward(l00, l10, l11, b[0], b[1]), np.linalg.solve(L, b), rtol=1e-12
        )
        np.testing.assert_allclose(chol2_solve(l00, l10, l11, b[0], b[1]), np.linalg.solve(S, b), rtol=1e-10)


def test_weighted_mean_sums_rows_in_order() -> None:
    rng = np.random.default_rng(2)
    w = rng.normal(size=9)
    X = rng.normal(size=(9, 4))
    x = np.empty(4)
    weighted_mean(w, X, x)
    ref = np.zeros(4)
    for i in range(9):
        ref += w[i] * X[i]
    assert x.tobytes() == ref.tobytes()
