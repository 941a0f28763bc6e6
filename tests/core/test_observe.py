"""The env's compiled observation frame against the numpy form it replaced, bit for bit."""

from __future__ import annotations

import numpy as np

from mas_rukf_env.core import observe
from mas_rukf_env.core.layout import NOM, OUT, PROBE
from mas_rukf_env.core.rewards import clip_nonfinite
from mas_rukf_env.envs.base import OBS_HIGH, OBS_LOW


def _numpy_frame(p_out, p_probe, log_energy, nis, r, frac, n_meas, steps, logdet):  # type: ignore[no-untyped-def]
    n, A = r.shape
    obs = np.empty((n, A, 14))
    obs[..., 0:2] = p_out
    obs[..., 2:4] = p_probe
    obs[..., 4:7] = log_energy
    obs[..., 7:9] = nis[..., [OUT, PROBE]]
    obs[..., 9] = r
    obs[..., 10] = frac[:, None]
    obs[..., 11] = np.where(steps[:, None] > 0, n_meas / np.maximum(steps, 1)[:, None], 1.0)
    obs[..., 12:14] = logdet[..., [OUT, PROBE]]
    lo, hi = OBS_LOW.astype(np.float64), OBS_HIGH.astype(np.float64)
    return np.minimum(np.maximum(clip_nonfinite(obs), lo), hi).astype(np.float32)


def test_the_compiled_frame_is_the_numpy_form() -> None:
    rng = np.random.default_rng(0)
    n, A = 7, 6
    args = [
        rng.uniform(-1, 1, (n, A, 2)),
        rng.uniform(-1, 1, (n, A, 2)),
        rng.normal(0, 8, (n, A, 3)),
        rng.exponential(3, (n, A, 3)) * 10 ** rng.uniform(-3, 9, (n, A, 3)),
        rng.normal(0, 50, (n, A)),
        rng.uniform(0, 1, n),
        rng.integers(0, 11, (n, A)).astype(np.float64),
        rng.integers(0, 11, n),
        rng.normal(0, 30, (n, A, 3)),
    ]
    args[7][2] = 0  # a period without steps
    args[3][1, 2, OUT] = np.inf
    args[8][3, 0, PROBE] = np.nan
    args[2][4, 5, NOM] = -np.inf
    args[4][5, 1] = np.nan
    got = observe.frame(*args, OBS_LOW.astype(np.float64), OBS_HIGH.astype(np.float64))
    want = _numpy_frame(*args)
    assert got.dtype == np.float32
    np.testing.assert_array_equal(got, want, strict=True)
    assert (got[2, :, 11] == 1.0).all()
