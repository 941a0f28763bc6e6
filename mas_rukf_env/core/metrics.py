"""Error metrics of Section IV, Eqs. (28)-(29), and their true-state counterparts.

All take positions ``(..., A, 2)`` (or states ``(..., A, 4)``; only the first two components are
used) and the leader position ``(..., 2)``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["aem", "leader", "rem", "rmse", "tracking_error"]


def leader(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """x0 = 0.5 [cos t, sin t] and its derivative, each ``(..., 2)``."""
    t = np.asarray(t, dtype=np.float64)
    return (0.5 * np.stack([np.cos(t), np.sin(t)], -1), 0.5 * np.stack([-np.sin(t), np.cos(t)], -1))


def aem(pos: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """AEM = sqrt(sum_i ||x_i - x0||^2), Eq. (28) (on estimates: AEM_est). inf for inf inputs."""
    with np.errstate(invalid="ignore", over="ignore"):
        d = pos[..., :2] - x0[..., None, :]
        return np.sqrt((d**2).sum(axis=(-1, -2)))


def rem(pos: np.ndarray) -> np.ndarray:
    """REM = sqrt(sum_{i<j} ||x_i - x_j||^2), Eq. (29). nan/inf for non-finite inputs."""
    p = pos[..., :2]
    with np.errstate(invalid="ignore", over="ignore"):
        d = p[..., :, None, :] - p[..., None, :, :]
        return np.sqrt(0.5 * (d**2).sum(axis=(-1, -2, -3)))


def rmse(x_true: np.ndarray, x_hat: np.ndarray) -> np.ndarray:
    """True position estimation RMSE over agents: sqrt(mean_i ||x_i - x_hat_i||^2)."""
    d = x_true[..., :2] - x_hat[..., :2]
    return np.sqrt((d**2).sum(-1).mean(-1))


def tracking_error(x_true: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """True tracking error over agents: sqrt(mean_i ||x_i - x0||^2)."""
    d = x_true[..., :2] - x0[..., None, :]
    return np.sqrt((d**2).sum(-1).mean(-1))
