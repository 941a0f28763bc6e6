"""The compiled per-episode metrics equal the numpy forms of Eqs. (28)-(29)."""

from __future__ import annotations

import numpy as np

from mas_rukf_env.core import metrics as M


def test_trajectory_metrics_equal_the_numpy_forms() -> None:
    rng = np.random.default_rng(4)
    N, A = 300, 6
    x = rng.normal(size=(N, A, 4))
    xh = x + 0.1 * rng.normal(size=(N, A, 4))
    x0, _ = M.leader(np.arange(N) * 0.01)
    xh[7, 2, 0] = np.nan  # a lost estimate: NaN where it enters, finite elsewhere
    x[9, 1, 1] = np.inf
    got = M.trajectory_metrics(x, xh, x0)
    want = {
        "aem": M.aem(xh, x0),
        "rem": M.rem(xh),
        "aem_true": M.aem(x, x0),
        "rem_true": M.rem(x),
        "rmse": M.rmse(x, xh),
        "tracking": M.tracking_error(x, x0),
    }
    assert got.keys() == want.keys()
    ok = np.ones(N, dtype=bool)
    ok[[7, 9]] = False
    for k in want:
        np.testing.assert_allclose(got[k][ok], want[k][ok], rtol=1e-13, atol=0, err_msg=k)
        # a lost agent makes the metrics it enters non-finite in both forms (numpy's REM gives
        # NaN where the compiled one gives inf: it sums the diagonal inf - inf terms too)
        assert np.isfinite(got[k][~ok]).tolist() == np.isfinite(want[k][~ok]).tolist(), k
    assert np.isnan(got["aem"][7]) and np.isinf(got["aem_true"][9]) and np.isinf(got["rem_true"][9])


def test_trajectory_metrics_closed_form() -> None:
    pos = np.array([[[3.0, 4.0], [0.0, 0.0], [1.0, 0.0]]])
    lead = np.zeros((1, 2))
    m = M.trajectory_metrics(pos, np.zeros_like(pos), lead)
    assert m["aem_true"][0] == np.sqrt(25 + 0 + 1)
    assert m["rem_true"][0] == np.sqrt(25 + 20 + 1)  # |p0-p1|^2 + |p0-p2|^2 + |p1-p2|^2
    assert m["rmse"][0] == np.sqrt(26 / 3) and m["aem"][0] == 0.0


def test_period_metrics_are_the_numpy_forms() -> None:
    """The env's compiled per-period infos against leader/aem/rem/tracking (and sanitised)."""
    from mas_rukf_env.core.rewards import clip_nonfinite

    rng = np.random.default_rng(3)
    B, A = 5, 6
    k = rng.integers(0, 5000, size=B)
    x = rng.normal(size=(B, A, 4))
    xf = rng.normal(size=(B, A, 3, 4))
    x[1, 2, 0] = np.inf
    xf[2, 0, 1, 1] = np.nan
    xf[3, 4, 1, 0] = -np.inf
    track, aem_est, rem_est = M.period_metrics(k, 0.01, x, xf, 1)
    x0, _ = M.leader(k * 0.01)
    with np.errstate(invalid="ignore", over="ignore"):
        np.testing.assert_allclose(
            track, clip_nonfinite(np.linalg.norm(x[..., :2] - x0[:, None], axis=-1)), rtol=1e-13
        )
        np.testing.assert_allclose(aem_est, clip_nonfinite(M.aem(xf[:, :, 1, :2], x0)), rtol=1e-13)
        np.testing.assert_allclose(rem_est, clip_nonfinite(M.rem(xf[:, :, 1, :2])), rtol=1e-13)
    assert track[1, 2] == 1e12 and aem_est[2] == 1e12 and rem_est[3] == 1e12
